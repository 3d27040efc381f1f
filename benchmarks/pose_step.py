"""The pose training step on the CPU: the levers of the release pose network (ImageNet EfficientNet-Lite0, x0).

Run: ``OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_step.py [--threads 1,2] [--repeats 3] [--steps 3]``;
writes the ``pose_step`` section of docs/benchmarks.md (``--no-write``: print only).

The step is the harness's own (:meth:`Trainer.train_step`: forward, loss, backward, gradient clipping, Adam, LR
schedule) on the network of ``configs/release_pose.yaml`` before its levers (the compact preset with the
EfficientNet-Lite0 RGB backbone from the packaged ImageNet weights, the x0 diffusion preset, batch 32), fed
synthetic batches of the real layout (:class:`~monodiff9d.data.batch.ObjectBatch`: random crops, 1024 points
around 1 m, labels), so no dataset is needed for it. Each configuration changes the training config only
(``cpu_amp``, ``channels_last``, ``float32_depthwise``, ``freeze_bn``, ``freeze_rgb_stages``, ``model.crop_size``,
the batch). This machine's speed varies from day to day and another job may share it: configurations are only
compared within one run, interleaved (every repeat times each configuration once, in turn, after a warm-up step),
and the table gives the median of the repeats' medians. Threads: ``torch.set_num_threads`` for each
``--threads`` value, also interleaved. At one thread the time is the process's CPU time (``time.process_time``:
what the step costs while it has a core, not the moments another job took that core from it), at more threads
the wall time; both are printed.

Also measured: where the time of a step goes (the backbone's forward and backward, PointNet, the fusion and
denoisers, the optimiser, each timed alone on the same network and batch), the data loading of a batch (one
process, on generated scenes, at each crop size), and what bfloat16 autocast does to the loss and the gradient of
one batch.
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, run_main, update_section
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.data.loaders import MixedBatchSampler, MixedDataset, collate_objects
from monodiff9d.training.loop import Trainer
from monodiff9d.training.pose import DataConfig, PoseTrainConfig, PoseTraining, build_training_datasets

SRC = Path(__file__).resolve().parents[1] / "src"

#: The release network before its levers: what ``configs/release_pose.yaml`` trains, float32, batch 32.
BASE: dict[str, Any] = {
    "model": {"preset": "compact", "rgb_backbone": "efficientnet_lite0"},
    "diffusion": {"preset": "x0"},
    "rgb_backbone_init": "imagenet",
    "data": {"synthetic_root": "unused", "batch_sizes": [32]},
    "optim": {"lr_min": 1e-5, "lr_max": 1e-3, "step_size": 300, "grad_clip_norm": 1.0},
    "device": "cpu",
    "tensorboard": False,
    "val_every": None,
    "seed": 0,
}
AMP_CL_DW = {"cpu_amp": True, "channels_last": True, "float32_depthwise": True}
BEST = {**AMP_CL_DW, "freeze_bn": True}
#: The fastest float32 step of the release config (no bfloat16 anywhere).
FLOAT32_BEST = {"channels_last": True, "freeze_bn": True, "freeze_rgb_stages": 3}
#: name -> dotted overrides of BASE; ``_bn_affine``: also freeze the backbone's BatchNorm weights and biases (not an
#: option: measured by hand), ``_batch``: the batch size.
VARIANTS: dict[str, dict[str, Any]] = {
    "float32 (today's step)": {},
    "cpu_amp": {"cpu_amp": True},
    "channels_last": {"channels_last": True},
    "channels_last + freeze_bn": {"channels_last": True, "freeze_bn": True},
    "cpu_amp + channels_last": {"cpu_amp": True, "channels_last": True},
    "cpu_amp + float32_depthwise": {"cpu_amp": True, "float32_depthwise": True},
    "A = cpu_amp + channels_last + float32_depthwise": AMP_CL_DW,
    "B = A + freeze_bn": BEST,
    "B + BN affine frozen too (not an option)": {**BEST, "_bn_affine": True},
    "B + freeze_rgb_stages 2 (stem + blocks.0)": {**BEST, "freeze_rgb_stages": 2},
    "B + freeze_rgb_stages 3 (.. blocks.1)": {**BEST, "freeze_rgb_stages": 3},
    "B + freeze_rgb_stages 4 (.. blocks.2)": {**BEST, "freeze_rgb_stages": 4},
    "B + freeze_rgb_stages 5 (.. blocks.3)": {**BEST, "freeze_rgb_stages": 5},
    "B + crop 160": {**BEST, "model.crop_size": 160},
    "B + crop 128": {**BEST, "model.crop_size": 128},
    "B + crop 96": {**BEST, "model.crop_size": 96},
    "C = channels_last + freeze_bn + freeze_rgb_stages 3 (float32)": FLOAT32_BEST,
    "B + batch 16": {**BEST, "_batch": 16},
    "B + batch 64": {**BEST, "_batch": 64},
}
#: The configurations whose step is broken down into its parts.
BREAKDOWN = ("float32 (today's step)", "B = A + freeze_bn")
CROPS = (192, 160, 128, 96)


def config(overrides: Mapping[str, Any], out_dir: str) -> PoseTrainConfig:
    cfg = copy.deepcopy(BASE)
    cfg["out_dir"] = out_dir
    for key, value in overrides.items():
        if key.startswith("_"):
            continue
        node = cfg
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    if "_batch" in overrides:
        cfg["data"]["batch_sizes"] = [overrides["_batch"]]
    return PoseTrainConfig.from_dict(cfg)


def trainer(overrides: Mapping[str, Any], out_dir: str) -> Trainer:
    tr = Trainer(PoseTraining(config(overrides, out_dir)))
    if overrides.get("_bn_affine"):
        for m in tr.net.encoder.rgb_backbone.modules():
            if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                m.requires_grad_(False)  # no gradient: Adam skips them
    return tr


def synthetic_batch(cfg: PoseTrainConfig, seed: int = 0) -> ObjectBatch:
    """A training batch of the real layout: ImageNet-normalised-like crops, 1024 points about 1 m away, labels."""
    g = torch.Generator().manual_seed(seed)
    B, S = sum(cfg.data.batch_sizes), cfg.model.crop_size
    rotation, _ = torch.linalg.qr(torch.randn(B, 3, 3, generator=g))
    centre = torch.tensor([0.0, 0.0, 1.0])
    return ObjectBatch(
        rgb=torch.randn(B, 3, S, S, generator=g),
        points=torch.randn(B, 1024, 3, generator=g) * 0.05 + centre,
        category=torch.randint(1, 7, (B,), generator=g),
        rotation=rotation,
        translation=torch.randn(B, 3, generator=g) * 0.05 + centre,
        size=torch.rand(B, 3, generator=g) * 0.2 + 0.05,
        handle_visible=torch.ones(B, dtype=torch.bool),
    )


def timed(fn: Callable[[], object], n: int, warmup: int = 1) -> tuple[float, float]:
    """``(wall, CPU)`` seconds of ``fn``, medians of ``n`` calls after ``warmup``."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(n):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return statistics.median(wall), statistics.median(cpu)


