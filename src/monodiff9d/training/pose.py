"""The training loop (DDPM epsilon objective, paper Sec. III-D) for one process or torchrun/DDP.

One step: draw a mixed batch (synthetic + real), encode the conditions, noise the pose labels with
the DDPM forward process ``x_t = sqrt(a_t) x_0 + sqrt(1 - a_t) eps`` (``t`` uniform in [0, T)),
predict ``eps`` and minimise the configured noise loss; Adam with the cyclic learning rate. The
"w/o diffusion" twin regresses ``x_0`` directly with the same loss form.

Reproducibility: the data draws are a pure function of (seed, step, rank) (see
:mod:`monodiff9d.training.sampler`); the diffusion noise and timesteps come from a dedicated
``torch.Generator`` whose state is checkpointed with everything else, so ``--resume`` continues the
exact loss curve of an uninterrupted run.

Interruption (SIGINT / SIGTERM, see :mod:`monodiff9d.training.interrupt`): :meth:`Trainer.fit` takes a
:class:`~monodiff9d.training.interrupt.StopRequest` (the CLI's :func:`~monodiff9d.training.interrupt.stop_on_signals`)
and polls it at the end of every step; when set, it writes the checkpoint of that step (if the step
is not a checkpoint step already) and raises :class:`~monodiff9d.training.interrupt.TrainingInterrupted`;
``--resume`` from it continues the exact run. Under DDP the ranks agree on the step: each end-of-step
poll is an all-reduce (MAX) of the ranks' requests, which replaces the barrier that ended each step,
so a signal that reaches one rank only, or the ranks at different moments (torchrun forwards a
signal to every worker), stops every rank after the same step with no extra collective; the
checkpoint is gathered and written as usual (collective, rank 0 writes) and a barrier follows, so no
rank exits (and makes torchrun stop the others) before rank 0 has written it. A second signal stops
a process at once (no checkpoint; the last complete one stays): under DDP the other ranks then fail
in their next collective or are stopped by torchrun.
"""

from __future__ import annotations

import csv
import dataclasses
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch
from torch import nn

from monodiff9d.data.augment import AugmentConfig
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.data.frames import DATA_ENV
from monodiff9d.data.loaders import (
    MixedBatchSampler,
    MixedDataset,
    TestDataset,
    TrainingDataset,
    collate_objects,
    make_test_loader,
    worker_init_fn,
)
from monodiff9d.data.nocs import nocs_frames, split_model_extents
from monodiff9d.data.subsets import spread_subset
from monodiff9d.diffusion.loss import noise_loss, training_targets
from monodiff9d.diffusion.schedule import make_train_scheduler
from monodiff9d.evaluation.metrics import EvaluationResult
from monodiff9d.model.backbones import load_pretrained_backbone
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.model.pose import pack_pose
from monodiff9d.model.weights import save_checkpoint
from monodiff9d.perception.selection import depth_for_frames, masks_for_frames
from monodiff9d.provenance import git_commit
from monodiff9d.training.checkpoint import (
    load_training_checkpoint,
    rng_state,
    save_training_checkpoint,
    set_rng_state,
)
from monodiff9d.training.config import DataConfig, TrainConfig
from monodiff9d.training.distributed import DistInfo, all_reduce_mean, barrier, cleanup, init_distributed
from monodiff9d.training.interrupt import StopRequest, TrainingInterrupted, ignore_sigint_in_worker
from monodiff9d.training.lr import make_lr_scheduler
from monodiff9d.training.sampler import StepBatchSampler
from monodiff9d.training.validate import validate


def _worker_init(worker_id: int) -> None:
    """The loaders' worker seeding, and SIGINT left to the main process (it stops at a step boundary)."""
    worker_init_fn(worker_id)
    ignore_sigint_in_worker(worker_id)


class TrainingForward(nn.Module):
    """One forward pass of the training objective, so DDP sees a single ``forward`` call.

    ``forward(rgb, points, x_t, t) -> eps`` (diffusion) or ``forward(rgb, points) -> x_0``
    (the regression twin); shapes as in :class:`~monodiff9d.model.network.MonoDiff9DNet`.
    """

    def __init__(self, net: MonoDiff9DNet) -> None:
        super().__init__()
        self.net = net

    def forward(
        self, rgb: torch.Tensor, points: torch.Tensor, x_t: torch.Tensor | None = None, t: torch.Tensor | None = None
    ) -> torch.Tensor:
        cond = self.net.encode(rgb, points)
        if x_t is None:
            return self.net.regress(cond)
        return self.net(x_t, t, cond)


