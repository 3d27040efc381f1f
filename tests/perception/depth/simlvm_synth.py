"""A tiny generated synthetic set shared by the simulated-lvm and precompute tests (made once per session).

The generator runs in a child process: rendering loads Mesa's LLVM, and importing triton afterwards in the
same process crashes it (see tests/data/conftest.py), so the test process never renders.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

GENERATE = """
import json, sys
from monodiff9d.data.synthetic import SynthConfig, generate
cfg = json.loads(sys.argv[2])
generate(sys.argv[1], SynthConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}))
"""
CONFIG = {"split": "train", "scenes": 2, "frames_per_scene": 2, "objects": [2, 4], "seed": 3}
_cache: dict[str, Path] = {}


def synth_set(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The read-only shared set (4 frames, 640x480, CAMERA/train of a synthetic root); copy it to write."""
    if "root" not in _cache:
        pytest.importorskip("monodiff9d.data.synthetic")
        out = tmp_path_factory.mktemp("simlvm_synth")
        proc = subprocess.run(
            [sys.executable, "-c", GENERATE, str(out), json.dumps(CONFIG)], capture_output=True, text=True, timeout=300
        )
        if proc.returncode != 0:
            if "OpenGL" in proc.stderr or "EGL" in proc.stderr:
                pytest.skip(f"synthetic generator unavailable: {proc.stderr.strip().splitlines()[-1]}")
            raise RuntimeError(f"synthetic generator failed:\n{proc.stderr}")
        _cache["root"] = out
    return _cache["root"]


def copy_set(tmp_path_factory: pytest.TempPathFactory, dest: Path) -> Path:
    """A private copy of the shared set at ``dest``."""
    shutil.copytree(synth_set(tmp_path_factory), dest)
    return dest
