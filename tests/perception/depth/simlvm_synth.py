"""A tiny generated synthetic set shared by the simulated-lvm and precompute tests (made once per session).

The generator runs in a child process: rendering loads Mesa's LLVM, and importing triton afterwards in the
same process crashes it (see tests/data/conftest.py), so the test process never renders.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from synth_child import generate_in_child

CONFIG = {"split": "train", "scenes": 2, "frames_per_scene": 2, "objects": [2, 4], "seed": 3}
_cache: dict[str, Path] = {}


def synth_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The read-only shared set (4 frames, 640x480, CAMERA/train of a synthetic root); copy it to write."""
    if "root" not in _cache:
        _cache["root"] = generate_in_child(tmp_path_factory.mktemp("simlvm_synth"), CONFIG)
    return _cache["root"]


def copy_set(tmp_path_factory: pytest.TempPathFactory, dest: Path) -> Path:
    """A private copy of the shared set at ``dest``."""
    shutil.copytree(synth_set(tmp_path_factory), dest)
    return dest
