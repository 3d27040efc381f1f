"""Training data loading speed: mixed synthetic + real batches of 48 objects (24 + 24).

Run: ``.venv/bin/python benchmarks/dataloader.py [--shared ../shared] [--batches 20]``; writes the
``dataloader`` section of docs/benchmarks.md.

Data: freshly generated synthetic scenes (CAMERA25-like, 640x480) as the synthetic source and the
real REAL275 frame as the real source (one frame drawn 24 times per batch: the per-sample cost is
the same as with many frames; the OS file cache holds either). Every sample decodes its colour,
depth and mask PNGs and its label, crops, samples 1024 points and runs the official augmentations.

Measured: (1) loader throughput alone, for 0, 1 and 2 workers; (2) whether 2 workers keep a
batch-48 training step fed: the real training step of the ``paper`` network (``--preset``) on the
same CPU, timed with the loader, recording how long each step waited for its batch.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from monodiff9d.data.augment import AugmentConfig
from monodiff9d.data.loaders import TrainingDataset, make_train_loader
from monodiff9d.data.nocs import nocs_frames

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, update_section

BATCH = (24, 24)


def loader_rate(datasets, workers: int, batches: int, seed: int = 0) -> float:
    """Samples per second over ``batches`` batches after the workers started (first batch excluded)."""
    loader = make_train_loader(
        datasets, BATCH, batches_per_epoch=batches + 1, seed=seed, num_workers=workers, persistent_workers=False
    )
    it = iter(loader)
    next(it)  # worker start-up and warm-up
    t = time.perf_counter()
    n = sum(len(b) for b in it)
    return n / (time.perf_counter() - t)


def fed_check(datasets, steps: int, preset: str) -> dict:
    """Time the real training step (:meth:`Trainer.train_step`, ``preset`` network) fed by 2 workers."""
    from monodiff9d.model.config import ModelConfig
    from monodiff9d.training.loop import Trainer
    from monodiff9d.training.pose import DataConfig, PoseTrainConfig, PoseTraining

    with tempfile.TemporaryDirectory() as out:
        cfg = PoseTrainConfig(
            model=ModelConfig.preset(preset), data=DataConfig(synthetic_root=out), out_dir=out, tensorboard=False
        )
        trainer = Trainer(PoseTraining(cfg))
    loader = make_train_loader(
        datasets, BATCH, batches_per_epoch=steps + 2, seed=1, num_workers=2, persistent_workers=False
    )
    waits, steps_t = [], []
    it = iter(loader)
    for i in range(steps + 2):
        t0 = time.perf_counter()
        b = next(it)
        t1 = time.perf_counter()
        trainer.train_step(b)
        t2 = time.perf_counter()
        if i >= 2:  # skip start-up
            waits.append(t1 - t0)
            steps_t.append(t2 - t1)
    return {"wait": float(np.mean(waits)), "wait_max": float(np.max(waits)), "step": float(np.mean(steps_t))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--shared", type=Path, default=Path(__file__).resolve().parents[2] / "shared")
    ap.add_argument("--batches", type=int, default=20, help="batches timed per worker count")
    ap.add_argument("--steps", type=int, default=6, help="training steps timed in the feed check")
    ap.add_argument("--preset", default="paper", help="network of the training step in the feed check")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    args = ap.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        # In a child process: rendering loads Mesa's LLVM, and importing triton (torchvision's
        # models, torch._dynamo) afterwards in the same process crashes it.
        code = (
            "import sys; from monodiff9d.data.synthetic import SynthConfig, generate; generate(sys.argv[1], "
            "SynthConfig(split='train', scenes=6, frames_per_scene=4, objects=(3, 6), seed=0))"
        )
        subprocess.run([sys.executable, "-c", code, tmp], check=True)
        syn = TrainingDataset(nocs_frames(tmp, "synthetic", "train"), augment=AugmentConfig(), seed=0)
        real = TrainingDataset(
            nocs_frames(args.shared / "data/real275", "Real", "test", discover=True), augment=AugmentConfig(), seed=0
        )
        rates = {w: loader_rate([syn, real], w, args.batches) for w in (0, 1, 2)}
        fed = fed_check([syn, real], args.steps, args.preset)

    for w, r in rates.items():
        print(f"{w} workers: {r:.1f} samples/s ({r / sum(BATCH):.2f} batches/s)")
    print(
        f"feed check: step {fed['step']:.2f} s, data wait {fed['wait'] * 1000:.0f} ms "
        f"(max {fed['wait_max'] * 1000:.0f})"
    )
    rows = "\n".join(
        f"| {w} | {r:.1f} | {r / sum(BATCH):.2f} | {sum(BATCH) / r * 1000:.0f} ms |" for w, r in rates.items()
    )
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    share = fed["wait"] / (fed["wait"] + fed["step"]) * 100
    verdict = "keeps the step fed" if share < 5 else "does NOT keep the step fed"
    body = f"""## Training data loader (`benchmarks/dataloader.py`)

Machine: {machine()}; load average {load} while measured.

Mixed batches of 24 synthetic + 24 real objects (`MixedBatchSampler`); each sample is decoded from
its PNGs and label (colour, sensor depth, mask, `_label.pkl`), cropped, 1024 points sampled, with
the official augmentations. Synthetic source: {len(syn)} generated 640x480 frames; real source: the
REAL275 frame of `../shared/data/real275`. {args.batches} batches timed after start-up.

| workers | samples/s | batches/s (48) | per batch |
|---|---|---|---|
{rows}

Feed check, 2 workers, the loader and the real training step (`Trainer.train_step`, the
`{args.preset}` network, batch 48: encode, DDPM noising, three denoisers, loss, backward, Adam) sharing
this CPU: a step takes {fed["step"]:.2f} s; each step waited {fed["wait"] * 1000:.0f} ms on average (max
{fed["wait_max"] * 1000:.0f} ms) for its batch, {share:.1f} % of the loop: the loader {verdict}. On a GPU
machine, where a step is much shorter, the
throughput above is what two worker processes deliver: scale `num_workers` with the cores.
"""
    print(body)
    if not args.no_write:
        update_section("dataloader", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
