"""The one training harness: the pose network, the depth network and the segmenter all train through :class:`Trainer`.

A run is a :class:`TrainingTask`, what one network brings (its config, network, optimiser and LR schedule, batches,
loss, evaluation and weights file), driven by :class:`Trainer`, which does what every run shares:

* the step loop (:meth:`Trainer.fit`): one batch a step, the loss (under autocast when the config asks), backward,
  gradient clipping, the optimiser and LR-scheduler steps (torch's schedulers); a NaN or infinite loss stops the run
  with a ``FloatingPointError``;
* logs, rank 0 only: ``train_log.csv`` (a row every ``log_every`` steps and at the last), ``val_log.csv`` (every
  ``val_every``), TensorBoard scalars (``tensorboard/``) and a progress bar (the caller's factory). One
  :class:`CsvLog` writes both files; on resume it drops the rows an interrupted run logged past its checkpoint;
* checkpoints (:mod:`~monodiff9d.training.checkpoint`), written atomically every ``ckpt_every`` steps and at the
  last: ``checkpoints/step_XXXXXXXX.pt`` and ``checkpoints/last.pt``, holding the weights, the optimiser,
  LR-scheduler and grad-scaler states, every rank's RNG and generator states, the config and the provenance; at the
  end, the weights file the network's users load (``out_dir/<task.weights_name>``);
* exact resume: the batch of a step is a pure function of (seed, step, rank) (:class:`StepBatchSampler`), the
  loader never draws from the global RNG, and every random state is restored, so a resumed run continues the
  uninterrupted one bitwise (same device, same threads);
* provenance of every part: a run resumed in another process (another session, machine or commit) records each
  process's share in ``provenance()["parts"]`` (its git commit, steps, seconds, torch threads, device), so a weights
  file trained in parts says which code trained which steps;
* stop on SIGINT / SIGTERM: :meth:`Trainer.fit` polls a :class:`~monodiff9d.training.interrupt.StopRequest` (the
  CLI's :func:`~monodiff9d.training.interrupt.stop_on_signals`) at the end of every step; once it is set, that step
  is checkpointed and :class:`~monodiff9d.training.interrupt.TrainingInterrupted` raised, and ``--resume`` continues
  the same run. A terminal's Ctrl-C and SLURM's ``scancel`` (or its time limit) signal the whole process group, the
  DataLoader workers too: they ignore both signals (:func:`worker_init`), so the main process finishes its step,
  writes the checkpoint and shuts them down itself;
* DDP under ``torchrun`` (:mod:`~monodiff9d.training.distributed`): the task's training module wrapped in
  ``DistributedDataParallel``, each rank its own shard of the batch sequence, the logged loss the ranks' mean, rank 0
  alone writing files and validating. The ranks agree on the step they stop after (an all-reduce of their stop
  requests ends every step, SIGTERM winning over SIGINT), so a signal that reaches one rank only, or the ranks at
  different moments, stops them all after the same step; rank 0 has written that checkpoint (with every rank's
  random states) before any rank raises. A second signal stops a process at once (no checkpoint; the last complete
  one stays);
* the device check: a config asking for a device this machine lacks is a ``ValueError`` before anything is built.
"""

from __future__ import annotations

import abc
import csv
import dataclasses
import math
import time
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, ClassVar

import torch
from torch import nn

from monodiff9d.data.loaders import worker_init_fn as seed_worker
from monodiff9d.provenance import provenance as code_provenance
from monodiff9d.training.checkpoint import (
    load_training_checkpoint,
    rng_state,
    save_training_checkpoint,
    set_rng_state,
)
from monodiff9d.training.config import RunConfig
from monodiff9d.training.distributed import DistInfo, all_reduce_mean, barrier, cleanup, init_distributed
from monodiff9d.training.interrupt import StopRequest, TrainingInterrupted, ignore_stop_signals_in_worker

__all__ = [
    "CsvLog",
    "ProgressFactory",
    "StepBatchSampler",
    "StepLog",
    "Trainer",
    "TrainingTask",
    "step_loader",
    "worker_init",
]

