"""The paper's objective learns: epsilon prediction, the official loss, 2 leading DDIM steps at test time.

The ``compact`` network with the ``paper`` diffusion preset, trained through ``Trainer.fit()`` and the real
DataLoader with the official augmentations on a tiny generated set, then run through the project's one
inference path (``training.validate.predict_objects``) on its training frames with ground-truth masks. Each object is
scored by its own prediction, against the same network before training (same seed, same noise).

The bar, and why it cannot pass by chance: untrained, the 2-step DDIM output is the initial N(0, I) noise
seen through x0 = (x_T - sqrt(1 - a) eps) / sqrt(a) at t = 500 and clipped to [-1, 1] m, i.e. sizes and
translation offsets of about a metre (measured: median translation error above 1 m, size error
above 50 cm). The trained model must bring the median translation error below a fifth of that and
below 15 cm, and the median size error below a third of the untrained one: that needs eps predicted to
about 1-3 % of its scale at t = 500, which only a network that has fitted the noise of these objects'
poses does. Rotation is reported but not required: the paper's objective needs far more than this CPU
budget to get rotations (``docs/benchmarks.md``, learning curves).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from monodiff9d.data.categories import category
from monodiff9d.data.loaders import TestDataset, make_test_loader
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import GroundTruthMasks
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.geometry.rotations import geodesic_angle, project_to_so3, y_axis_angle
from monodiff9d.geometry.symmetry import is_y_symmetric
from monodiff9d.model.config import ModelConfig
from monodiff9d.training.config import DataConfig, OptimConfig, TrainConfig
from monodiff9d.training.trainer import Trainer
from monodiff9d.training.validate import predict_objects

STEPS = 300


def object_errors(trainer: Trainer, root) -> dict[str, float]:
    """Median translation (cm), rotation (deg, about y only for y-symmetric objects) and size (cm)
    errors of each training object's own prediction (ground-truth masks, no augmentation)."""
    frames = nocs_frames(root, "synthetic", "train")
    loader = make_test_loader(TestDataset(frames, GroundTruthMasks(), seed=0), frames_per_batch=4)
    gen = torch.Generator().manual_seed(0)
    cm, deg, size_cm = [], [], []
    for fb in loader:
        ob = fb.objects
        R, t, s = predict_objects(trainer.net, trainer.cfg.diffusion, ob.rgb, ob.points, ob.category, gen)
        R = project_to_so3(torch.from_numpy(R)).numpy()
        for k in range(len(ob)):
            fs = fb.frames[int(ob.frame[k])]
            g = fs.detections[fb.object_index[k]].gt_index
            gt = fs.ground_truth
            sym = is_y_symmetric(category(int(gt.class_ids[g])).name, bool(gt.handle_visible[g]))
            angle = y_axis_angle if sym else geodesic_angle
            deg.append(np.degrees(angle(R[k], gt.rotations[g])))
            cm.append(100 * np.linalg.norm(t[k] - gt.translations[g]))
            size_cm.append(100 * np.linalg.norm(s[k] - gt.sizes[g]))
    return {"cm": float(np.median(cm)), "deg": float(np.median(deg)), "size_cm": float(np.median(size_cm))}


@pytest.mark.slow
def test_the_papers_objective_learns_the_training_objects(tiny_synth, tmp_path):
    cfg = TrainConfig(
        model=ModelConfig.preset("compact"),
        diffusion=diffusion_preset("paper"),  # epsilon, official loss, linear betas, DDIM [500, 0], x0 clip
        data=DataConfig(
            synthetic_root=str(tiny_synth),
            real_dataset=None,
            val_dataset=None,
            augment="official",
            batch_sizes=(16,),
            num_workers=1,
        ),
        optim=OptimConfig(lr_min=1e-3, lr_max=1e-3, step_size=STEPS, grad_clip_norm=1.0),
        out_dir=str(tmp_path),
        max_steps=STEPS,
        val_every=None,
        ckpt_every=STEPS,
        tensorboard=False,
    )
    trainer = Trainer(cfg)
    before = object_errors(trainer, tiny_synth)
    logs = trainer.fit()
    after = object_errors(trainer, tiny_synth)
    msg = f"untrained {before}, trained {after}"
    print(msg)
    assert before["cm"] > 50 and before["size_cm"] > 30, msg  # the chance level the bar is set against
    assert np.mean([s.loss for s in logs[-20:]]) < np.mean([s.loss for s in logs[:20]]) / 2, msg
    assert after["cm"] < min(15.0, before["cm"] / 5), msg
    assert after["size_cm"] < before["size_cm"] / 3, msg