@dataclasses.dataclass
class StepLog:
    step: int
    loss: float
    lr: float
    samples_per_s: float


def build_training_datasets(cfg: DataConfig, seed: int) -> tuple[list[TrainingDataset], list[int]]:
    """The training sources present (synthetic, real) and their per-batch object counts.

    Null roots are resolved from ``$MONODIFF9D_DATA`` (:meth:`DataConfig.resolved`). Each source
    reads its split's ``obj_models`` pickle when present, so SPD-style labels without sizes work.
    """
    cfg = cfg.resolved()
    augment = None if cfg.augment == "none" else AugmentConfig(mode=cfg.augment)
    depth = depth_for_frames(cfg.depth, cfg.depth_options)
    sources = []
    for offset, (root, dataset, split) in enumerate(
        [
            (cfg.synthetic_root, cfg.synthetic_dataset, cfg.synthetic_split),
            (cfg.real_root, cfg.real_dataset, cfg.real_split),
        ]
    ):
        if root is None or dataset is None:
            continue
        frames = nocs_frames(root, dataset, split)
        extents = split_model_extents(root, dataset, split, missing_ok=True)
        sources.append(
            TrainingDataset(
                frames,
                depth,
                augment=augment,
                seed=seed + offset,
                model_extents=extents,
                cache_bytes=cfg.frame_cache_mb * 2**20,
            )
        )
    if not sources:
        raise ValueError(f"data: no training source; set data.synthetic_root and/or data.real_root (or ${DATA_ENV})")
    sizes = list(cfg.batch_sizes)
    if len(sizes) != len(sources):
        # One source given with the (synthetic, real) split: it takes the whole batch.
        sizes = [sum(sizes)] if len(sources) == 1 else sizes[: len(sources)]
    return sources, sizes


def build_validation_loader(cfg: DataConfig, num_workers: int = 0):
    """The validation frames (:attr:`DataConfig.val_frames`, spread out, seeded) with the configured
    mask source; None when no validation source is configured."""
    cfg = cfg.resolved()
    if cfg.val_root is None or cfg.val_dataset is None:
        return None
    frames = nocs_frames(cfg.val_root, cfg.val_dataset, cfg.val_split)
    frames = [frames[i] for i in spread_subset(len(frames), cfg.val_frames, cfg.val_seed)]
    extents = split_model_extents(cfg.val_root, cfg.val_dataset, cfg.val_split, missing_ok=True)
    masks = masks_for_frames(
        cfg.val_masks,
        cfg.val_masks_options,
        dataset=cfg.val_dataset,
        split=cfg.val_split,
        masks_dir=cfg.val_masks_dir,
        model_extents=extents,
    )
    depth = depth_for_frames(cfg.depth, cfg.depth_options)
    ds = TestDataset(frames, masks, depth, seed=cfg.val_seed, model_extents=extents)
    return make_test_loader(ds, frames_per_batch=4, num_workers=num_workers)