#: ``(total, initial, desc=..., unit=...) -> bar`` with ``update(n)``, ``set_postfix(**kw)`` and ``close()`` (tqdm's).
ProgressFactory = Callable[..., Any]


@dataclasses.dataclass
class StepLog:
    """One optimisation step as the run logged it.

    Attributes:
        step: the step just taken (1-based: the run's step count after it).
        loss: the (all-reduced) loss of the step.
        lr: the learning rate the step used (the optimiser's first parameter group).
        samples_per_s: training samples a second (objects for the pose network, images for the others), all ranks,
            over the steps since the last log row (data loading included, validation and checkpoints not).
        parts: the loss's named parts (e.g. a detector's loss terms), this rank's.
    """

    step: int
    loss: float
    lr: float
    samples_per_s: float
    parts: dict[str, float] = dataclasses.field(default_factory=dict)


class TrainingTask(abc.ABC):
    """What one network brings to :class:`Trainer`: the pieces that differ between the pose network, the depth
    network and the segmenter. Everything else (the loop, logs, checkpoints, resume, signals, DDP) is the harness's.

    The harness calls, in order: :meth:`setup` (once the device and rank are known), :meth:`build_network` (under the
    run's seed), :meth:`make_optimizer`, :meth:`make_lr_scheduler`, then per run :meth:`prepare` and
    :meth:`batches`, per step :meth:`loss`, at validation steps :meth:`evaluate`, at the end :meth:`export`.
    """

    #: The training checkpoint's ``format`` (a reader of one network's checkpoints refuses another's).
    checkpoint_format: ClassVar[str]
    #: Sections of the config a resumed run must share with its checkpoint (the network's shape).
    resume_sections: ClassVar[tuple[str, ...]]
    #: The weights file :meth:`export` writes in ``out_dir`` at the end of the run.
    weights_name: ClassVar[str]
    #: Named parts of the loss, logged as their own columns (besides ``loss``).
    loss_parts: ClassVar[tuple[str, ...]] = ()
    #: Checkpoint formats of earlier versions a run cannot resume from -> what to tell the user.
    old_formats: ClassVar[Mapping[str, str]] = {}

    def __init__(self, config: RunConfig) -> None:
        #: The run's config, with its environment-dependent defaults filled in (what checkpoints record).
        self.config = config.resolved()
        self.info = DistInfo()

    # --- set-up ------------------------------------------------------------------------------------------
    def setup(self, info: DistInfo) -> None:
        """Called first, with the run's device and rank (the default keeps them in :attr:`info`)."""
        self.info = info

    @property
    def device(self) -> torch.device:
        return self.info.device

    @abc.abstractmethod
    def build_network(self, pretrained: bool) -> nn.Module:
        """The network (on the CPU; the harness moves it), built under the run's seed. ``pretrained``: a fresh run,
        so start from the config's pretrained weights, if any (a resumed run loads its checkpoint instead)."""

    def training_module(self, net: nn.Module) -> nn.Module:
        """What one training forward pass calls (the module DDP wraps); default: the network itself."""
        return net

    @abc.abstractmethod
    def make_optimizer(self, net: nn.Module) -> torch.optim.Optimizer:
        """The optimiser of ``net``'s trainable parameters (its first parameter group's rate is the one logged)."""

    @abc.abstractmethod
    def make_lr_scheduler(self, optimizer: torch.optim.Optimizer) -> torch.optim.lr_scheduler.LRScheduler:
        """A torch LR scheduler, stepped once after every optimiser step (its state is checkpointed)."""

    def generators(self) -> Mapping[str, torch.Generator]:
        """This rank's own random generators (e.g. the diffusion noise), checkpointed per rank; default none."""
        return {}

    @property
    def grad_clip_norm(self) -> float | None:
        """The global gradient-norm clip (None: off)."""
        return getattr(self.config, "grad_clip_norm", None)

    # --- data ----------------------------------------------------------------------------------------------
    def check_inputs(self) -> None:
        """Raise (``FileNotFoundError`` / ``ValueError`` naming the key) when what the run reads is not there: its
        data roots and their frame lists, a pretrained start. The commands call it before they claim the output
        folder, so a run that cannot start leaves none behind; it writes nothing. Default: nothing to check (a task
        that reads its frames when built, as :class:`~monodiff9d.training.frames.FrameSetTraining`, has checked)."""
        return None

    def prepare(self, progress: ProgressFactory | None = None) -> None:
        """Read what the run needs before its first step (e.g. frames into memory), with a progress bar from
        ``progress`` if given. Called by :meth:`Trainer.fit`; default: nothing."""
        return None

    @abc.abstractmethod
    def batches(self, start_step: int, generator: torch.Generator) -> Iterable[Any]:
        """The batches of steps ``start_step .. max_steps - 1`` of this rank, one per step (see
        :func:`step_loader`); ``generator`` is the loader's (so the global RNG is never drawn from)."""

    def batch_size(self, batch: Any) -> int:
        """The training samples in ``batch`` (for the rate); default ``len(batch)``."""
        return len(batch)

    # --- one step ------------------------------------------------------------------------------------------
    def train_mode(self, net: nn.Module) -> None:
        """Put the network in training mode (default ``net.train()``; e.g. keep frozen BatchNorm statistics)."""
        net.train()

    @abc.abstractmethod
    def loss(self, module: nn.Module, batch: Any) -> tuple[torch.Tensor, Mapping[str, float]]:
        """The scalar loss of ``batch`` through ``module`` (the :meth:`training_module`, DDP-wrapped under torchrun)
        and its named parts (:attr:`loss_parts`). Runs under the harness's autocast."""

    # --- evaluation and output --------------------------------------------------------------------------------
    def evaluate(self, net: nn.Module) -> Mapping[str, float | None] | None:
        """The validation metrics of the current network (a row of ``val_log.csv``); None: no validation set."""
        return None

    def provenance(self) -> dict[str, Any]:
        """What this run trains on (data root, split, frames, pretrained start, ...), for the weights' provenance."""
        return {}

    def extra_state(self) -> dict[str, Any]:
        """Small task state a resumed run needs (plain values), stored in the checkpoint."""
        return {}

    def load_extra_state(self, state: Mapping[str, Any]) -> None:
        """Restore :meth:`extra_state` (called on resume)."""
        return None

    @abc.abstractmethod
    def export(self, net: nn.Module, path: Path, provenance: Mapping[str, Any]) -> Path:
        """Write the weights file the network's users load (atomically) at ``path``; returns the path."""


