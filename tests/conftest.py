"""Shared fixtures: paths to the read-only reference data beside the checkout, and a tiny pose model."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from segmenter_fixtures import seg_root, seg_trained  # noqa: F401  (fixtures shared by two test folders)
from tiny_models import tiny_pose_net

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MONODIFF9D_SHARED", REPO.parent / "shared"))


@pytest.fixture(scope="session")
def shared_dir() -> Path:
    if not SHARED.is_dir():
        pytest.fail(f"reference data folder {SHARED} not found (set MONODIFF9D_SHARED)")
    return SHARED


@pytest.fixture(scope="session")
def golden_dir(shared_dir: Path) -> Path:
    return shared_dir / "golden"


@pytest.fixture(scope="session")
def real275_dir(shared_dir: Path) -> Path:
    return shared_dir / "data" / "real275"


@pytest.fixture(scope="session")
def tiny_net():
    """``tiny_net(**overrides)`` builds the tiny network (e.g. ``diffusion=False`` for the regression twin)."""
    return tiny_pose_net


@pytest.fixture(scope="session")
def tiny_weights(tmp_path_factory) -> Path:
    """A weights file of the tiny network with the x0 diffusion preset, as ``train`` exports it."""
    from monodiff9d.diffusion.config import preset
    from monodiff9d.model.weights import save_checkpoint

    path = tmp_path_factory.mktemp("weights") / "model.pt"
    save_checkpoint(path, tiny_pose_net(), diffusion=preset("x0").to_dict(), provenance={"steps": 0})
    return path


@pytest.fixture(scope="session")
def release_dir(tiny_weights, tmp_path_factory) -> Path:
    """A weights folder laid out as ``weights/``: the tiny pose model as ``pose_model.pt`` beside links to the
    checkout's release depth network and segmenter (the real ones: what ``predict`` runs by default)."""
    from monodiff9d.release import RELEASE_FILES

    folder = tmp_path_factory.mktemp("release")
    (folder / RELEASE_FILES["pose"]).write_bytes(tiny_weights.read_bytes())
    for kind in ("depth", "segmenter"):
        real = REPO / "weights" / RELEASE_FILES[kind]
        if not real.is_file():
            pytest.fail(f"{real}: the release {kind} weights are missing from the checkout")
        (folder / RELEASE_FILES[kind]).symlink_to(real)
    return folder


@pytest.fixture
def release_weights(release_dir, monkeypatch) -> Path:
    """``$MONODIFF9D_WEIGHTS`` pointed at :func:`release_dir` for the test."""
    from monodiff9d.release import WEIGHTS_ENV

    monkeypatch.setenv(WEIGHTS_ENV, str(release_dir))
    return release_dir


@pytest.fixture
def one_torch_thread():
    """One torch thread for the test (restored after): two threads on two busy cores stall at every OpenMP barrier,
    and subprocesses started with ``OMP_NUM_THREADS=torch.get_num_threads()`` follow it."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


@pytest.fixture
def resolve_root_calls(monkeypatch) -> list:
    """The roots ``monodiff9d.data.frames.resolve_root`` is called with during the test, counted in every module that
    imported it by name (a test of how often a dataset root is resolved)."""
    import sys

    import monodiff9d.data.frames

    original, calls = monodiff9d.data.frames.resolve_root, []

    def counting(root=None):
        calls.append(root)
        return original(root)

    for mod in [m for name, m in sys.modules.items() if name.startswith("monodiff9d")]:
        if getattr(mod, "resolve_root", None) is original:
            monkeypatch.setattr(mod, "resolve_root", counting)
    return calls
