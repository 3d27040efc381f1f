"""depth precompute: every file written atomically, resumable, shardable, batched; the CLI and its errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from types import MappingProxyType

import numpy as np
import pytest
from simlvm_synth import copy_set

from monodiff9d import perception
from monodiff9d.cli.main import main
from monodiff9d.data.codecs import read_depth_array
from monodiff9d.data.sources import DepthFile
from monodiff9d.perception.adapters import EstimatorDepth
from monodiff9d.perception.depth.precompute import (
    default_suffix,
    default_summary_path,
    env_shard,
    output_complete,
    parse_shard,
    precompute,
    precompute_depth,
    split_frames,
)

SUFFIX = "simulated_lvm_depth.npy"


@pytest.fixture
def root(tmp_path_factory, tmp_path):
    return copy_set(tmp_path_factory, tmp_path / "root")


def outputs(root, suffix=SUFFIX):
    return sorted(p.relative_to(root).as_posix() for p in root.rglob(f"*_{suffix}"))


def leftovers(root):
    return sorted(p.name for p in root.rglob("*.tmp"))


def test_names_and_parsers(monkeypatch):
    assert default_suffix("dinov2-dpt") == "dinov2_depth.npy"
    assert default_suffix("simulated-lvm") == SUFFIX
    assert default_suffix("depth-anything") == "depth_anything_depth.npy"
    assert parse_shard("1/4") == (1, 4)
    for bad in ("2/2", "x", "1/0", "-1/2", "1"):
        with pytest.raises(ValueError, match="shard"):
            parse_shard(bad)
    monkeypatch.delenv("RANK", raising=False)
    assert env_shard({}) is None and env_shard({"RANK": "1", "WORLD_SIZE": "3"}) == (1, 3)
    with pytest.raises(ValueError, match="RANK/WORLD_SIZE"):
        env_shard({"RANK": "3", "WORLD_SIZE": "3"})


def test_writes_every_frame_and_the_files_read_back(root):
    s = precompute(root, "simulated-lvm")
    frames = split_frames(root)
    assert [f.key for f in frames] == [f"CAMERA/train/0000{i}/000{j}" for i in (0, 1) for j in (0, 1)]
    assert (s.frames, s.done, s.skipped, s.failed) == (4, 4, 0, 0) and s.splits == ["synthetic/train"]
    assert s.estimator == "simulated-lvm" and s.simulated and s.metadata["simulated"] is True
    assert len(outputs(root)) == 4 and not leftovers(root)
    src = perception.depth_source("simulated-lvm")
    for ref in frames:
        rgb = ref.read_color()
        np.testing.assert_array_equal(DepthFile(SUFFIX)(ref, rgb, ref.intrinsics), src(ref, rgb, ref.intrinsics))
    saved = json.loads(default_summary_path(root, SUFFIX).read_text())
    assert saved["estimator"] == "simulated-lvm" and saved["simulated"] is True and saved["done"] == 4
    assert saved["images_per_second"] > 0

    again = precompute(root, "simulated-lvm", splits=["synthetic/train"])
    assert (again.done, again.skipped) == (0, 4)

    # A truncated file, a file of garbage and one of the wrong kind are redone; the rest are kept.
    paths = [f.side_file(SUFFIX) for f in frames]
    kept = paths[3].stat().st_mtime_ns
    paths[0].write_bytes(paths[0].read_bytes()[:-100])
    paths[1].write_bytes(b"not a numpy file")
    np.save(paths[2], np.zeros(5, np.float32))
    assert not any(output_complete(p) for p in paths[:3]) and output_complete(paths[3])
    redo = precompute(root, "simulated-lvm")
    assert (redo.done, redo.skipped) == (3, 1) and paths[3].stat().st_mtime_ns == kept
    assert all(output_complete(p, "full") for p in paths)
    assert precompute(root, "simulated-lvm", overwrite=True).done == 4


def test_shards_cover_every_frame_once(root, monkeypatch):
    monkeypatch.delenv("RANK", raising=False)
    monkeypatch.delenv("WORLD_SIZE", raising=False)
    a = precompute(root, "sensor", shard="0/2")
    first = outputs(root, "sensor_depth.npy")
    b = precompute(root, "sensor", shard=(1, 2))
    both = outputs(root, "sensor_depth.npy")
    # Shard 1 finds none of shard 0's frames done, and together they write all four.
    assert (a.done, b.done, b.skipped) == (2, 2, 0) and len(first) == 2 and len(both) == 4
    assert default_summary_path(root, "sensor_depth.npy", (1, 2)).name == "sensor_depth_precompute.shard-1-of-2.json"
    assert default_summary_path(root, "sensor_depth.npy", (1, 2)).is_file()
    keys = [f.key for f in split_frames(root)]
    assert first == sorted(f"{k}_sensor_depth.npy" for k in keys[0::2])

    # Under torchrun each rank takes its share.
    monkeypatch.setenv("RANK", "1")
    monkeypatch.setenv("WORLD_SIZE", "2")
    s = precompute(root, "sensor", suffix="env_depth.npy", summary_path=False)
    assert s.shard == "1/2" and outputs(root, "env_depth.npy") == sorted(f"{k}_env_depth.npy" for k in keys[1::2])


class Interrupting:
    """The sensor depth, but Ctrl-C on call ``at``."""

    name = "interrupting"

    def __init__(self, at):
        self.at, self.calls = at, 0

    def __call__(self, ref, rgb, intrinsics):
        self.calls += 1
        if self.calls == self.at:
            raise KeyboardInterrupt
        return ref.read_sensor_depth()


def test_an_interrupted_run_leaves_no_partial_file_and_the_next_completes(root, monkeypatch):
    frames = split_frames(root)
    with pytest.raises(KeyboardInterrupt):
        precompute_depth(frames, Interrupting(3), suffix="x_depth.npy")
    assert len(outputs(root, "x_depth.npy")) == 2 and not leftovers(root)

    # Interrupted while writing the file: the temporary file goes, the target never appears.
    real_save = np.save

    def half_save(f, arr, **kw):
        f.write(b"\x93NUMPY partial")
        raise KeyboardInterrupt

    monkeypatch.setattr(np, "save", half_save)
    with pytest.raises(KeyboardInterrupt):
        precompute_depth(frames, Interrupting(0), suffix="x_depth.npy")
    monkeypatch.setattr(np, "save", real_save)
    assert len(outputs(root, "x_depth.npy")) == 2 and not leftovers(root)

    s = precompute_depth(frames, Interrupting(0), suffix="x_depth.npy")
    assert (s.done, s.skipped) == (2, 2) and len(outputs(root, "x_depth.npy")) == 4
    for f in frames:
        np.testing.assert_array_equal(read_depth_array(f.side_file("x_depth.npy")), f.read_sensor_depth())


class Batching:
    """An image-only estimator with estimate_batch; image ``bad`` (by mean colour) fails."""

    name = "batching"
    metadata = MappingProxyType({"kind": "test"})

    def __init__(self, bad=None):
        self.batches, self.bad = [], bad

    def __call__(self, image, intrinsics):
        if self.bad is not None and image.mean() == self.bad:
            raise RuntimeError("cannot read this one")
        return np.full(image.shape[:2], intrinsics.fx / 1000, np.float32)

    def estimate_batch(self, images, intrinsics):
        self.batches.append(len(images))
        return np.stack([self(im, k) for im, k in zip(images, intrinsics, strict=True)])


def test_batches_and_failures(root):
    frames = split_frames(root)
    est = Batching()
    s = precompute_depth(frames, EstimatorDepth(est), suffix="b_depth.npy", batch_size=3)
    assert est.batches == [3] and s.done == 4 and s.metadata == {"kind": "test"} and s.source == "estimator:batching"
    # the estimator got the frame's own camera (the generator jitters it per frame)
    assert read_depth_array(frames[3].side_file("b_depth.npy"))[0, 0] == pytest.approx(
        frames[3].read_intrinsics().fx / 1000
    )

    bad = Batching(bad=frames[1].read_color().mean())
    s = precompute_depth(frames, EstimatorDepth(bad), suffix="c_depth.npy", batch_size=4)
    assert (s.done, s.failed) == (3, 1) and s.failures[0][0] == frames[1].key and "cannot read" in s.failures[0][1]
    assert not frames[1].side_file("c_depth.npy").exists()
    stop = precompute_depth(frames, EstimatorDepth(bad), suffix="d_depth.npy", max_failures=0)
    assert (stop.done, stop.failed) == (1, 1) and "more than 0" in stop.stopped


def test_estimates_and_files_of_the_wrong_kind_are_refused(root):
    # An estimator in millimetres (integers) fails each frame with the depth check's reason; nothing is written.
    frames = split_frames(root)

    class Millimetres:
        name = "mm"

        def __call__(self, ref, rgb, intrinsics):
            return np.round(ref.read_sensor_depth() * 1000).astype(np.uint16)

    s = precompute_depth(frames, Millimetres(), suffix="mm_depth.npy")
    assert (s.done, s.failed) == (0, 4) and "integer depth (uint16)" in s.failures[0][1]
    assert outputs(root, "mm_depth.npy") == []
    # A complete-looking file that every read would refuse (integers, or a header that overstates the data) is
    # not complete: the next run redoes it.
    path = frames[0].side_file("sensor_depth.npy")
    np.save(path, np.ones((4, 4), np.int64))
    assert not output_complete(path)
    np.save(path, np.ones((4, 4), np.float32))
    assert output_complete(path) and output_complete(path, "full")
    raw = path.read_bytes()
    path.write_bytes(raw.replace(b"(4, 4)", b"(4, 8)"))
    assert not output_complete(path) and not output_complete(path, "full")


def test_cli_runs_and_names_the_estimator(root, capsys):
    assert main(["depth", "precompute", str(root), "--estimator", "simulated-lvm", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert "estimator simulated-lvm (SIMULATED" in out and "4 done" in out and '"simulated": true' in out
    summary = root / "s.json"
    args = ["depth", "precompute", str(root), "--estimator", "simulated-lvm", "--split", "synthetic/train"]
    assert main([*args, "--option", "seed=3", "--suffix", "s3_depth.npy", "--summary", str(summary)]) == 0
    saved = json.loads(summary.read_text())
    assert saved["metadata"]["config"]["seed"] == 3 and saved["options"] == {"seed": 3} and saved["done"] == 4
    assert len(outputs(root, "s3_depth.npy")) == 4
    assert main([*args, "--no-progress"]) == 0 and "0 done, 4 skipped" in capsys.readouterr().out


def test_the_summary_replaces_only_an_earlier_summary_and_is_checked_before_any_frame(root, capsys):
    args = ["depth", "precompute", str(root), "--estimator", "simulated-lvm", "--no-progress"]
    notes = root / "notes.json"
    notes.write_text('{"my": "notes"}\n')
    for extra in ([], ["--force"]):  # --force redoes frames; it never makes another file a summary to replace
        assert main([*args, "--summary", str(notes), *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert err == (
            f"monodiff9d depth precompute: error: --summary {notes}: exists and monodiff9d did not write it; --force "
            "replaces only an earlier depth precompute output, so choose another file"
        )
    assert notes.read_text() == '{"my": "notes"}\n' and outputs(root) == []  # refused before any frame was done
    default = default_summary_path(root, SUFFIX)
    default.write_text("not JSON")
    assert main(args) == 2 and f"--summary (default) {default}: exists" in capsys.readouterr().err
    assert outputs(root) == []

    # an earlier summary is replaced on every run (the command resumes by design), one of an earlier version too
    default.unlink()
    assert main(args) == 0
    saved = json.loads(default.read_text())
    assert saved["written_by"] == "written by monodiff9d depth precompute" and saved["done"] == 4
    del saved["written_by"]
    default.write_text(json.dumps(saved))
    assert main(args) == 0 and json.loads(default.read_text())["skipped"] == 4
    # a precompute summary is its own command's: another command's JSON is not replaced
    default.write_text(json.dumps({"written_by": "written by monodiff9d evaluate"}))
    assert main(args) == 2 and "holds the output of monodiff9d evaluate" in capsys.readouterr().err


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--estimator", "nope"], "unknown depth backend 'nope'; known: .*simulated-lvm"),
        (["--estimator", "simulated-lvm", "--split", "Real/test"], "split Real/test: no Real/test_list.txt"),
        (["--estimator", "simulated-lvm", "--device", "cpu"], r"'simulated-lvm': unknown options \['device'\]"),
    ],
)
def test_cli_errors_name_the_argument(root, capsys, extra, message):
    assert main(["depth", "precompute", str(root), "--no-progress", *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith("monodiff9d depth precompute: error: ")
    assert __import__("re").search(message, err), err


def test_cli_rejects_bad_roots_splits_and_shards(tmp_path, capsys):
    assert main(["depth", "precompute", str(tmp_path / "missing"), "--estimator", "simulated-lvm"]) == 2
    assert "missing: dataset root is not a folder" in capsys.readouterr().err
    assert main(["depth", "precompute", str(tmp_path), "--estimator", "simulated-lvm"]) == 2
    assert "no NOCS-layout split found" in capsys.readouterr().err
    for flag, value, message in [
        ("--shard", "2/2", "argument --shard: shard '2/2': expected i/n with 0 <= i < n"),
        ("--shard", "x", "argument --shard: shard 'x': expected i/n"),
        ("--split", "test", "argument --split: split 'test': expected DATASET/SPLIT"),
        ("--batch-size", "0", "argument --batch-size: expected a positive integer"),
    ]:
        with pytest.raises(SystemExit) as e:
            main(["depth", "precompute", str(tmp_path), "--estimator", "simulated-lvm", flag, value])
        assert e.value.code == 2 and message in capsys.readouterr().err


# A child process running the CLI with a slow writer: each file stays half-written (not yet renamed) for a while,
# so a signal lands mid-frame, as it would during a real estimator's forward pass or write.
SLOW_CLI = """
import sys, time
import numpy as np
import monodiff9d.perception.depth.precompute as P
from monodiff9d.io import atomic_open