# ---------------------------------------------------------------------------------------------------------------
# Data: one batch per step, a pure function of (seed, step, rank)
# ---------------------------------------------------------------------------------------------------------------


class StepBatchSampler(torch.utils.data.Sampler[list]):
    """The keys of the batches of steps ``start_step .. end_step - 1`` of one rank.

    Global batch ``g = step * world_size + rank`` is ``batch_keys(g)``, a pure function of ``g`` (and the task's
    seed), so every rank draws its own shard of one batch sequence (DDP sharded sampling) and a resumed run continues
    at exactly the batch an uninterrupted run would have drawn next, without replaying any data.
    """

    def __init__(
        self, batch_keys: Callable[[int], list], start_step: int, end_step: int, rank: int = 0, world_size: int = 1
    ) -> None:
        if not 0 <= start_step <= end_step:
            raise ValueError(f"StepBatchSampler: expected 0 <= start_step <= end_step, got {start_step}, {end_step}")
        if not 0 <= rank < world_size:
            raise ValueError(f"StepBatchSampler: rank {rank} outside world size {world_size}")
        self.batch_keys = batch_keys
        self.start_step, self.end_step = int(start_step), int(end_step)
        self.rank, self.world_size = int(rank), int(world_size)

    def __len__(self) -> int:
        return self.end_step - self.start_step

    def batch(self, step: int) -> list:
        """The keys of this rank's batch at ``step``."""
        return self.batch_keys(step * self.world_size + self.rank)

    def __iter__(self) -> Iterator[list]:
        for step in range(self.start_step, self.end_step):
            yield self.batch(step)


