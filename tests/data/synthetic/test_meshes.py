"""The procedural models against the real REAL275 instances (``obj_models/real_test.pkl``): the same canonical
frame (which axis is up, where a camera's lens, a mug's handle and a laptop's lid are) and a variety of shapes that
covers the real ones."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from monodiff9d.data.synthetic import CATEGORY_NAMES, make_object
from monodiff9d.geometry.rotations import rotation_about_axis, rotation_about_y
from monodiff9d.io import load_pickle

_DRAWS = 300  # synthetic instances per category


@pytest.fixture(scope="module")
def real_models(real275_dir) -> dict[str, np.ndarray]:
    return {
        k: np.asarray(v, dtype=np.float64) for k, v in load_pickle(real275_dir / "obj_models/real_test.pkl").items()
    }


def _chamfer(a: np.ndarray, b: np.ndarray) -> float:
    return float(cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


def _turned(p: np.ndarray, R: np.ndarray) -> np.ndarray:
    return p @ R.T


def _draws(category: str, seed: int = 3):
    rng = np.random.default_rng(seed)
    models = [make_object(category, rng) for _ in range(_DRAWS)]
    extents = np.array([np.ptp(m.all_triangles().reshape(-1, 3), axis=0) for m in models])
    return models, extents, rng


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_every_real_instance_has_a_close_synthetic_one(category, real_models):
    """Variety: each real instance's tight extents (x, y, z) are matched within 3 % of the unit diagonal by one of
    the draws, so the models span the real shapes per axis (e.g. the camera that is longest along z, the one longest
    along y and the one longest along x), not only their mean."""
    _, extents, _ = _draws(category)
    real = {k: v for k, v in real_models.items() if k.startswith(category + "_")}
    assert len(real) == 3
    for name, q in real.items():
        gap = np.abs(extents - np.ptp(q, axis=0)).max(axis=1).min()
        assert gap < 0.03, (name, gap)


_TURNS = {
    "yaw 90": rotation_about_y(np.pi / 2),
    "yaw 180": rotation_about_y(np.pi),
    "yaw 270": rotation_about_y(1.5 * np.pi),
    "upside down": rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi),
    "on its side": rotation_about_axis(np.array([1.0, 0.0, 0.0]), np.pi / 2),
}


# camera_shengjun is a lensless box with an almost square front (y 0.67, z 0.62): only a thin plate on its +x face
# and a taller back tell front from back and top from side. The models (an SLR-like body with a bare mount) fit it
# about as well turned by 180 degrees or on their side (chamfer within 5 %), so those two turns are not a test of the
# frame there; its lens axis (the quarter turns) and its top (upside down) are.
_NEAR_TIES = {"camera_shengjun_norm": ("yaw 180", "on its side")}


@pytest.mark.parametrize("category", CATEGORY_NAMES)
def test_canonical_frame_matches_the_real_instances(category, real_models):
    """The frame: the 10 draws closest to each real instance in extents fit it better (the best chamfer) as they are
    than turned on their side, upside down (but the can, the same both ways up) and, for the categories that are not
    symmetric about y (camera, laptop, mug), turned about y. A camera whose lens pointed along +z, as the models had
    before (each real camera's lens points along +x), fails here."""
    models, extents, rng = _draws(category, seed=4)
    turns = dict(_TURNS)
    if category in ("bottle", "bowl", "can"):
        turns = {k: v for k, v in turns.items() if not k.startswith("yaw")}
    if category == "can":
        del turns["upside down"]
    for name, q in real_models.items():
        if not name.startswith(category + "_"):
            continue
        near = np.argsort(np.abs(extents - np.ptp(q, axis=0)).max(axis=1))[:10]
        points = [models[i].sample_points(2048, rng) for i in near]
        as_is = min(_chamfer(p, q) for p in points)
        for turn, R in turns.items():
            if turn in _NEAR_TIES.get(name, ()):
                continue
            other = min(_chamfer(_turned(p, R), q) for p in points)
            assert as_is < other, (name, turn, as_is, other)


def test_real_camera_frame_is_lens_along_x(real_models):
    """What the models follow, on the real data: the camera with a lens has its round lens at the +x end (its +x
    slice is about as tall as it is wide, and narrower than the body behind it) and the body's width along z."""
    q = real_models["camera_canon_len_norm"]
    x = q[:, 0]
    front = q[x > x.max() - 0.1 * np.ptp(x)]
    back = q[x < x.min() + 0.1 * np.ptp(x)]
    fy, fz = np.ptp(front[:, 1]), np.ptp(front[:, 2])
    assert abs(fy - fz) < 0.1 * max(fy, fz)
    assert fz < 0.7 * np.ptp(back[:, 2])
    rng = np.random.default_rng(0)
    for _ in range(20):
        m = make_object("camera", rng)
        lens = next(p for p in m.parts if p.role == "lens").triangles.reshape(-1, 3)
        body = m.parts[0].triangles.reshape(-1, 3)
        assert lens[:, 0].max() > body[:, 0].max()  # the lens sticks out of the body at +x
        assert np.ptp(lens[:, 1]) == pytest.approx(np.ptp(lens[:, 2]), rel=1e-3)  # round across x


def test_mug_handle_and_laptop_lid_sides(real_models):
    """The mug's handle is on its +x side (the tight box is off the body axis towards +x) and the laptop's lid rises
    on the -x side of the hinge, for the real instances and the models alike."""
    rng = np.random.default_rng(1)
    for name, q in real_models.items():
        if name.startswith("mug_"):
            assert 0.5 * (q[:, 0].max() + q[:, 0].min()) > 0.04
        if name.startswith("laptop_"):
            assert q[q[:, 0] < -0.15, 1].mean() > q[q[:, 0] > 0.15, 1].mean() + 0.1
    for _ in range(10):
        mug = make_object("mug", rng).sample_points(2048, rng)
        assert 0.5 * (mug[:, 0].max() + mug[:, 0].min()) > 0.04
        lap = make_object("laptop", rng).sample_points(2048, rng)
        assert lap[lap[:, 0] < -0.15, 1].mean() > lap[lap[:, 0] > 0.15, 1].mean() + 0.1
