"""``monodiff9d synth`` under a hostile user: interrupts (SIGINT to the command or to its process group,
SIGTERM), damaged frames, an older dataset without frame records, and a rerun with fewer scenes.

The command runs in child processes (rendering never happens in the test process). Small frames
(160x120) and 6 scenes x 30 frames keep a run at a few seconds, long enough to interrupt it once
some frames exist.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from monodiff9d.cli import synth as synth_cli
from monodiff9d.data.synthetic.writer import (
    FRAME_SUFFIXES,
    FrameState,
    encode_record,
    frame_paths,
    record_path,
    remove_partial_frames,
    verify_frame,
    write_frame,
)

SRC = Path(__file__).resolve().parents[3] / "src"
SCENES, FRAMES = 6, 30
ARGS = ["--scenes", str(SCENES), "--frames", str(FRAMES), "--seed", "5", "--intrinsics", "200,200,80,60,160,120"]
ARGS += ["--workers", "2", "--no-progress"]
# Measured on the 2-core development machine (shared with other jobs): the command exits 0.05-0.55 s
# after the signal (its workers are ended with SIGTERM at once); the bound leaves room for load.
EXIT_BOUND_S = 5.0


def _command(out: Path) -> list[str]:
    return [sys.executable, "-m", "monodiff9d.cli.main", "synth", "--out", str(out), *ARGS]


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(SRC)}


def _run(out: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run(_command(out), env=_env(), capture_output=True, text=True, timeout=300)
    if proc.returncode != 0 and ("OpenGL" in proc.stderr or "EGL" in proc.stderr):
        pytest.skip(f"synthetic generator unavailable: {proc.stderr.strip().splitlines()[-1]}")
    assert proc.returncode == 0, proc.stderr
    return proc


def _digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


def _scene_dirs(out: Path) -> list[Path]:
    return sorted(p for p in (out / "CAMERA" / "train").glob("*") if p.is_dir())


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> Path:
    """An uninterrupted run."""
    out = tmp_path_factory.mktemp("synth_ref") / "data"
    _run(out)
    return out


def _session_processes(sid: int) -> list[int]:
    """Pids of the live processes of session ``sid`` (the command started it: its workers belong to it)."""
    pids = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if fields[0] != "Z" and int(fields[3]) == sid:  # fields after the name: state, ppid, pgrp, session
            pids.append(int(stat.parent.name))
    return pids


def _interrupt(out: Path, how: str) -> tuple[subprocess.CompletedProcess, float]:
    """Start the command, send the signal once 3 frames are complete; returns its result and how long
    it took to exit after the signal."""
    proc = subprocess.Popen(
        _command(out), env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 120
        while len(list(out.glob("CAMERA/train/*/*_files.json"))) < 3:
            assert proc.poll() is None, "the command ended before it could be interrupted"
            assert time.monotonic() < deadline, "no frame written in 120 s"
            time.sleep(0.01)
        sent = time.monotonic()
        if how == "group":  # a terminal's Ctrl-C: SIGINT to every process of the group
            os.killpg(proc.pid, signal.SIGINT)
        else:
            proc.send_signal(signal.SIGTERM if how == "term" else signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
        took = time.monotonic() - sent
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    # The workers were ended before the command exited; the resource tracker leaves with it.
    deadline = time.monotonic() + 3
    while _session_processes(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _session_processes(proc.pid) == [], "processes of the interrupted command are still running"
    return subprocess.CompletedProcess(proc.args, proc.returncode, stdout, stderr), took


def _assert_only_complete_frames(out: Path) -> int:
    """No temporary file and no partial frame: a frame has its six files and its verified record, or nothing."""
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp")]
    complete = 0
    for sdir in _scene_dirs(out):
        for f in range(FRAMES):
            present = [p.is_file() for p in frame_paths(sdir, f).values()]
            if record_path(sdir, f).is_file():
                assert verify_frame(sdir, f).state is FrameState.COMPLETE
                complete += 1
            else:
                assert not any(present), f"{sdir.name}/{f:04d}: a partial frame is visible"
    meta = json.loads((out / "dataset.json").read_text())
    assert meta["splits"]["train"]["complete"] is False
    return complete


@pytest.mark.skipif(not Path("/proc/self/stat").is_file(), reason="reads the process table from /proc")
@pytest.mark.parametrize("how", ["parent", "group", "term"])
def test_interrupt_stops_at_once_and_the_rerun_completes_identically(how, reference, tmp_path):
    out = tmp_path / "data"
    result, took = _interrupt(out, how)
    assert took < EXIT_BOUND_S, f"exited {took:.2f} s after the signal"
    assert result.returncode == (143 if how == "term" else 130), result.stderr
    complete = _assert_only_complete_frames(out)
    assert 3 <= complete < SCENES * FRAMES
    assert result.stderr.strip().splitlines()[-1] == (
        f"interrupted; {complete} of {SCENES * FRAMES} frames complete, rerun the same command to resume"
    )
    if how != "parent":
        return  # the folder is in the same state in each case; resuming is checked once
    rerun = _run(out)
    assert f"{SCENES * FRAMES - complete} written, 0 of them repaired; {complete} verified complete" in rerun.stdout
    # Every file, dataset.json included, is byte-identical to an uninterrupted run.
    assert _digest(out) == _digest(reference)


def _cli(argv):
    parser = argparse.ArgumentParser(prog="monodiff9d")
    synth_cli.add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.run(args)


def test_rerun_repairs_damaged_frames_renders_unrecorded_ones_again_and_never_shrinks(reference, tmp_path, capsys):
    out = tmp_path / "data"
    shutil.copytree(reference, out)
    colour = out / "CAMERA/train/00001/0004_color.png"
    colour.write_bytes(colour.read_bytes()[: colour.stat().st_size // 2])  # truncated
    (out / "CAMERA/train/00004/0017_depth.png").write_bytes(b"")  # zero bytes
    # Scene 2 as the generator wrote it before frame records: its frames are rendered again.
    for rec in out.glob("CAMERA/train/00002/*_files.json"):
        rec.unlink()
    # Fewer scenes than the split holds: all 6 are kept (and verified), which the command says.
    argv = ["synth", "--out", str(out), *ARGS]
    argv[argv.index("--scenes") + 1] = "2"
    assert _cli(argv) == 0
    cap = capsys.readouterr()
    assert (
        "the train split holds 6 scenes; --scenes 2 does not shrink it (6 kept; use a new --out for a smaller split)"
        in cap.err
    )
    written = 2 + FRAMES
    assert f"{SCENES * FRAMES} frames ({written} written, 2 of them repaired; {SCENES * FRAMES - written} verified" in (
        cap.out
    )
    # The two damaged frames are rewritten and scene 2 rendered again, byte-identical to the originals.
    assert _digest(out) == _digest(reference)


# ------------------------------------------------------------------------------------------------
# The frame record, in process (no rendering).
# ------------------------------------------------------------------------------------------------


def _files(seed: int) -> dict[str, bytes]:
    return {s: f"{s} {seed}".encode() * (seed + 1) for s in FRAME_SUFFIXES}


def test_verify_frame_states(tmp_path):
    files = _files(3)
    assert verify_frame(tmp_path, 0).state is FrameState.UNRECORDED
    write_frame(tmp_path, 0, files, (1, 6))
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        [p.name for p in frame_paths(tmp_path, 0).values()] + ["0000_files.json"]
    )
    check = verify_frame(tmp_path, 0)
    assert check.state is FrameState.COMPLETE and check.class_ids == (1, 6)
    assert record_path(tmp_path, 0).read_bytes() == encode_record(0, files, (1, 6))  # deterministic
    colour = frame_paths(tmp_path, 0)["color.png"]
    colour.write_bytes(colour.read_bytes()[:-1] + b"X")  # same size, other content
    assert "content differs" in verify_frame(tmp_path, 0).reason
    colour.write_bytes(b"")
    assert "0 bytes" in verify_frame(tmp_path, 0).reason
    colour.unlink()
    assert verify_frame(tmp_path, 0).state is FrameState.DAMAGED
    write_frame(tmp_path, 0, files, (1, 6))
    assert verify_frame(tmp_path, 0).state is FrameState.COMPLETE
    record_path(tmp_path, 0).write_text("{")
    assert "unreadable" in verify_frame(tmp_path, 0).reason
    record_path(tmp_path, 0).write_text('{"format": "other"}')
    assert "not a frame record" in verify_frame(tmp_path, 0).reason


def test_remove_partial_frames(tmp_path):
    write_frame(tmp_path, 0, _files(0), (1,))
    write_frame(tmp_path, 1, _files(1), (2,))
    record_path(tmp_path, 1).unlink()  # frame 1: all files, no record (cut short before the commit)
    frame_paths(tmp_path, 2)["color.png"].write_bytes(b"x")  # frame 2: a file only
    (tmp_path / ".0002_depth.png.abc_12.tmp").write_bytes(b"half")  # atomic_open's temporary
    (tmp_path / "0002_dinov2_depth.npy").write_bytes(b"not ours")
    assert remove_partial_frames(tmp_path, 3) == 2
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == sorted(
        [p.name for p in frame_paths(tmp_path, 0).values()] + ["0000_files.json", "0002_dinov2_depth.npy"]
    )
    assert verify_frame(tmp_path, 0).state is FrameState.COMPLETE