def worker_init(worker_id: int) -> None:
    """The harness's DataLoader ``worker_init_fn``: the worker's global RNGs seeded from torch's per-worker seed, and
    SIGINT and SIGTERM ignored (the main process stops at a step boundary and shuts its workers down)."""
    seed_worker(worker_id)
    ignore_stop_signals_in_worker(worker_id)


def step_loader(
    dataset: torch.utils.data.Dataset,
    sampler: StepBatchSampler,
    *,
    collate_fn: Callable[[list], Any],
    num_workers: int,
    generator: torch.Generator,
    pin_memory: bool = False,
    prefetch_factor: int = 2,
) -> torch.utils.data.DataLoader:
    """A DataLoader over ``sampler``'s steps with the harness's worker set-up (:func:`worker_init`) and its own
    ``generator`` (a loader that drew its workers' base seed from the global RNG would shift every later draw of
    that RNG between a resumed run and an uninterrupted one)."""
    extra: dict[str, Any] = {"worker_init_fn": worker_init, "prefetch_factor": prefetch_factor} if num_workers else {}
    return torch.utils.data.DataLoader(
        dataset,
        batch_sampler=sampler,
        collate_fn=collate_fn,
        num_workers=num_workers,
        pin_memory=pin_memory,
        generator=generator,
        **extra,
    )


# ---------------------------------------------------------------------------------------------------------------
# Logs
# ---------------------------------------------------------------------------------------------------------------


class CsvLog:
    """An append-only CSV file, flushed after every row, so a crash loses no row.

    The header is written when the file is new; a file that exists (a resumed run) keeps its rows up to step
    ``keep_until`` (the first column) and loses those an interrupted run wrote past its checkpoint. Close it (or use
    it as a context manager) when done.
    """

    def __init__(self, path: str | Path, header: Sequence[str], keep_until: int | None = None) -> None:
        self.path = Path(path)
        if keep_until is not None and self.path.exists():
            with self.path.open(newline="") as f:
                rows = list(csv.reader(f))
            kept = rows[:1] + [r for r in rows[1:] if r and _step(r[0]) <= keep_until]
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerows(kept)
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._f = self.path.open("a", newline="")
        self._w = csv.writer(self._f)
        if new:
            self._w.writerow(list(header))
            self._f.flush()

    def write(self, row: Sequence[Any]) -> None:
        self._w.writerow(list(row))
        self._f.flush()

    def close(self) -> None:
        self._f.close()

    def __enter__(self) -> CsvLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _step(text: str) -> float:
    try:
        return int(text)
    except ValueError:
        return math.inf  # not a step: a damaged row, dropped with the rows past the checkpoint


def _fmt(v: Any) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6f}"
    return str(v)


class _Logs:
    """The run's CSV files, TensorBoard writer and progress bar (rank 0; nothing elsewhere)."""

    def __init__(self, trainer: Trainer) -> None:
        cfg, task = trainer.cfg, trainer.task
        self.out_dir = trainer.out_dir
        self.start = trainer.step
        self.train = CsvLog(
            self.out_dir / "train_log.csv", ["step", "loss", *task.loss_parts, "lr", "samples_per_s"], self.start
        )
        self.val: CsvLog | None = None
        self.tb = None
        if cfg.tensorboard:
            from torch.utils.tensorboard import SummaryWriter

            self.tb = SummaryWriter(log_dir=str(self.out_dir / "tensorboard"), purge_step=self.start + 1)
        self.bar = trainer.progress(cfg.max_steps, self.start, desc="train", unit="step") if trainer.progress else None
        self.parts = task.loss_parts

    def step(self, log: StepLog, row: bool) -> None:
        if self.bar is not None:
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{log.loss:.4f}", lr=f"{log.lr:.2e}", samples_s=f"{log.samples_per_s:.1f}")
        if not row:
            return
        parts = [f"{log.parts.get(k, 0.0):.6f}" for k in self.parts]
        self.train.write([log.step, f"{log.loss:.6f}", *parts, f"{log.lr:.6e}", f"{log.samples_per_s:.2f}"])
        if self.tb is not None:
            scalars = {"loss": log.loss, "lr": log.lr, "samples_per_s": log.samples_per_s, **log.parts}
            for k, v in scalars.items():
                self.tb.add_scalar(f"train/{k}", v, log.step)

    def validation(self, step: int, metrics: Mapping[str, float | None]) -> None:
        if self.val is None:
            self.val = CsvLog(self.out_dir / "val_log.csv", ["step", *metrics], self.start)
        self.val.write([step, *(_fmt(v) for v in metrics.values())])
        if self.tb is not None:
            for k, v in metrics.items():
                if isinstance(v, (int, float)) and not isinstance(v, bool):
                    self.tb.add_scalar(f"val/{k}", v, step)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
        for f in (self.train, self.val):
            if f is not None:
                f.close()
        if self.tb is not None:
            self.tb.close()


