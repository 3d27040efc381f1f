"""Ctrl-C / SIGTERM in the training commands: stop at a step, checkpoint it, resume to the uninterrupted run.

The end-to-end tests run the real CLI in a child process (its own session, so a signal to its process
group reaches its DataLoader worker too, as a terminal's Ctrl-C does), signal it once a few steps are
logged, then resume in this process and compare with an uninterrupted run of the same config. The
child gets this process's torch thread count, so both run the same kernels (bitwise equal on the CPU).
"""

from __future__ import annotations

import csv
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest
import torch
from test_pose import pose_trainer, tiny_config

from monodiff9d.cli.main import main
from monodiff9d.model.weights import load_checkpoint
from monodiff9d.outputs import MARKER
from monodiff9d.training.interrupt import (
    Interrupted,
    StopRequest,
    TrainingInterrupted,
    raise_on_signals,
    stop_on_signals,
)
from tiny_models import TINY_DEPTH_SETS, TINY_MODEL

REPO = Path(__file__).resolve().parents[2]
SRC = REPO / "src"


pytestmark = pytest.mark.usefixtures("one_torch_thread")  # see tests/conftest.py


def _env() -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (str(SRC), env.get("PYTHONPATH")) if p)
    env["OMP_NUM_THREADS"] = str(torch.get_num_threads())  # the same kernels as this process
    return env


def _rows(path: Path) -> int:
    try:
        return max(0, len(path.read_text().splitlines()) - 1)
    except FileNotFoundError:
        return 0


@dataclass
class Stopped:
    returncode: int
    stdout: str
    stderr: str
    seconds: float  # from the signal to the process's exit


def signal_cli(argv: list[str], log: Path, rows: int, sig: int, *, group: bool = True, timeout: float = 180) -> Stopped:
    """Run ``monodiff9d ARGV`` in a child process; once ``log`` holds ``rows`` rows, send ``sig``."""
    cmd = [sys.executable, "-m", "monodiff9d.cli.main", *argv]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), start_new_session=True
    )
    deadline = time.monotonic() + timeout
    try:
        while _rows(log) < rows:
            if proc.poll() is not None:
                out, err = proc.communicate()
                pytest.fail(f"exited ({proc.returncode}) before {rows} rows were logged:\n{out}\n{err}")
            if time.monotonic() > deadline:
                pytest.fail(f"no {rows} rows in {log} after {timeout} s")
            time.sleep(0.005)
        t0 = time.monotonic()
        if group:
            os.killpg(proc.pid, sig)
        else:
            proc.send_signal(sig)
        out, err = proc.communicate(timeout=120)
        return Stopped(proc.returncode, out, err, time.monotonic() - t0)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def stop_line(command: str, stderr: str) -> re.Match:
    lines = [ln for ln in stderr.splitlines() if ln.startswith(f"monodiff9d {command}: stopped by")]
    assert len(lines) == 1, stderr
    m = re.fullmatch(
        rf"monodiff9d {command}: stopped by (SIG\w+) after step (\d+); checkpoint (\S+); resume with: (.+)", lines[0]
    )
    assert m, lines[0]
    return m


def leftovers(folder: Path) -> list[str]:
    """Temporary or partial files (what an interrupted atomic write could leave)."""
    return sorted(p.name for p in folder.rglob("*") if p.name.endswith((".tmp", ".partial")))


def _log(path: Path, columns: tuple[str, ...]) -> list[tuple[str, ...]]:
    return [tuple(r[c] for c in columns) for r in csv.DictReader(path.open())]


# --------------------------------------------------------------------------------------------------------------
# train
# --------------------------------------------------------------------------------------------------------------


def _pose_yaml(tmp_path: Path, root: Path, max_steps: int) -> Path:
    model = ", ".join(f"{k}: {list(v) if isinstance(v, tuple) else v}" for k, v in TINY_MODEL.items())
    cfg = tmp_path / "pose.yaml"
    cfg.write_text(
        f"model: {{preset: compact, {model}}}\ndiffusion: {{preset: paper}}\n"
        f"data: {{synthetic_root: {root}, batch_sizes: [4], num_workers: 1}}\n"
        f"max_steps: {max_steps}\nlog_every: 1\nckpt_every: 1000\nval_every: null\ntensorboard: false\n"
    )
    return cfg


