"""A real SIGTERM to ``predict`` and ``evaluate`` running in a child process, while they fill their hidden
staging folder: the command exits 143 with one line, the staging folder is removed, and the earlier output in
``--out`` is exactly as it was (without the CLI's signal handling the default SIGTERM ended the process at once and
left ``.<out>.partial`` behind)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from monodiff9d.outputs import MARKER

SRC = Path(__file__).resolve().parents[2] / "src"
FRAME = "Real/test/scene_4/0004"


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() if p.is_file() else b"" for p in sorted(folder.rglob("*"))}


def _signal_when(argv: list[str], ready: Callable[[], bool], sig: int, timeout: float = 120) -> tuple[int, str]:
    """Run ``monodiff9d ARGV`` in a child; once ``ready()``, send it ``sig``; returns (exit code, stderr)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(SRC), os.environ.get("PYTHONPATH")]))}
    env["OMP_NUM_THREADS"] = "1"
    proc = subprocess.Popen(
        [sys.executable, "-m", "monodiff9d.cli.main", *argv],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    deadline = time.monotonic() + timeout
    try:
        while not ready():
            if proc.poll() is not None:
                pytest.fail(f"exited ({proc.returncode}) before it was signalled:\n{proc.communicate()[1]}")
            if time.monotonic() > deadline:
                pytest.fail(f"not ready after {timeout} s")
            time.sleep(0.002)
        proc.send_signal(sig)
        _, err = proc.communicate(timeout=60)
        return proc.returncode, err
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def _staging(out: Path) -> Path:
    return out.with_name(f".{out.name}.partial")


def _earlier_output(out: Path, command: str) -> dict[str, bytes]:
    """An earlier output of ``command`` in ``out``; returns the snapshot of ``out``'s parent (nothing else there)."""
    out.mkdir(parents=True)
    (out / MARKER).write_text(f"written by monodiff9d {command}\n")
    (out / "earlier.json").write_text('{"an": "earlier run"}\n')
    return _snapshot(out.parent)


def test_a_sigterm_during_predict_on_40_images_removes_the_staging_folder(real275_dir, tiny_weights, tmp_path):
    frame = real275_dir / FRAME
    images = tmp_path / "images"
    images.mkdir()
    for i in range(40):  # 40 photos with their NOCS masks beside them (links: the frame, 40 times)
        for part in ("color.png", "mask.png", "meta.txt"):
            (images / f"f{i:02d}_{part}").symlink_to(frame.parent / f"0004_{part}")
    out = tmp_path / "outs" / "out"
    before = _earlier_output(out, "predict")
    argv = [f"{images}/*_color.png", "--camera", "real275", "--checkpoint", str(tiny_weights), "--no-progress"]
    argv += ["--segmenter", "mask-files", "--segmenter-option", "instances=mask.png"]
    argv += ["--segmenter-option", "categories=meta.txt", "--out", str(out), "--force"]
    stage = _staging(out)

    def one_image_written() -> bool:
        return stage.is_dir() and any(p.suffix == ".json" for p in stage.iterdir())

    code, err = _signal_when(["predict", *argv], one_image_written, signal.SIGTERM)
    assert code == 143, err
    assert err.strip().splitlines() == ["monodiff9d predict: interrupted by SIGTERM; nothing half-written is left"]
    assert _snapshot(out.parent) == before  # the earlier output as it was, no staging folder beside it


def test_a_sigterm_while_evaluate_writes_its_report_removes_the_staging_folder(real275_dir, tiny_weights, tmp_path):
    out = tmp_path / "outs" / "out"
    before = _earlier_output(out, "evaluate")
    argv = ["evaluate", "--data", str(real275_dir), "--split", "real_test", "--checkpoint", str(tiny_weights)]
    argv += ["--no-progress", "--out", str(out), "--force"]
    stage = _staging(out)
    code, err = _signal_when(argv, stage.is_dir, signal.SIGTERM)
    assert code == 143, err
    assert err.strip().splitlines() == ["monodiff9d evaluate: interrupted by SIGTERM; nothing half-written is left"]
    assert _snapshot(out.parent) == before  # the earlier output as it was, no staging folder beside it