class _Rate:
    """Training samples a second since the last log row (the time of checkpoints and validations excluded)."""

    def __init__(self) -> None:
        self.restart()

    def restart(self) -> None:
        self.t, self.n = time.perf_counter(), 0

    def exclude(self, seconds: float) -> None:
        self.t += seconds

    def add(self, n: int, now: float) -> float:
        self.n += n
        return self.n / max(now - self.t, 1e-9)


#: What :meth:`Trainer._next_batch` returns when the loader is done.
_END = object()


# ---------------------------------------------------------------------------------------------------------------
# The harness
# ---------------------------------------------------------------------------------------------------------------


def _earlier_parts(ck: Mapping[str, Any], step: int) -> list[dict[str, Any]]:
    """The parts of the run a checkpoint at ``step`` holds (:meth:`Trainer._part` records), ending at ``step``.

    A checkpoint written before parts were recorded stands for one part, rebuilt from its provenance (its code and
    time; the steps from 0). A part that went on past the checkpoint (an interrupted process whose later steps were
    lost) ends at the checkpoint's step.
    """
    prov = ck.get("provenance") if isinstance(ck.get("provenance"), Mapping) else {}
    parts = prov.get("parts")
    if not isinstance(parts, list) or not all(isinstance(p, Mapping) for p in parts):
        parts = [
            {
                "git_commit": prov.get("git_commit"),
                "from_step": 0,
                "to_step": step,
                "train_seconds": prov.get("train_seconds"),
                "threads": None,
                "device": prov.get("device"),
                "world_size": prov.get("world_size"),
                "started_at": None,
            }
        ]
    out = [dict(p) for p in parts]
    out[-1]["to_step"] = step
    return out