def median_of(fn: Callable[[], object], n: int, warmup: int = 1) -> float:
    """The time of ``fn`` that the tables give: CPU time at one thread, wall time at more (median of ``n``)."""
    wall, cpu = timed(fn, n, warmup)
    return cpu if torch.get_num_threads() == 1 else wall


def step_time(overrides: Mapping[str, Any], out_dir: str, steps: int) -> tuple[float, float]:
    tr = trainer(overrides, out_dir)
    batch = synthetic_batch(tr.cfg)
    return timed(lambda: tr.train_step(batch), steps)


# --------------------------------------------------------------------------------------------------------------
# Where the time goes
# --------------------------------------------------------------------------------------------------------------


def breakdown(overrides: Mapping[str, Any], out_dir: str, n: int) -> dict[str, float]:
    """The parts of one step, each timed alone (median of ``n``) on the same network, batch and autocast."""
    from monodiff9d.model.encoder import Condition

    tr = trainer(overrides, out_dir)
    net, task, cfg = tr.net, tr.task, tr.cfg
    enc = net.encoder
    batch = synthetic_batch(cfg)
    task.train_mode(net)
    rgb = batch.rgb.contiguous(memory_format=torch.channels_last) if enc.rgb_channels_last else batch.rgb

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=tr.use_amp)

    def backbone_fwd():
        with autocast():
            return enc.rgb_backbone(rgb)

    def backbone_fwd_bwd():
        backbone_fwd().float().sum().backward()

    points = batch.points - batch.points.mean(dim=1, keepdim=True)

    def pointnet():
        with autocast():
            out = enc.pointnet(points)
        out.float().sum().backward()

    with torch.no_grad(), autocast():
        f_rgb, f_pts = enc.rgb_backbone(rgb).detach(), enc.pointnet(points).detach()
    centroid = batch.points.mean(dim=1)
    x_t, t = torch.randn(len(batch), 15), torch.randint(0, 1000, (len(batch),))

    def fusion_denoisers():
        with autocast():
            a, b = enc.rgb_proj(f_rgb), f_pts
            s_a, s_b = enc.rgb_self(a), enc.points_self(b)
            cond = Condition(enc.rgb_cross(s_b, s_a), enc.points_cross(s_a, s_b), centroid)
            out = net(x_t, t, cond)
        out.float().square().mean().backward()

    backbone_fwd_bwd()  # every gradient exists, as after a step's backward
    pointnet()
    fusion_denoisers()

    def optimiser():
        params = [p for g in tr.optimizer.param_groups for p in g["params"]]
        torch.nn.utils.clip_grad_norm_(params, 1.0)
        tr.optimizer.step()
        tr.lr_scheduler.step()

    fwd = median_of(backbone_fwd, n)
    parts = {
        "RGB backbone forward": fwd,
        "RGB backbone backward": median_of(backbone_fwd_bwd, n) - fwd,
        "PointNet forward + backward": median_of(pointnet, n),
        "fusion + 3 denoisers + loss, forward + backward": median_of(fusion_denoisers, n),
        "gradient clip + Adam + LR step": median_of(optimiser, n),
    }
    parts["whole step (train_step)"] = median_of(lambda: tr.train_step(batch), n)
    return parts