class Trainer:
    """Runs :class:`TrainConfig` (see the module docstring); call :meth:`fit`.

    Args:
        config: the run.
        resume: a training checkpoint to continue from (None: start fresh).
        progress: a factory ``(total, initial) -> progress bar`` (the CLI passes tqdm); None: silent.
        info: the distributed context (default: from the torchrun environment).
    """

    def __init__(
        self,
        config: TrainConfig,
        resume: str | Path | None = None,
        progress: Callable[[int, int], Any] | None = None,
        info: DistInfo | None = None,
    ) -> None:
        # Null roots are taken from $MONODIFF9D_DATA now, so checkpoints record the folders used.
        self.cfg = config.replace(data=config.data.resolved())
        self.info = info or init_distributed(config.device)
        self.device = self.info.device
        self.out_dir = Path(config.out_dir)
        self.progress = progress
        torch.manual_seed(config.seed + self.info.rank)

        self.net = MonoDiff9DNet(config.model).to(self.device)
        self.forward_module: nn.Module = TrainingForward(self.net)
        if self.info.enabled:
            ids = [self.device.index] if self.device.type == "cuda" else None
            # Every parameter is used by every step (our blocks carry no unused norms), so DDP
            # needs no unused-parameter search.
            self.forward_module = nn.parallel.DistributedDataParallel(self.forward_module, device_ids=ids)
        o = config.optim
        # The fused kernel updates every parameter in one pass (CPU and CUDA); the default per-tensor
        # loop costs a quarter of a compact step on a CPU. Same Adam, to float rounding.
        self.optimizer = torch.optim.Adam(
            self.net.parameters(), lr=o.lr_max, betas=o.betas, weight_decay=o.weight_decay, fused=o.fused
        )
        self.lr_scheduler = make_lr_scheduler(self.optimizer, o)
        self.noise_scheduler = make_train_scheduler(config.diffusion)
        self.generator = torch.Generator(device=self.device).manual_seed(config.seed * 1000 + self.info.rank)
        self.step = 0
        if resume is not None:
            self._resume(resume)
        elif config.rgb_backbone_init is not None:
            load_pretrained_backbone(self.net, config.model.rgb_backbone, config.rgb_backbone_init)
        if self.device.type == "cuda":
            self.use_amp = config.amp
            self.amp_dtype = torch.bfloat16 if torch.cuda.is_bf16_supported() else torch.float16
        else:
            # bfloat16 autocast on the CPU only when asked (cpu_amp): fast where the CPU has AMX or
            # AVX512-BF16, slower than float32 where it has neither.
            self.use_amp = config.cpu_amp and self.device.type == "cpu"
            self.amp_dtype = torch.bfloat16
        self.grad_scaler = torch.amp.GradScaler("cuda", enabled=self.use_amp and self.amp_dtype == torch.float16)

    # --- state ---------------------------------------------------------------------------------
    def _resume(self, path: str | Path) -> None:
        # Always read onto the CPU: the global RNG states must reach torch.set_rng_state as CPU byte
        # tensors (a map_location of 'cuda' would move them and the restore would fail), and
        # load_state_dict copies the weights and optimiser state onto the model's device itself.
        ck = load_training_checkpoint(path, map_location="cpu")
        saved = ck["config"]
        if saved.get("model") != self.cfg.model.to_dict():
            raise ValueError(f"{path}: the checkpoint's model config differs from this run's")
        try:
            self.net.load_state_dict(ck["model"])
            self.optimizer.load_state_dict(ck["optimizer"])
        except (RuntimeError, ValueError, KeyError) as e:
            raise ValueError(f"{path}: its weights or optimiser state do not fit this run's network ({e})") from e
        self.lr_scheduler.load_state_dict(ck["scheduler"])
        self.step = int(ck["step"])
        gens = ck.get("generators", {})
        key = f"noise_rank{self.info.rank}"
        if key not in gens:
            raise ValueError(f"{path}: no noise-generator state for rank {self.info.rank} (saved with fewer ranks?)")
        self.generator.set_state(gens[key].detach().to(device="cpu", dtype=torch.uint8))  # CPU bytes, any device
        per_rank = ck.get("extra", {}).get("rng_per_rank")
        set_rng_state(per_rank[self.info.rank] if per_rank else ck["rng"])

    def save(self, name: str | None = None) -> Path | None:
        """Write ``checkpoints/step_XXXXXXXX.pt`` and ``checkpoints/last.pt``.

        Collective under DDP: every rank's noise-generator and RNG states are gathered so a resume
        is exact on every rank; rank 0 writes.
        """
        states = [(self.generator.get_state(), rng_state())]
        if self.info.enabled:
            states = [None] * self.info.world_size
            torch.distributed.all_gather_object(states, (self.generator.get_state(), rng_state()))
        if not self.info.is_main:
            return None
        ck_dir = self.out_dir / "checkpoints"
        kw = dict(
            model=self.net,
            optimizer=self.optimizer,
            scheduler=self.lr_scheduler,
            step=self.step,
            config=self.cfg.to_dict(),
            generators={f"noise_rank{r}": torch.ByteTensor(g.cpu()) for r, (g, _) in enumerate(states)},
            extra={"rng_per_rank": [r for _, r in states]},
        )
        path = save_training_checkpoint(ck_dir / (name or f"step_{self.step:08d}.pt"), **kw)
        save_training_checkpoint(ck_dir / "last.pt", **kw)
        return path

    def export(self, path: str | Path | None = None) -> Path:
        """Write the inference weights file (default ``out_dir/model.pt``): the network, the diffusion config it
        samples with and its provenance (steps, seed, git commit, the training config), without the optimiser
        state; what :meth:`monodiff9d.pipeline.MonoDiff9DPipeline.from_pretrained` and ``predict`` load."""
        path = Path(path) if path is not None else self.out_dir / "model.pt"
        provenance = {
            "steps": self.step,
            "seed": self.cfg.seed,
            "git_commit": git_commit(),
            "train_config": self.cfg.to_dict(),
        }
        save_checkpoint(path, self.net, diffusion=self.cfg.diffusion.to_dict(), provenance=provenance)
        return path

    # --- one step --------------------------------------------------------------------------------
    def train_step(self, batch: ObjectBatch) -> float:
        """One optimisation step on ``batch`` (with labels); returns the (all-reduced) loss."""
        self.forward_module.train()
        batch = batch.to(self.device)
        centroid = batch.points.mean(dim=1)  # the official code centres the points by their mean
        scale = self.cfg.diffusion.pose_scale(self.device)  # the diffused units (metres in the paper)
        with torch.autocast(self.device.type, dtype=self.amp_dtype, enabled=self.use_amp):
            if self.cfg.model.diffusion:
                tg = training_targets(
                    self.noise_scheduler,
                    batch.size,
                    batch.translation,
                    batch.rotation,
                    centroid,
                    self.generator,
                    scale=scale,
                )
                pred = self.forward_module(batch.rgb, batch.points, tg.x_t, tg.timesteps)
                target = tg.target
            else:
                # The regression twin regresses x0 in the same units as the diffusion model diffuses it.
                pred = self.forward_module(batch.rgb, batch.points)
                target = pack_pose(batch.size, batch.translation - centroid, batch.rotation) / scale
            loss = noise_loss(pred.float(), target.float(), self.cfg.diffusion.loss)
        self.optimizer.zero_grad(set_to_none=True)
        self.grad_scaler.scale(loss).backward()
        if self.cfg.optim.grad_clip_norm is not None:
            self.grad_scaler.unscale_(self.optimizer)
            torch.nn.utils.clip_grad_norm_(self.net.parameters(), self.cfg.optim.grad_clip_norm)
        self.grad_scaler.step(self.optimizer)
        self.grad_scaler.update()
        self.lr_scheduler.step()
        self.step += 1
        return float(all_reduce_mean(loss.detach(), self.info))

    # --- loop ------------------------------------------------------------------------------------
    def _train_loader(self) -> torch.utils.data.DataLoader:
        sources, sizes = build_training_datasets(self.cfg.data, self.cfg.seed)
        base = MixedBatchSampler([len(s) for s in sources], sizes, self.cfg.data.batches_per_epoch, self.cfg.seed)
        sampler = StepBatchSampler(base, self.step, self.cfg.max_steps, self.info.rank, self.info.world_size)
        nw = self.cfg.data.num_workers
        extra: dict[str, Any] = {"worker_init_fn": _worker_init, "prefetch_factor": 4} if nw > 0 else {}
        return torch.utils.data.DataLoader(
            MixedDataset(sources),
            batch_sampler=sampler,
            num_workers=nw,
            collate_fn=collate_objects,
            pin_memory=self.device.type == "cuda",
            **extra,
        )

    def evaluate(self) -> EvaluationResult | None:
        """Validate on the held-out split (None when there is none); the loader is built once."""
        if not hasattr(self, "_val_loader"):
            self._val_loader = build_validation_loader(self.cfg.data)
        loader = self._val_loader
        if loader is None:
            return None
        gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed)
        result, _ = validate(self.net, self.cfg.diffusion, loader, gen, self.device)
        return result

    def _agreed_stop(self, stop: StopRequest | None) -> int | None:
        """The signal every rank stops on after this step (None: go on). Under DDP an all-reduce of the
        ranks' requests (SIGTERM wins over SIGINT), which also serves as the end-of-step barrier."""
        mine = stop.signum if stop is not None and stop.signum is not None else 0
        if not self.info.enabled:
            return mine or None
        t = torch.tensor([mine], dtype=torch.int64, device=self.device)
        torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
        return int(t.item()) or None

    def fit(self, stop: StopRequest | None = None) -> list[StepLog]:
        """Train until ``max_steps``; logs (rank 0) to ``out_dir/train_log.csv``, ``val_log.csv``
        and TensorBoard; returns this process's step logs.

        Args:
            stop: polled at the end of each step; once set (by a signal, see
                :func:`~monodiff9d.training.interrupt.stop_on_signals`), the step is checkpointed and
                :class:`~monodiff9d.training.interrupt.TrainingInterrupted` raised (see the module docstring).
        """
        cfg = self.cfg
        main = self.info.is_main
        if main:
            self.out_dir.mkdir(parents=True, exist_ok=True)
        writer = _tensorboard(self.out_dir / "tensorboard") if main and cfg.tensorboard else None
        csv_log = (
            _CsvLog(self.out_dir / "train_log.csv", ["step", "loss", "lr", "samples_per_s"], self.step)
            if main
            else None
        )
        val_log = None
        bar = self.progress(cfg.max_steps, self.step) if (main and self.progress) else None
        logs: list[StepLog] = []
        t_last, n_last = time.perf_counter(), 0
        try:
            for batch in self._train_loader():
                lr = self.lr_scheduler.get_last_lr()[0]
                loss = self.train_step(batch)
                if not math.isfinite(loss):
                    raise FloatingPointError(f"loss is {loss} at step {self.step}; stopping (lower optim.lr_max?)")
                n_last += len(batch) * self.info.world_size
                now = time.perf_counter()
                rate = n_last / max(now - t_last, 1e-9)
                logs.append(StepLog(self.step, loss, lr, rate))
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{loss:.4f}", lr=f"{lr:.2e}", samples_s=f"{rate:.1f}")
                if self.step % cfg.log_every == 0 or self.step == cfg.max_steps:
                    if csv_log:
                        csv_log.write([self.step, f"{loss:.6f}", f"{lr:.6e}", f"{rate:.2f}"])
                    if writer:
                        writer.add_scalar("train/loss", loss, self.step)
                        writer.add_scalar("train/lr", lr, self.step)
                        writer.add_scalar("train/samples_per_s", rate, self.step)
                    t_last, n_last = time.perf_counter(), 0
                saved = self.step % cfg.ckpt_every == 0 or self.step == cfg.max_steps
                if saved:
                    self.save()
                if cfg.val_every and (self.step % cfg.val_every == 0 or self.step == cfg.max_steps) and main:
                    result = self.evaluate()
                    if result is not None:
                        head = result.headline()["mean"]
                        if val_log is None:
                            val_log = _CsvLog(self.out_dir / "val_log.csv", ["step", *head], self.step)
                        val_log.write([self.step, *(f"{v:.6f}" for v in head.values())])
                        if writer:
                            for k, v in head.items():
                                writer.add_scalar(f"val/{k}", v, self.step)
                signum = self._agreed_stop(stop)
                if signum is not None and self.step < cfg.max_steps:
                    if not saved:
                        self.save()
                    barrier(self.info)  # rank 0 has written the checkpoint before any rank leaves
                    raise TrainingInterrupted(
                        self.step, self.out_dir / "checkpoints" / f"step_{self.step:08d}.pt", signum
                    )
            if main and self.step >= cfg.max_steps:
                self.export()
        finally:
            if bar is not None:
                bar.close()
            if writer:
                writer.close()
            cleanup(self.info)
        return logs


class _CsvLog:
    """Append-only CSV (header written once); flushed per row so a crash loses nothing."""

    def __init__(self, path: Path, header: list[str], keep_until: int | None = None) -> None:
        if keep_until is not None and path.exists():
            # On resume, drop rows past the checkpoint (an interrupted run may have logged them).
            rows = list(csv.reader(path.open(newline="")))
            kept = rows[:1] + [r for r in rows[1:] if r and int(r[0]) <= keep_until]
            with path.open("w", newline="") as f:
                csv.writer(f).writerows(kept)
        new = not path.exists() or path.stat().st_size == 0
        self.f = path.open("a", newline="")
        self.w = csv.writer(self.f)
        if new:
            self.w.writerow(header)
            self.f.flush()

    def write(self, row: list[Any]) -> None:
        self.w.writerow(row)
        self.f.flush()


def _tensorboard(path: Path):
    from torch.utils.tensorboard import SummaryWriter

    return SummaryWriter(log_dir=str(path))