def test_sigint_stops_train_at_a_step_and_the_resumed_run_equals_the_uninterrupted_one(tiny_synth, tmp_path, capsys):
    cfg = _pose_yaml(tmp_path, tiny_synth, max_steps=10)
    ref, part = tmp_path / "ref", tmp_path / "part"
    train = ["train", "--config", str(cfg), "--no-progress"]
    assert main([*train, "--set", f"out_dir={ref}"]) == 0, capsys.readouterr().err

    stopped = signal_cli([*train, "--set", f"out_dir={part}"], part / "train_log.csv", 3, signal.SIGINT)
    assert stopped.returncode == 130, stopped.stderr
    m = stop_line("train", stopped.stderr)
    step = int(m[2])
    assert m[1] == "SIGINT" and 3 <= step < 10
    assert Path(m[3]) == part / "checkpoints" / f"step_{step:08d}.pt"
    assert m[4] == f"monodiff9d train --config {cfg} --resume --set out_dir={part}"
    # the checkpoint of that step (and last.pt), nothing half-written, no model.pt of an unfinished run
    assert sorted(p.name for p in (part / "checkpoints").iterdir()) == ["last.pt", f"step_{step:08d}.pt"]
    assert torch.load(part / "checkpoints" / "last.pt", weights_only=True)["step"] == step
    assert not leftovers(part) and not (part / "model.pt").exists()
    assert [int(s) for (s,) in _log(part / "train_log.csv", ("step",))] == list(range(1, step + 1))
    assert stopped.seconds < 30  # the step, its checkpoint and the interpreter exit (seconds on a busy CPU)

    assert main([*train, "--resume", "--set", f"out_dir={part}"]) == 0
    assert f"from step {step} to 10" in capsys.readouterr().out
    cols = ("step", "loss", "lr")
    assert _log(part / "train_log.csv", cols) == _log(ref / "train_log.csv", cols)
    a, b = load_checkpoint(ref / "model.pt").state_dict(), load_checkpoint(part / "model.pt").state_dict()
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    ca = torch.load(ref / "checkpoints" / "last.pt", weights_only=True)
    cb = torch.load(part / "checkpoints" / "last.pt", weights_only=True)
    assert all(torch.equal(ca["model"][k], cb["model"][k]) for k in ca["model"])
    assert ca["optimizer"]["state"].keys() == cb["optimizer"]["state"].keys()
    assert all(
        torch.equal(ca["optimizer"]["state"][i][n], cb["optimizer"]["state"][i][n])
        for i in ca["optimizer"]["state"]
        for n in ca["optimizer"]["state"][i]
    )


def test_sigterm_to_the_process_group_stops_train_with_a_checkpoint_despite_its_workers(tiny_synth, tmp_path, capsys):
    """What SLURM's ``scancel`` (and its time limit) and ``kill -- -PGID`` send: SIGTERM to the whole group, the
    DataLoader worker included. The worker ignores it; the main process finishes its step, checkpoints it, prints the
    one line and exits 143 (the worker used to die first, and the run with it, in a DataLoader traceback and with
    no checkpoint of its last steps); the run resumes from there."""
    cfg = _pose_yaml(tmp_path, tiny_synth, max_steps=200)
    out = tmp_path / "slurm"
    train = ["train", "--config", str(cfg), "--no-progress", "--set", f"out_dir={out}"]
    stopped = signal_cli(train, out / "train_log.csv", 2, signal.SIGTERM, group=True)
    assert stopped.returncode == 143, stopped.stderr
    assert "Traceback" not in stopped.stderr and "DataLoader worker" not in stopped.stderr, stopped.stderr
    m = stop_line("train", stopped.stderr)
    step = int(m[2])
    assert m[1] == "SIGTERM" and Path(m[3]) == out / "checkpoints" / f"step_{step:08d}.pt" and step < 200
    assert torch.load(out / "checkpoints" / "last.pt", weights_only=True)["step"] == step
    assert main([*train, "--resume", "--set", f"max_steps={step + 1}"]) == 0
    assert f"from step {step} to {step + 1}" in capsys.readouterr().out


class _StopAt:
    """A progress bar that asks for a stop once the run reaches step ``at`` (as a signal would)."""

    def __init__(self, stop: StopRequest, at: int, signum: int = signal.SIGTERM) -> None:
        self.stop, self.at, self.signum = stop, at, signum

    def __call__(self, total: int, initial: int, **kw):
        self.n = initial
        return self

    def update(self, k: int) -> None:
        self.n += k
        if self.n >= self.at:
            self.stop.request(self.signum)

    def set_postfix(self, **kw) -> None:
        pass

    def close(self) -> None:
        pass