def data_times(root: str, crops: tuple[int, ...], batches: int, batch: int) -> dict[int, float]:
    """CPU seconds of one process to draw and collate one training batch at each crop size (the frames cached)."""
    from monodiff9d.data.samples import SampleConfig

    out = {}
    data = DataConfig(synthetic_root=root, batch_sizes=(batch,), augment="official")
    for crop in crops:
        sources, sizes = build_training_datasets(data, 0, SampleConfig(crop_size=crop))
        mixed = MixedDataset(sources)
        sampler = MixedBatchSampler([len(s) for s in sources], sizes, None, 0)
        keys = [sampler.global_batch(i) for i in range(2 * batches)]
        for k in keys[:batches]:  # warm-up: decode the frames into the cache
            collate_objects([mixed[x] for x in k])
        times = []
        for k in keys[batches:]:
            t0 = time.process_time()
            collate_objects([mixed[x] for x in k])
            times.append(time.process_time() - t0)
        out[crop] = statistics.median(times)
    return out


# --------------------------------------------------------------------------------------------------------------
# bfloat16 and the loss
# --------------------------------------------------------------------------------------------------------------


#: (variant, its float32 reference): each bfloat16 / layout variant against the same config without it.
NUMERICS: tuple[tuple[str, dict[str, Any], str, dict[str, Any]], ...] = (
    ("channels_last", {"channels_last": True}, "float32", {}),
    ("cpu_amp", {"cpu_amp": True}, "float32", {}),
    ("cpu_amp + float32_depthwise", {"cpu_amp": True, "float32_depthwise": True}, "float32", {}),
    ("A = cpu_amp + channels_last + float32_depthwise", AMP_CL_DW, "float32", {}),
    ("B = A + freeze_bn", BEST, "float32 + freeze_bn", {"freeze_bn": True}),
    ("B + freeze_rgb_stages 3", {**BEST, "freeze_rgb_stages": 3}, "C (float32)", FLOAT32_BEST),
)


