"""A compact model memorises a tiny generated set: the loss falls by 10x and the poses come back.

The network regresses x0 (``prediction_type='sample'``) here. With the paper's epsilon objective the
same CPU budget is far from enough: two leading DDIM steps start at t=500, where an epsilon error
becomes an x0 error 1/sqrt(alpha-bar_500) = 3.6 times larger, so centimetre poses need epsilon errors
below 0.01 (measured: after 2,500 steps the epsilon loss had fallen from 4.8 to 1.1 and the sampled
poses were still tens of centimetres off). The epsilon path is covered exactly by the golden parity
tests and the exact-network sampling tests.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_pose import pose_trainer

from monodiff9d.data.categories import category
from monodiff9d.data.loaders import SampleKey, collate_objects
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.geometry.rotations import geodesic_angle, y_axis_angle
from monodiff9d.geometry.symmetry import is_y_symmetric
from monodiff9d.model.config import ModelConfig
from monodiff9d.pipeline import MonoDiff9DPipeline
from monodiff9d.training.pose import DataConfig, OptimConfig, PoseTrainConfig, build_training_datasets

STEPS = 300


@pytest.mark.slow
def test_compact_model_overfits_a_tiny_generated_set(tiny_synth, tmp_path):
    cfg = PoseTrainConfig(
        model=ModelConfig.preset("compact"),
        diffusion=diffusion_preset("paper", prediction_type="sample", project_rotation=True),
        data=DataConfig(synthetic_root=str(tiny_synth), augment="none", batch_sizes=(8,), num_workers=0),
        optim=OptimConfig(lr_min=1e-3, lr_max=1e-3, step_size=1000, grad_clip_norm=1.0),
        out_dir=str(tmp_path),
        tensorboard=False,
        val_every=None,
    )
    trainer = pose_trainer(cfg)
    (source,), _ = build_training_datasets(cfg.data, cfg.seed)
    objects = [source[SampleKey(0, i, 0, i)] for i in range(4)]  # one object from each of 4 frames
    batch = collate_objects(objects * 2)  # each object twice per batch, with its own noise and timestep
    losses = [trainer.train_step(batch)[0] for _ in range(STEPS)]
    assert np.mean(losses[-20:]) < np.mean(losses[:10]) / 10

    clean = collate_objects(objects)
    pred = MonoDiff9DPipeline(trainer.net, cfg.diffusion).predict_objects(clean, torch.Generator().manual_seed(0))
    R, t, s = pred.rotation, pred.translation, pred.size
    R_gt, t_gt = clean.rotation.double().numpy(), clean.translation.double().numpy()
    for k in range(len(objects)):
        name = category(int(clean.category[k])).name
        sym = is_y_symmetric(name, bool(clean.handle_visible[k]))
        deg = np.degrees(y_axis_angle(R[k], R_gt[k]) if sym else geodesic_angle(R[k], R_gt[k]))
        cm = 100 * np.linalg.norm(t[k] - t_gt[k])
        assert deg < 5.0 and cm < 2.0, (name, deg, cm)
        np.testing.assert_allclose(s[k], clean.size[k].numpy(), rtol=0.1, atol=0.01, err_msg=name)  # 10% of size
