"""The project's scene generator run in a child process, for test fixtures.

Rendering loads Mesa's LLVM into the process; importing triton (torch._dynamo, torchvision.ops) afterwards in the
same process crashes it, so a test process that also runs the networks never renders itself. Imported by basename
(``from synth_child import generate_in_child``).
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

_GENERATE = """
import json, sys
from monodiff9d.data.synthetic import SynthConfig, generate
from monodiff9d.geometry.camera import Intrinsics
spec = json.loads(sys.argv[2])
cam = {"intrinsics": Intrinsics(**spec["intrinsics"])} if spec["intrinsics"] else {}
for cfg in spec["configs"]:
    generate(sys.argv[1], SynthConfig(**cam, **{k: tuple(v) if isinstance(v, list) else v for k, v in cfg.items()}))
"""


def generate_in_child(out: Path, *configs: dict, intrinsics: dict | None = None) -> Path:
    """Generate the splits ``configs`` (:class:`~monodiff9d.data.synthetic.SynthConfig` fields) under ``out`` in a
    child process, with the camera ``intrinsics`` (:class:`~monodiff9d.geometry.camera.Intrinsics` fields; None: the
    generator's); skips the test where no OpenGL is available. Returns ``out``."""
    pytest.importorskip("monodiff9d.data.synthetic")
    spec = json.dumps({"configs": list(configs), "intrinsics": intrinsics})
    proc = subprocess.run(
        [sys.executable, "-c", _GENERATE, str(out), spec], capture_output=True, text=True, timeout=300
    )
    if proc.returncode != 0:
        if "OpenGL" in proc.stderr or "EGL" in proc.stderr:
            pytest.skip(f"synthetic generator unavailable: {proc.stderr.strip().splitlines()[-1]}")
        raise RuntimeError(f"synthetic generator failed:\n{proc.stderr}")
    return out
