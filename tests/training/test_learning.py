"""The paper's objective learns: epsilon prediction, the official loss, 2 leading DDIM steps at test time.

The ``compact`` network with the ``paper`` diffusion preset, trained through ``Trainer.fit()`` and the real
DataLoader with the official augmentations on a tiny generated set, then run through the project's one
inference path (``MonoDiff9DPipeline.predict_objects``) on its training frames with ground-truth masks. Each object is
scored by its own prediction, against the same network before training (same seed, same noise).

The bar, and why it cannot pass by chance: untrained, the 2-step DDIM output is the initial N(0, I)
noise seen through x0 = (x_T - sqrt(1 - a) eps) / sqrt(a) at t = 500 and clipped to [-1, 1] m: sizes and
translation offsets of about a metre (measured: median errors 170 cm translation, 177 cm size, 133°
rotation). The model is the same network with the same seed and the same sampling noise, so the
only difference is the training. The trained model must halve the loss, bring the median translation
error of the objects below 0.6 and the median size error below 0.75 of the untrained ones (measured
after 300 steps: 70 cm = 0.41x and 91 cm = 0.51x; rotation 108°, not required). That needs eps
predicted to a few per cent at t = 500: wrong noise targets, a schedule the sampler does not share,
a wrong unit or a broken loader leave the errors at the clipped-noise level. What it does not show is
use of the condition: at this budget the paper's objective is still far from the errors of the
condition-free mean pose (the point centroid is within a few centimetres of the object centre), which
is what the learning curves measure.

This is also the honest measure of how slowly the paper's objective learns on a CPU budget: at
t = 500, sqrt(alpha-bar) = 0.28, so an eps error becomes an x0 error 3.4 times larger, against
targets of a few centimetres (the learning curves in ``docs/benchmarks.md`` compare the objectives).
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_pose import pose_trainer

from monodiff9d.data.categories import category
from monodiff9d.data.loaders import TestDataset, make_test_loader
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import GroundTruthMasks
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.geometry.rotations import geodesic_angle, project_to_so3, y_axis_angle
from monodiff9d.geometry.symmetry import is_y_symmetric
from monodiff9d.model.config import ModelConfig
from monodiff9d.pipeline import MonoDiff9DPipeline
from monodiff9d.training.loop import Trainer
from monodiff9d.training.pose import DataConfig, OptimConfig, PoseTrainConfig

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
        pred = MonoDiff9DPipeline(trainer.net, trainer.cfg.diffusion).predict_objects(ob, gen)
        R, t, s = pred.rotation, pred.translation, pred.size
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
    cfg = PoseTrainConfig(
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
    trainer = pose_trainer(cfg)
    before = object_errors(trainer, tiny_synth)
    logs = trainer.fit()
    after = object_errors(trainer, tiny_synth)
    msg = f"untrained {before}, trained {after}"
    assert before["cm"] > 50 and before["size_cm"] > 30, msg  # the chance level the bar is set against
    assert np.mean([s.loss for s in logs[-20:]]) < np.mean([s.loss for s in logs[:20]]) / 2, msg
    assert after["cm"] < 0.6 * before["cm"], msg
    assert after["size_cm"] < 0.75 * before["size_cm"], msg