def loss_and_grads(overrides: Mapping[str, Any], out_dir: str) -> tuple[float, list[torch.Tensor]]:
    """The loss of one batch (fixed noise) of a fresh network of ``overrides`` (the run's seed) and its gradient:
    over every trained parameter, the RGB backbone's and the rest's (float64)."""
    tr = trainer(overrides, out_dir)
    batch = synthetic_batch(tr.cfg)
    tr.task.generator.manual_seed(123)
    tr.task.train_mode(tr.net)
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=tr.use_amp):
        loss, _ = tr.task.loss(tr.module, batch)
    tr.optimizer.zero_grad(set_to_none=True)
    loss.backward()
    named = [(k, p.grad.flatten().double()) for k, p in tr.net.named_parameters() if p.grad is not None]
    rgb = "encoder.rgb_backbone."
    return loss.item(), [
        torch.cat([g for _, g in named]),
        torch.cat([g for k, g in named if k.startswith(rgb)]),
        torch.cat([g for k, g in named if not k.startswith(rgb)]),
    ]


def numerics(out_dir: str) -> list[tuple[str, str, float, float, list[float]]]:
    """``(variant, reference, loss, relative loss change, gradient cosines: all, RGB backbone, the rest)`` for each
    of :data:`NUMERICS`: one batch, the same weights (the same seed) and noise. A variant is compared with the same
    config in float32 and the default layout: ``freeze_bn`` changes the function, not its rounding (BatchNorm with
    the ImageNet statistics instead of the batch's), so it is on both sides or neither."""
    out = []
    refs: dict[str, tuple[float, list[torch.Tensor]]] = {}
    for name, over, ref_name, ref_over in NUMERICS:
        if ref_name not in refs:
            refs[ref_name] = loss_and_grads(ref_over, out_dir)
        ref_loss, ref = refs[ref_name]
        loss, grads = loss_and_grads(over, out_dir)
        cos = [float(torch.nn.functional.cosine_similarity(g, r, dim=0)) for g, r in zip(grads, ref, strict=True)]
        out.append((name, ref_name, loss, abs(loss - ref_loss) / abs(ref_loss), cos))
        print(out[-1][:4], [round(c, 4) for c in cos], flush=True)
    return out


def numerics_section(rows: list[tuple[str, str, float, float, list[float]]]) -> str:
    table = "\n".join(
        f"| {name} | {ref} | {loss:.5f} | {change * 100:.3f} % | {cos[0]:.4f} | {cos[1]:.4f} | {cos[2]:.4f} |"
        for name, ref, loss, change, cos in rows
    )
    return f"""## Pose training step: bfloat16 and the gradient (`benchmarks/pose_step.py`)

Machine: {machine()}; 1 torch thread. Command: `.venv/bin/python benchmarks/pose_step.py {" ".join(sys.argv[1:])}`.

One batch of the pose step's network (the release network, batch 32, crop 192) through `PoseTraining.loss`, the
same weights (the run's seed) and the same diffusion noise, then backward: each variant against its reference (the
same config in float32 and the default layout). Cosine of the gradient over every trained parameter, over the RGB
backbone's and over the rest's (PointNet, fusion, denoisers).

| variant | reference | loss | change | gradient cosine | RGB backbone | the rest |
|---|---|---|---|---|---|---|
{table}

With the backbone's BatchNorm in training mode, bfloat16 autocast leaves the loss within 0.1 % but turns the
backbone's gradient by about 45 degrees (cosine ~0.72); with `freeze_bn` (eval-mode BatchNorm: no batch
statistics) the same autocast keeps it within a cosine of 0.995 of float32. What differs is train-mode BatchNorm,
which CPU autocast runs in bfloat16, its batch statistics and their backward included. So `cpu_amp` goes with
`freeze_bn` (`configs/release_pose.yaml`). One batch: a check of the rounding, not of learning;
`benchmarks/learning.py --configs x0-lite0,x0-lite0-release,x0-lite0-release-fp32` measures that.
"""