def test_a_stop_request_checkpoints_that_step_once_and_a_request_at_the_end_finishes(tiny_synth, tmp_path):
    stop = StopRequest()
    cfg = tiny_config(tiny_synth, tmp_path / "a", max_steps=5, ckpt_every=3)
    with pytest.raises(TrainingInterrupted) as e:
        pose_trainer(cfg, progress=_StopAt(stop, 3)).fit(stop=stop)
    assert (e.value.step, e.value.signum, e.value.exit_code) == (3, signal.SIGTERM, 143)
    assert isinstance(e.value, KeyboardInterrupt)
    assert e.value.checkpoint == tmp_path / "a/checkpoints/step_00000003.pt" and e.value.checkpoint.is_file()
    assert sorted(p.name for p in (tmp_path / "a/checkpoints").iterdir()) == ["last.pt", "step_00000003.pt"]
    # a stop asked for at the last step: the run is complete, so it finishes (and exports its weights)
    stop = StopRequest()
    logs = pose_trainer(cfg, resume=e.value.checkpoint, progress=_StopAt(stop, 5)).fit(stop=stop)
    assert [s.step for s in logs] == [4, 5] and (tmp_path / "a/model.pt").is_file()


def test_signal_handlers_are_installed_in_the_main_thread_only_and_restored():
    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    with stop_on_signals() as stop:
        assert signal.getsignal(signal.SIGINT) is not before[0]
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(0.01)
        assert stop.signum == signal.SIGTERM
        with pytest.raises(KeyboardInterrupt):  # a second signal stops at once
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(1)
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before
    with pytest.raises(Interrupted) as e, raise_on_signals():
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(1)
    assert e.value.exit_code == 143
    assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before

    seen = []

    def elsewhere():
        with stop_on_signals() as s:
            seen.append((s.requested, signal.getsignal(signal.SIGINT)))

    t = threading.Thread(target=elsewhere)
    t.start()
    t.join()
    assert seen == [(False, before[0])]


# --------------------------------------------------------------------------------------------------------------
# train-depth, train-segmenter (their own loops, the same behaviour)
# --------------------------------------------------------------------------------------------------------------

DEPTH_SETS = ["warmup_steps=1", "log_every=1", "ckpt_every=1000", "max_steps=200", *TINY_DEPTH_SETS]


def _sets(items: list[str]) -> list[str]:
    return [a for s in items for a in ("--set", s)]


def test_sigterm_stops_train_depth_with_a_checkpoint_the_resume_continues(tiny_synth, tmp_path, capsys):
    out = tmp_path / "depth"
    argv = ["train-depth", "--config", str(REPO / "configs" / "depth.yaml"), "--no-progress"]
    argv += _sets([*DEPTH_SETS, f"data_root={tiny_synth}", f"out_dir={out}"])
    stopped = signal_cli(argv, out / "train_log.csv", 2, signal.SIGTERM, group=False)
    assert stopped.returncode == 143, stopped.stderr
    m = stop_line("train-depth", stopped.stderr)
    step = int(m[2])
    assert m[1] == "SIGTERM" and Path(m[3]) == out / "checkpoints" / f"step_{step:08d}.pt" and step < 200
    assert "train-depth --config" in m[4] and m[4].endswith(
        f"--set threads=1 --set cpu_amp=false --set data_root={tiny_synth} --set out_dir={out}"
    )
    assert not leftovers(out) and not (out / "depth_net.pt").exists()
    assert stopped.seconds < 30  # the step, its checkpoint and the interpreter exit (seconds on a busy CPU)
    assert main([*argv, "--resume", "--set", f"max_steps={step + 2}"]) == 0
    assert f"from step {step} to {step + 2}" in capsys.readouterr().out
    assert [int(s) for (s,) in _log(out / "train_log.csv", ("step",))] == list(range(1, step + 3))


