"""Fixtures of the dataset tests: the real REAL275 frame, generated synthetic scenes and a tiny
Wild6D test set (analytically rendered boxes, written in the release's layout)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from monodiff9d.geometry.rotations import random_rotations
from monodiff9d.io import save_pickle
from synth_child import generate_in_child


@pytest.fixture(scope="session")
def real_frames(real275_dir):
    from monodiff9d.data.nocs import nocs_frames

    # The shared copy has no split list: the frame is found by its colour image.
    return nocs_frames(real275_dir, "Real", "test", discover=True)


def generate_scenes(out: Path, *configs: dict) -> None:
    """Run the project's generator in a child process (see tests/synth_child.py)."""
    generate_in_child(out, *configs)


# The generator's defaults but an exact _depth.png: the tests of samples and augmentation check that every
# back-projected point lies in its label box (within the 1 mm quantisation), which a sensor's noise breaks. The
# rest stays randomised (per-frame cameras, shadows, rooms, distractors, the colour camera's effects).
EXACT_DEPTH = {"depth_noise": 0.0, "depth_edge_holes": 0.0, "depth_surface_holes": 0.0, "depth_hole_blobs": [0, 0]}


@pytest.fixture(scope="session")
def synth_root(tmp_path_factory) -> Path:
    """Two tiny synthetic splits made by the project's generator (CAMERA layout), with exact depth."""
    pytest.importorskip("monodiff9d.data.synthetic")
    out = tmp_path_factory.mktemp("synth")
    generate_scenes(
        out,
        {"split": "train", "scenes": 2, "frames_per_scene": 2, "objects": [3, 5], "seed": 11, **EXACT_DEPTH},
        {"split": "val", "scenes": 1, "frames_per_scene": 2, "objects": [2, 4], "seed": 11, **EXACT_DEPTH},
    )
    return out


# ----------------------------------------------------------------------------------------------
# A Wild6D test set in the layout of the release and the published test scripts.
# ----------------------------------------------------------------------------------------------

WILD6D_W, WILD6D_H = 480, 640  # portrait, as the Wild6D test images
WILD6D_K = np.array([[600.0, 0.0, 236.0], [0.0, 610.0, 322.0], [0.0, 0.0, 1.0]])


def render_box(K: np.ndarray, W: int, H: int, R: np.ndarray, t: np.ndarray, size: np.ndarray):
    """Exact depth (metres along z) and mask of a solid box ``size`` at pose (R, t), by ray casting."""
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)  # z = 1 rays
    o = -R.T @ t
    dl = d @ R  # ray directions in the object frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-size / 2 - o) / dl
        t2 = (size / 2 - o) / dl
    tmin = np.nanmax(np.minimum(t1, t2), axis=-1)
    tmax = np.nanmin(np.maximum(t1, t2), axis=-1)
    hit = (tmax >= tmin) & (tmin > 0)
    depth = np.where(hit, tmin, 0.0)
    return depth, hit


def write_wild6d(root: Path, category: str = "bottle") -> dict:
    """Write ``root/Wild6D/test_set`` with one sequence of four frames (0..3) listed:
    frames 0-1 annotated, frame 2 annotated but with an empty mask, frame 3 beyond the annotations."""
    rng = np.random.default_rng(5)
    base = root / "Wild6D" / "test_set"
    seq = base / category / "0007" / "2"
    (seq / "images").mkdir(parents=True)
    K = WILD6D_K
    # 'K' column-major, as the release stores it (the scripts transpose after reshape(3, 3)).
    (seq / "metadata").write_text(json.dumps({"K": K.T.reshape(-1).tolist(), "w": 1440, "h": 1920}))
    anns, truth = [], []
    for i in range(4):
        R = random_rotations(1, rng)[0]
        t = np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), rng.uniform(0.5, 0.7)])
        size = np.array([0.08, 0.2, 0.07]) * rng.uniform(0.9, 1.1)
        depth, hit = render_box(K, WILD6D_W, WILD6D_H, R, t, size)
        if i == 2:
            hit[:] = False
            depth[:] = 0
        colour = np.full((WILD6D_H, WILD6D_W, 3), (30, 90, 60), np.uint8)
        colour[hit] = (200, 80, 40)
        Image.fromarray(colour).save(seq / "images" / f"{i}.jpg", quality=95)
        Image.fromarray(np.round(depth * 1000).astype(np.uint16)).save(seq / "images" / f"{i}-depth.png")
        mask = np.zeros((WILD6D_H, WILD6D_W, 3), np.uint8)
        mask[hit, 0] = 255  # the file's red channel = OpenCV channel 2 marks the object
        mask[:40, :, 1:] = 255  # green/blue (OpenCV channels 0, 1) must not count as object
        Image.fromarray(mask).save(seq / "images" / f"{i}-mask.png")
        truth.append({"R": R, "t": t, "size": size, "mask": hit})
        if i < 3:
            anns.append(
                {"class_id": 1, "rotation": R, "translation": t, "size": size, "name": f"{category}/0007/2/{i}"}
            )
    save_pickle(base / "pkl_annotations" / category / f"{category}-0007-2.pkl", {"annotations": anns})
    lines = [f"UCSD_POSE_RGBD/test_set/{category}/0007/2/rgbd/{i}.jpg" for i in range(4)]
    (base / f"test_list_{category}.txt").write_text("\n".join(lines) + "\n")
    return {"root": root, "truth": truth, "K": K}


@pytest.fixture(scope="session")
def wild6d(tmp_path_factory) -> dict:
    return write_wild6d(tmp_path_factory.mktemp("wild6d"))