# --------------------------------------------------------------------------------------------------------------


def generate(root: Path) -> None:
    # A child process: rendering loads Mesa's LLVM, which clashes with triton in this process.
    code = (
        "import sys; from monodiff9d.data.synthetic import SynthConfig, generate\n"
        "if __name__ == '__main__':\n"
        "    generate(sys.argv[1], SynthConfig(split='train', scenes=8, frames_per_scene=5, seed=0))"
    )
    subprocess.run([sys.executable, "-c", code, str(root)], check=True, env={**os.environ, "PYTHONPATH": str(SRC)})


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", default="1", help="torch threads, comma-separated (interleaved): e.g. 1,2")
    ap.add_argument("--repeats", type=int, default=3, help="0: no step timing (e.g. only the gradient check)")
    ap.add_argument("--steps", type=int, default=3, help="timed steps per configuration and repeat (after 1 warm-up)")
    ap.add_argument("--only", help="comma-separated configuration names (default: all)")
    ap.add_argument("--no-breakdown", action="store_true")
    ap.add_argument("--no-data", action="store_true", help="skip the data-loading measurement (no scenes generated)")
    ap.add_argument("--no-numerics", action="store_true", help="skip the bfloat16 gradient check")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    threads = [int(t) for t in args.threads.split(",")]
    if args.repeats == 0:  # the gradient check alone
        args.no_breakdown = args.no_data = True
    variants = VARIANTS
    if args.only:
        names = args.only.split(",")
        unknown = sorted(set(names) - set(VARIANTS))
        if unknown:
            ap.error(f"--only: unknown configuration(s) {unknown}; expected some of {sorted(VARIANTS)}")
        variants = {k: v for k, v in VARIANTS.items() if k in names}

    res: dict[tuple[str, int], list[float]] = {}  # the tables' time: CPU at one thread, wall at more
    walls: dict[tuple[str, int], list[float]] = {}
    parts: dict[tuple[str, int], dict[str, float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for rep in range(args.repeats):
            for name, over in variants.items():
                for n in threads:
                    torch.set_num_threads(n)
                    wall, cpu = step_time(over, str(Path(tmp) / "run"), args.steps)
                    res.setdefault((name, n), []).append(cpu if n == 1 else wall)
                    walls.setdefault((name, n), []).append(wall)
                    batch = over.get("_batch", 32)
                    print(
                        f"[{rep}] {name} / {n} thread(s): {wall:.3f} s/step wall, {cpu:.3f} CPU-s, "
                        f"{batch / wall:.1f} objects/s",
                        flush=True,
                    )
        if not args.no_breakdown:
            for name in BREAKDOWN:
                for n in threads:
                    torch.set_num_threads(n)
                    parts[(name, n)] = breakdown(VARIANTS[name], str(Path(tmp) / "run"), max(3, args.steps))
                    print(name, n, {k: round(v, 3) for k, v in parts[(name, n)].items()}, flush=True)
        torch.set_num_threads(1)
        num = None if args.no_numerics else numerics(str(Path(tmp) / "run"))
        torch.set_num_threads(threads[0])
        data: dict[int, float] = {}
        if not args.no_data:
            root = Path(tmp) / "data"
            generate(root)
            data = data_times(str(root), CROPS, 8, 32)
            print("data", data, flush=True)

    if num is not None:
        print(numerics_section(num))
        if not args.no_write:
            update_section("pose_step_numerics", numerics_section(num))
    if not args.repeats:
        return 0
    med = {k: statistics.median(v) for k, v in res.items()}
    first = next(iter(variants))
    head = " | ".join(f"{n} thread{'s' if n > 1 else ''}" for n in threads)
    rows = []
    for name, over in variants.items():
        batch = over.get("_batch", 32)
        cells = []
        for n in threads:
            s = med[(name, n)]
            base = med[(first, n)] * batch / 32  # the same objects
            w = statistics.median(walls[(name, n)])
            cells.append(f"{s:.2f} s ({batch / s:.1f}/s, {base / s:.2f}x; wall {w:.2f} s)")
        runs = "; ".join(", ".join(f"{x:.2f}" for x in res[(name, n)]) for n in threads)
        rows.append(f"| {name} | {batch} | {' | '.join(cells)} | {runs} |")
    table = "\n".join(rows)

    part_text = ""
    if parts:
        keys = list(next(iter(parts.values())))
        cols = [f"{name} / {n} thr." for name, n in parts]
        lines = [f"| part | {' | '.join(cols)} |", "|---" * (len(cols) + 1) + "|"]
        for k in keys:
            lines.append(f"| {k} | " + " | ".join(f"{p[k]:.3f} s" for p in parts.values()) + " |")
        part_text = (
            "\nWhere the time of a step goes (each part timed alone on the same network and batch, median of "
            f"{max(3, args.steps)}, the same clock as above; the parts add up to about the whole step):\n\n"
            + "\n".join(lines)
            + "\n"
        )
    data_text = ""
    if data:
        cells = " | ".join(f"{crop}: {s * 1000:.0f} ms" for crop, s in data.items())
        data_text = (
            "\nData loading, one process (`num_workers: 0`), batch 32 from 40 generated frames (cached after a "
            "warm-up), official augmentations, CPU time per batch by crop size: "
            f"{cells}. With `num_workers: 1` this runs in a worker process beside the step.\n"
        )
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    cmd = " ".join(sys.argv[1:])
    body = f"""## Pose training step (`benchmarks/pose_step.py`)

Machine: {machine()}; torch threads: {", ".join(map(str, threads))} (`torch.set_num_threads`, interleaved;
`OMP_NUM_THREADS={os.environ.get("OMP_NUM_THREADS", "unset")}`); load average {load} at the end (the machine was
shared with another job). Command: `OMP_NUM_THREADS=1 .venv/bin/python benchmarks/pose_step.py {cmd}`.

`Trainer.train_step` (forward, loss, backward, clip, Adam, LR step) of the release pose network before its levers:
the compact preset with the EfficientNet-Lite0 RGB backbone from the packaged ImageNet weights, the x0 diffusion
preset, batch 32, crop 192, float32; on synthetic batches of the real layout (data loading is measured apart,
below). Each row changes the training config only. Median over {args.repeats} repeats (each the median of
{args.steps} steps after a warm-up step), the configurations interleaved; the cell: time per step (objects/s,
speed-up over the first row at the same threads, per object; the wall time); the last column: each repeat's time.
The time is the process's CPU time at 1 thread (the step's cost while it has a core: another job on this machine
took the core from it at moments, which the wall time includes), the wall time at more threads.

| configuration | batch | {head} | per repeat (s) |
|---|---|{"---|" * len(threads)}---|
{table}
{part_text}{data_text}
What bfloat16 does to the gradient: the next section.
"""
    print(body)
    if not args.no_write:
        update_section("pose_step", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main, "pose_step"))