def test_sigint_stops_train_segmenter_with_a_resumable_checkpoint(tiny_synth, tmp_path, capsys):
    out = tmp_path / "seg"
    sets = [
        f"data_root={tiny_synth}",
        f"out_dir={out}",
        "net.min_size=96",
        "net.max_size=128",
        "net.anchor_sizes=[[8, 12], [16, 24], [32, 48], [64, 112]]",
        "net.rpn_batch_size_per_image=64",
        "net.box_batch_size_per_image=64",
        "train_min_sizes=[80, 96]",
        "val_dataset=null",
        "log_every=1",
        "ckpt_every=1000",
        "max_steps=100",
        "min_mask_pixels=4",
        "num_workers=1",
    ]
    argv = ["train-segmenter", "--config", str(REPO / "configs" / "segmenter.yaml"), "--no-progress", *_sets(sets)]
    stopped = signal_cli(argv, out / "train_log.csv", 1, signal.SIGINT)
    assert stopped.returncode == 130, stopped.stderr
    m = stop_line("train-segmenter", stopped.stderr)
    step = int(m[2])
    assert m[1] == "SIGINT" and Path(m[3]) == out / "checkpoints" / f"step_{step:08d}.pt" and step < 100
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["last.pt", f"step_{step:08d}.pt"]
    assert not leftovers(out)
    assert stopped.seconds < 30  # the step, its checkpoint and the interpreter exit (seconds on a busy CPU)
    assert main([*argv, "--resume", "--set", f"max_steps={step + 1}"]) == 0
    assert f"from step {step} to {step + 1}" in capsys.readouterr().out
    assert [int(s) for (s,) in _log(out / "train_log.csv", ("step",))] == list(range(1, step + 2))


# --------------------------------------------------------------------------------------------------------------
# DDP: every rank stops after the same step
# --------------------------------------------------------------------------------------------------------------


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _rank_pid(parent: int, rank: int, timeout: float = 60) -> int:
    """The pid of torchrun worker ``rank`` (a child of ``parent`` with ``RANK=rank`` in its environment)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for child in Path(f"/proc/{parent}/task/{parent}/children").read_text().split():
            try:
                env = Path(f"/proc/{child}/environ").read_bytes().split(b"\0")
            except OSError:
                continue
            if f"RANK={rank}".encode() in env:
                return int(child)
        time.sleep(0.05)
    pytest.fail(f"no worker of rank {rank} under pid {parent}")


@pytest.mark.slow
@pytest.mark.skipif(not Path("/proc/self/task").is_dir(), reason="finds the workers through /proc")
def test_ddp_sigint_to_one_rank_stops_every_rank_after_the_same_step(tiny_synth, tmp_path):
    """``torchrun`` with 2 CPU ranks, ``--force`` into an earlier run's folder; SIGINT reaches rank 1 only (the
    hardest case: torchrun forwards a terminal's Ctrl-C to every rank). Both ranks stop after the same step: rank 0
    prints the one line and has written that step's checkpoint, with both ranks' states, before any rank exits."""
    cfg = _pose_yaml(tmp_path, tiny_synth, max_steps=200)
    out = tmp_path / "ddp"
    out.mkdir()
    (out / MARKER).write_text("written by monodiff9d train\n")
    (out / "old.txt").write_text("an earlier run's file")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_addr", "127.0.0.1"]
    cmd += ["--master_port", str(_free_port()), "-m", "monodiff9d.cli.main", "train", "--config", str(cfg)]
    cmd += ["--no-progress", "--force", "--set", f"out_dir={out}", "--set", "device=cpu"]
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), start_new_session=True
    )
    try:
        rank1 = _rank_pid(proc.pid, 1)
        deadline = time.monotonic() + 240
        while _rows(out / "train_log.csv") < 3:
            assert proc.poll() is None and time.monotonic() < deadline, proc.communicate()
            time.sleep(0.005)
        assert not (out / "old.txt").exists()  # rank 0 cleared the folder before the ranks trained
        os.kill(rank1, signal.SIGINT)
        _, err = proc.communicate(timeout=240)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    m = stop_line("train", err)  # exactly one line: rank 0's
    step = int(m[2])
    assert m[1] == "SIGINT" and Path(m[3]) == out / "checkpoints" / f"step_{step:08d}.pt" and step < 200
    assert m[4].startswith("torchrun <the same torchrun options> -m monodiff9d.cli.main train --config")
    saved = torch.load(out / "checkpoints" / "last.pt", weights_only=True)
    assert saved["step"] == step and sorted(saved["generators"]) == ["noise_rank0", "noise_rank1"]
    assert sorted(p.name for p in (out / "checkpoints").iterdir()) == ["last.pt", f"step_{step:08d}.pt"]
    assert [int(s) for (s,) in _log(out / "train_log.csv", ("step",))] == list(range(1, step + 1))
    assert not leftovers(out) and (out / MARKER).is_file()