def slow_write(path, depth):
    with atomic_open(path) as f:
        np.save(f, np.ascontiguousarray(depth, dtype=np.float32), allow_pickle=False)
        f.flush()
        time.sleep(0.5)

P._write_depth = slow_write
from monodiff9d.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_signal_stops_the_cli_promptly_with_no_partial_file(root, sig, capsys):
    src = Path(__file__).resolve().parents[3] / "src"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(src), os.environ.get("PYTHONPATH")) if p)}
    argv = ["depth", "precompute", str(root), "--estimator", "simulated-lvm", "--no-progress"]
    proc = subprocess.Popen(
        [sys.executable, "-c", SLOW_CLI, *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 120
        while not outputs(root):
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.005)
        t0 = time.monotonic()
        os.killpg(proc.pid, sig)  # what a terminal's Ctrl-C (or a scheduler's SIGTERM) does
        _, err = proc.communicate(timeout=60)
        seconds = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == 128 + sig, err
    name = signal.Signals(sig).name
    assert f"monodiff9d depth precompute: stopped by {name}; the complete files are kept" in err
    assert seconds < 30  # the current frame's write is dropped at once; then the interpreter exits
    done = outputs(root)
    assert 1 <= len(done) < 4 and not leftovers(root)
    assert all(output_complete(root / p, "full") for p in done)
    # the next run does the rest; --force (or the old --overwrite) redoes every frame
    assert main(argv) == 0 and f"{4 - len(done)} done, {len(done)} skipped" in capsys.readouterr().out
    assert len(outputs(root)) == 4
    assert main([*argv, "--force"]) == 0 and "4 done, 0 skipped" in capsys.readouterr().out
    assert main([*argv, "--overwrite"]) == 0 and "4 done, 0 skipped" in capsys.readouterr().out


def test_force_is_the_documented_flag_and_overwrite_a_hidden_alias(capsys):
    with pytest.raises(SystemExit):
        main(["depth", "precompute", "--help"])
    help_text = capsys.readouterr().out
    assert "--force" in help_text and "--overwrite" not in help_text


def test_one_precompute_call_resolves_the_root_once(root, resolve_root_calls):
    """The root is resolved (``resolve_root``: the env default, ``~``, the folder check) once per call, and the
    resolved dataset is handed down to the split listing and the frame readers (it was resolved 4 times)."""
    s = precompute(str(root), "simulated-lvm", summary_path=False)
    assert s.done == 4 and s.splits == ["synthetic/train"]
    assert resolve_root_calls == [str(root)]
    resolve_root_calls.clear()
    assert precompute(root, "simulated-lvm", splits=["synthetic/train"], summary_path=False).skipped == 4
    assert len(resolve_root_calls) == 1