class Trainer:
    """Runs a :class:`TrainingTask` (see the module docstring); call :meth:`fit`.

    Args:
        task: what is trained (:class:`~monodiff9d.training.pose.PoseTraining`,
            :class:`~monodiff9d.training.depth.DepthTraining`,
            :class:`~monodiff9d.training.segmenter.SegmenterTraining`).
        resume: a training checkpoint of this run to continue from (None: start fresh).
        progress: a progress-bar factory (:data:`ProgressFactory`, e.g. tqdm's constructor); None: silent.
        info: the distributed context (default: from the torchrun environment and the config's device).

    Raises:
        ValueError: the config's device is not on this machine, or ``resume`` is not a checkpoint of this run
            (another network, another format, weights that do not fit); the message names the file.
    """

    def __init__(
        self,
        task: TrainingTask,
        resume: str | Path | None = None,
        progress: ProgressFactory | None = None,
        info: DistInfo | None = None,
    ) -> None:
        self.task = task
        self.cfg = cfg = task.config
        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        self.info = info or init_distributed(cfg.device)
        self.device = self.info.device
        self.out_dir = Path(cfg.out_dir)
        self.progress = progress
        self.code = code_provenance()  # the code this process runs, as imported (not as the checkout may change)
        self.started_at = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        task.setup(self.info)
        torch.manual_seed(cfg.seed + self.info.rank)
        self.net = task.build_network(pretrained=resume is None).to(self.device)
        self.optimizer = task.make_optimizer(self.net)
        self.lr_scheduler = task.make_lr_scheduler(self.optimizer)
        if self.device.type == "cuda":
            self.use_amp = cfg.amp
            self.amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        else:
            # bfloat16 autocast on the CPU only when asked (cpu_amp): fast where the CPU has AMX or AVX512-BF16,
            # slower than float32 where it has neither.
            self.use_amp = cfg.cpu_amp and self.device.type == "cpu"
            self.amp_dtype = torch.bfloat16
        self.grad_scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp and self.amp_dtype == torch.float16)
        self.step = 0
        self.train_seconds = 0.0
        #: The earlier parts of a run resumed across processes (machines, sessions, commits): one
        #: :meth:`_part` record each, so a weights file says which code trained which steps.
        self.earlier_parts: list[dict[str, Any]] = []
        if resume is not None:
            self._resume(Path(resume))
        self.first_step = self.step
        self._seconds_before = self.train_seconds
        self.module = task.training_module(self.net)
        if self.info.enabled:
            ids = [self.device.index] if self.device.type == "cuda" else None
            self.module = nn.parallel.DistributedDataParallel(self.module, device_ids=ids)

    # --- state -------------------------------------------------------------------------------------------------
    def provenance(self) -> dict[str, Any]:
        """Where the weights come from: the code, the run (steps, seed, time, device) and the task's data."""
        return {
            **self.code,  # the git commit and the versions of monodiff9d, torch and torchvision
            "saved_at": time.strftime("%Y-%m-%dT%H:%M:%S%z"),  # now, not when the process read its code
            "steps": self.step,
            "max_steps": self.cfg.max_steps,
            "seed": self.cfg.seed,
            "train_seconds": round(self.train_seconds, 1),
            "device": str(self.device),
            "world_size": self.info.world_size,
            **self.task.provenance(),
            "train_config": self.cfg.to_dict(),
            "parts": [*self.earlier_parts, self._part()],
        }

    def _part(self) -> dict[str, Any]:
        """This process's share of the run: its code, the steps it trained, their time and its torch threads."""
        return {
            "git_commit": self.code.get("git_commit"),
            "from_step": self.first_step,
            "to_step": self.step,
            "train_seconds": round(self.train_seconds - self._seconds_before, 1),
            "threads": torch.get_num_threads(),
            "device": str(self.device),
            "world_size": self.info.world_size,
            "started_at": self.started_at,
        }

    def _resume(self, path: Path) -> None:
        # Read onto the CPU: the RNG states must reach torch's setters as CPU byte tensors, and load_state_dict
        # copies the weights and optimiser state onto the network's device itself.
        ck = load_training_checkpoint(path, self.task.checkpoint_format, "cpu", old_formats=self.task.old_formats)
        saved = ck.get("config") if isinstance(ck.get("config"), Mapping) else {}
        mine = self.cfg.to_dict()
        for key in self.task.resume_sections:
            if saved.get(key) != mine[key]:
                raise ValueError(f"{path}: the checkpoint's {key} config differs from this run's")
        try:
            self.net.load_state_dict(ck["model"])
            self.optimizer.load_state_dict(ck["optimizer"])
            if ck.get("scheduler") is not None:
                self.lr_scheduler.load_state_dict(ck["scheduler"])
            if ck.get("grad_scaler"):
                self.grad_scaler.load_state_dict(ck["grad_scaler"])
            self.step = int(ck["step"])
        except (RuntimeError, ValueError, KeyError, TypeError) as e:
            raise ValueError(f"{path}: its weights or optimiser state do not fit this run's network ({e})") from e
        rank = self.info.rank
        gens = ck.get("generators") or {}
        for name, gen in self.task.generators().items():
            key = f"{name}_rank{rank}"
            if key not in gens:
                raise ValueError(f"{path}: no {name}-generator state for rank {rank} (saved with fewer ranks?)")
            gen.set_state(gens[key].detach().to(device="cpu", dtype=torch.uint8))  # CPU bytes, whatever the device
        extra = ck.get("extra") or {}
        per_rank = extra.get("rng_per_rank")
        if per_rank and rank >= len(per_rank):
            raise ValueError(f"{path}: no RNG state for rank {rank} (saved with {len(per_rank)} ranks)")
        set_rng_state(per_rank[rank] if per_rank else ck["rng"])
        self.train_seconds = float(extra.get("train_seconds", 0.0))
        self.earlier_parts = _earlier_parts(ck, self.step)
        self.task.load_extra_state(extra.get("task") or {})
        self._sync_lr()

    def _sync_lr(self) -> None:
        """Set the rate of the next step from this run's schedule: a pure function of the step under the current
        config, so a run resumed with another ``max_steps`` (a cosine's end) or LR setting follows it from its first
        step on, not from the rate the checkpoint's optimiser state holds (which the earlier config computed)."""
        s = self.lr_scheduler
        if isinstance(s, torch.optim.lr_scheduler.LambdaLR):
            for g, base, fn in zip(self.optimizer.param_groups, s.base_lrs, s.lr_lambdas, strict=True):
                g["lr"] = base * fn(s.last_epoch)
            s._last_lr = [g["lr"] for g in self.optimizer.param_groups]

    def save(self, name: str | None = None) -> Path | None:
        """Write ``checkpoints/step_XXXXXXXX.pt`` (or ``name``) and ``checkpoints/last.pt``; returns the first.

        Collective under DDP: every rank's generator and RNG states are gathered, so a resume is exact on every
        rank; rank 0 writes (the others return None).
        """
        mine = ({k: g.get_state() for k, g in self.task.generators().items()}, rng_state())
        states = [mine]
        if self.info.enabled:
            states = [None] * self.info.world_size
            torch.distributed.all_gather_object(states, mine)
        if not self.info.is_main:
            return None
        ck_dir = self.out_dir / "checkpoints"
        kw = dict(
            format=self.task.checkpoint_format,
            model=self.net,
            optimizer=self.optimizer,
            scheduler=self.lr_scheduler,
            step=self.step,
            config=self.cfg.to_dict(),
            generators={f"{k}_rank{r}": g.cpu() for r, (gens, _) in enumerate(states) for k, g in gens.items()},
            extra={
                "rng_per_rank": [s for _, s in states],
                "train_seconds": self.train_seconds,
                "task": self.task.extra_state(),
            },
            grad_scaler=self.grad_scaler.state_dict() if self.grad_scaler.is_enabled() else None,
            provenance=self.provenance(),
        )
        path = save_training_checkpoint(ck_dir / (name or f"step_{self.step:08d}.pt"), **kw)
        save_training_checkpoint(ck_dir / "last.pt", **kw)
        return path

    def export(self, path: str | Path | None = None) -> Path:
        """Write the weights file (default ``out_dir/<task.weights_name>``) with the provenance; returns its path."""
        path = Path(path) if path is not None else self.out_dir / self.task.weights_name
        return self.task.export(self.net, path, self.provenance())

    # --- one step ------------------------------------------------------------------------------------------------
    def train_step(self, batch: Any) -> tuple[float, dict[str, float]]:
        """One optimisation step on ``batch``; returns the (all-reduced) loss and this rank's named loss parts."""
        self.task.train_mode(self.net)
        with torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.use_amp):
            loss, parts = self.task.loss(self.module, batch)
        self.optimizer.zero_grad(set_to_none=True)
        self.grad_scaler.scale(loss).backward()
        clip = self.task.grad_clip_norm
        if clip is not None:
            self.grad_scaler.unscale_(self.optimizer)
            params = [p for g in self.optimizer.param_groups for p in g["params"]]
            torch.nn.utils.clip_grad_norm_(params, clip)
        self.grad_scaler.step(self.optimizer)
        self.grad_scaler.update()
        self.lr_scheduler.step()
        self.step += 1
        return float(all_reduce_mean(loss.detach().float(), self.info)), {k: float(v) for k, v in parts.items()}

    # --- the loop ------------------------------------------------------------------------------------------------
    def _agreed_stop(self, stop: StopRequest | None) -> int | None:
        """The signal every rank stops on after this step (None: go on). Under DDP an all-reduce of the ranks'
        requests (SIGTERM, the larger number, wins over SIGINT), which also serves as the end-of-step barrier."""
        mine = stop.signum if stop is not None and stop.signum is not None else 0
        if not self.info.enabled:
            return mine or None
        t = torch.tensor([mine], dtype=torch.int64, device=self.device)
        torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
        return int(t.item()) or None

    def _due(self, every: int | None) -> bool:
        return every is not None and (self.step % every == 0 or self.step == self.cfg.max_steps)

    def evaluate(self) -> Mapping[str, float | None] | None:
        """The task's validation metrics of the current network (None: no validation set)."""
        return self.task.evaluate(self.net)

    def fit(self, stop: StopRequest | None = None) -> list[StepLog]:
        """Train until ``max_steps`` (see the module docstring); returns this process's step logs.

        Args:
            stop: polled at the end of each step; once set (by a signal, see
                :func:`~monodiff9d.training.interrupt.stop_on_signals`, or by :meth:`StopRequest.request`), that step is
                checkpointed and :class:`~monodiff9d.training.interrupt.TrainingInterrupted` raised.

        Raises:
            TrainingInterrupted: stopped on request (the step, its checkpoint and the signal).
            FloatingPointError: the loss became NaN or infinite (the last checkpoint stays).
        """
        main = self.info.is_main
        if main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        logs: list[StepLog] = []
        board: _Logs | None = None
        try:
            self.task.prepare(self.progress if main else None)
            board = _Logs(self) if main else None
            loader_gen = torch.Generator().manual_seed(self.cfg.seed * 7919 + self.info.rank)
            batches = iter(self.task.batches(self.step, loader_gen))
            rate = _Rate()
            while self.step < self.cfg.max_steps:
                t0 = time.perf_counter()
                batch = self._next_batch(batches, stop)
                if batch is _END:
                    break
                logs.append(self._logged_step(batch, t0, rate))
                self._after_step(logs[-1], board, rate, stop)
            if main and self.step >= self.cfg.max_steps:
                self.export()
        finally:
            if board is not None:
                board.close()
            cleanup(self.info)
        return logs

    def _next_batch(self, batches: Iterator[Any], stop: StopRequest | None) -> Any:
        """The next step's batch (``_END`` when the loader is done)."""
        try:
            return next(batches)
        except StopIteration:
            return _END
        except Exception:
            # A loader that fails while a stop is under way (a worker that a group signal reached before it could
            # ignore it): the last step is complete, so stop there as asked (one process: no rank to agree with).
            if stop is not None and stop.requested and self.step > 0 and not self.info.enabled:
                self._interrupt(stop.signum, saved=False)
            raise

    def _logged_step(self, batch: Any, t0: float, rate: _Rate) -> StepLog:
        """One optimisation step (:meth:`train_step`) and its log; a NaN or infinite loss stops the run."""
        lr = float(self.optimizer.param_groups[0]["lr"])
        loss, parts = self.train_step(batch)
        if not math.isfinite(loss):
            raise FloatingPointError(f"loss is {loss} at step {self.step}; stopping (lower the learning rate?)")
        now = time.perf_counter()
        self.train_seconds += now - t0
        samples_per_s = rate.add(self.task.batch_size(batch) * self.info.world_size, now)
        return StepLog(self.step, loss, lr, samples_per_s, parts)

    def _after_step(self, log: StepLog, board: _Logs | None, rate: _Rate, stop: StopRequest | None) -> None:
        """What the end of a step may bring: a log row, a checkpoint, a validation, a stop."""
        row = self._due(self.cfg.log_every)
        if board is not None:
            board.step(log, row)
        if row:
            rate.restart()
        t0 = time.perf_counter()
        saved = self._due(self.cfg.ckpt_every)
        if saved:
            self.save()
        if self.info.is_main and self._due(self.cfg.val_every):
            metrics = self.evaluate()
            if metrics is not None and board is not None:
                board.validation(self.step, metrics)
        rate.exclude(time.perf_counter() - t0)  # checkpoints and validation are not training time
        signum = self._agreed_stop(stop)
        if signum is not None and self.step < self.cfg.max_steps:
            self._interrupt(signum, saved)

    def _interrupt(self, signum: int, saved: bool) -> None:
        if not saved:
            self.save()
        barrier(self.info)  # rank 0 has written the checkpoint before any rank leaves
        raise TrainingInterrupted(self.step, self.out_dir / "checkpoints" / f"step_{self.step:08d}.pt", signum)
