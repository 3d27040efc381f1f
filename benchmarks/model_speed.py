"""Pose-estimation speed of the ``paper`` and ``compact`` networks: ``MonoDiff9DPipeline.predict_objects``.

Run (``REV`` = the commit to compare with, e.g. the one before a speed change)::

    git worktree add --detach /tmp/md9d-base REV
    .venv/bin/python benchmarks/model_speed.py --baseline-src /tmp/md9d-base/src

prints a markdown section and writes it as the ``model`` section of docs/benchmarks.md (``--no-write``:
print only). Without ``--baseline-src`` only this tree is timed.

What is timed is the code users run: :meth:`~monodiff9d.pipeline.MonoDiff9DPipeline.predict_objects`
(what ``predict``, ``evaluate`` and training validation call) on a batch of B objects (192x192
crops, 1024 points each): the condition encoder once, then S = 2 DDIM steps of the three part
denoisers (the ``paper`` diffusion preset: timesteps 500, 0, one hypothesis), and the decoding into
poses, float32. Weights are random (seed 0; speed does not depend on their values); both trees build
the same network and the last column compares their poses.

This machine's speed varies about 2x from day to day and with the other jobs on it, so speed is only
compared within one run: each tree runs in its own worker process, built once (the network, the
inputs, one warm-up call), and the parent asks the workers for one timed call at a time, alternating
between the trees (ABBA order), at least ``--repeats`` rounds and ``--min-seconds`` per row. The table gives the
median time of each tree and the median of the per-round ratios, with their spread (lowest-highest).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))  # this tree's package, wherever it is installed
sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, run_main, update_section
from monodiff9d.model.official import OFFICIAL_NUM_PARAMETERS

SRC = Path(__file__).resolve().parents[1] / "src"

# The worker: builds one network in one tree, then answers "run" with the wall and CPU time of one
# predict_objects call, and "poses" with the poses of the last call. Only uses APIs older trees have too.
WORKER = r"""
import json, sys, time
import numpy as np, torch
from monodiff9d.data.batch import ObjectBatch
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.model.config import ModelConfig
from monodiff9d.model.network import MonoDiff9DNet
from monodiff9d.pipeline import MonoDiff9DPipeline
spec = json.loads(sys.argv[1])
if spec["threads"]:
    torch.set_num_threads(spec["threads"])
torch.manual_seed(0)
net = MonoDiff9DNet(ModelConfig.preset(spec["preset"])).eval()
pipe = MonoDiff9DPipeline(net, diffusion_preset("paper"))
g = torch.Generator().manual_seed(1)
B = spec["batch"]
objects = ObjectBatch(
    rgb=torch.randn(B, 3, 192, 192, generator=g),
    points=torch.tensor([0.0, 0.0, 0.7]) + 0.05 * torch.randn(B, 1024, 3, generator=g),
    category=torch.arange(B) % 6 + 1,
)
def predict():
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=spec.get("bf16", False)):
        return pipe.predict_objects(objects)
out = predict()  # warm-up
print(json.dumps({"ready": True, "threads": torch.get_num_threads()}), flush=True)
for line in sys.stdin:
    if line.strip() == "run":
        w0, c0 = time.perf_counter(), time.process_time()
        out = predict()
        print(json.dumps({"wall": time.perf_counter() - w0, "cpu": time.process_time() - c0}), flush=True)
    elif line.strip() == "poses":
        print(json.dumps({k: getattr(out, k).tolist() for k in ("rotation", "translation", "size")}), flush=True)
"""


class Worker:
    """A child process running ``code`` (its argument: ``spec`` as JSON) on the package in ``src``; it prints one JSON
    line when ready (with the torch ``threads``), then answers each command line with one JSON line."""

    def __init__(self, code: str, src: Path, spec: dict):
        env = {**os.environ, "PYTHONPATH": str(src)}
        # Ctrl-C reaches the whole process group: the worker then ends silently (the default action, not a
        # KeyboardInterrupt traceback) and the parent reports the interrupt in one line (``run_main``).
        code = "import signal\nsignal.signal(signal.SIGINT, signal.SIG_DFL)\n" + code
        self.proc = subprocess.Popen(
            [sys.executable, "-c", code, json.dumps(spec)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
            env=env,
        )
        self.src = src
        self.ready = self.read()
        self.threads = self.ready["threads"]

    def read(self) -> dict:
        line = self.proc.stdout.readline()  # type: ignore[union-attr]
        if not line:
            raise RuntimeError(f"the worker on {self.src} died (exit {self.proc.wait()})")
        return json.loads(line)

    def ask(self, command: str) -> dict:
        self.proc.stdin.write(command + "\n")  # type: ignore[union-attr]
        self.proc.stdin.flush()  # type: ignore[union-attr]
        return self.read()

    def close(self) -> None:
        self.proc.stdin.close()  # type: ignore[union-attr]
        self.proc.wait()


def describe(src: Path) -> str:
    """The git commit of the checkout holding ``src`` (``+dirty`` with uncommitted changes), or its path."""
    try:
        run = lambda *a: subprocess.run(["git", "-C", str(src), *a], capture_output=True, text=True, check=True)  # noqa: E731
        commit = run("rev-parse", "--short", "HEAD").stdout.strip()
        dirty = run("status", "--porcelain", "--untracked-files=no", "--", ".").stdout.strip()
        return f"{commit}{'+dirty' if dirty else ''}"
    except (OSError, subprocess.CalledProcessError):
        return str(src)


def max_pose_difference(a: dict, b: dict) -> float:
    """Largest difference between two trees' poses: rotation entries, translation and size in metres."""
    import numpy as np

    return max(float(np.abs(np.asarray(a[k]) - np.asarray(b[k])).max()) for k in ("rotation", "translation", "size"))


BF16 = "this tree, bfloat16 autocast"


def measure(
    preset: str,
    batch: int,
    repeats: int,
    min_seconds: float,
    baseline: Path | None,
    threads: int,
    clock: str,
    bf16: bool = False,
) -> dict:
    spec = {"preset": preset, "batch": batch, "threads": threads}
    trees = {"this tree": Worker(WORKER, SRC, spec)}
    if baseline is not None:
        trees["baseline"] = Worker(WORKER, baseline, spec)
    if bf16:
        trees[BF16] = Worker(WORKER, SRC, {**spec, "bf16": True})
    names = list(trees)
    walls: dict[str, list[float]] = {n: [] for n in names}
    start = time.perf_counter()
    r = 0
    while r < repeats or (time.perf_counter() - start < min_seconds and r < 50 * repeats):
        order = names if r % 2 == 0 else names[::-1]  # ABBA: drift within a round cancels
        for n in order:
            walls[n].append(trees[n].ask("run")[clock])
        r += 1
        print(
            f"  {preset} B={batch} round {r}: " + ", ".join(f"{n} {walls[n][-1] * 1000:.0f} ms" for n in names),
            flush=True,
        )
    res = {"threads": trees["this tree"].threads, "walls": walls}
    if baseline is not None:
        res["ratios"] = [b / a for a, b in zip(walls["this tree"], walls["baseline"], strict=True)]
        res["pose_diff"] = max_pose_difference(trees["this tree"].ask("poses"), trees["baseline"].ask("poses"))
    if bf16:
        res["bf16_ratios"] = [a / b for a, b in zip(walls["this tree"], walls[BF16], strict=True)]
        res["bf16_diff"] = max_pose_difference(trees["this tree"].ask("poses"), trees[BF16].ask("poses"))
    for w in trees.values():
        w.close()
    return res


def parameter_rows() -> list[str]:
    """Parameter counts per part of each preset (networks built on the meta device: no memory, no time)."""
    import torch

    from monodiff9d.model.config import ModelConfig
    from monodiff9d.model.network import MonoDiff9DNet

    def count(module: torch.nn.Module | None) -> int:
        return 0 if module is None else sum(p.numel() for p in module.parameters())

    rows = []
    for preset in ("paper", "compact"):
        with torch.device("meta"):
            net = MonoDiff9DNet(ModelConfig.preset(preset))
        enc = net.encoder
        fusion = sum(count(getattr(enc, n, None)) for n in ("rgb_self", "points_self", "rgb_cross", "points_cross"))
        rows.append(
            f"| {preset} | {net.num_parameters():,} | {count(enc.rgb_backbone) + count(enc.rgb_proj):,} | "
            f"{count(enc.pointnet):,} | {fusion:,} | {count(net.time_embed):,} | {count(net.denoisers):,} | "
            f"{net.config.denoiser_width} x {net.config.depth} |"
        )
    return rows


def bf16_error_rows(golden: Path) -> list[str]:
    """The poses of the golden parity inputs (the paper preset under the spec weights W1 / W2, the official 2-step
    DDIM loop from the recorded noise), computed in float32, under bfloat16 autocast and with bfloat16 weights,
    against the official code's float32 poses (``official_model_golden.npz``)."""
    import gc

    import numpy as np
    import torch
    from diffusers import DDIMScheduler

    from monodiff9d.model import official
    from monodiff9d.model.pose import pack_pose, unpack_pose

    with np.load(golden / "official_model_golden.npz") as f:
        g = {k: f[k] for k in f.files}
    meta = json.loads((golden / "official_model_golden_meta.json").read_text())
    manifest = official.read_manifest(golden / "model_manifest.json")

    def poses(model: torch.nn.Module, mode: str) -> dict[str, np.ndarray]:
        rgb, pts = torch.from_numpy(g["input_rgb"]), torch.from_numpy(g["input_pts"])
        ddim = DDIMScheduler(**{k: v for k, v in meta["ddim_config"].items() if not k.startswith("_")})
        ddim.set_timesteps(meta["ddim_num_inference_steps"])
        x = pack_pose(*(torch.from_numpy(g[f"eval_noise_{s}"]) for s in "stR"))
        dtype = torch.bfloat16 if mode == "bfloat16 weights" else torch.float32
        with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=mode == "bfloat16 autocast"):
            cond = model.encode(rgb.to(dtype), pts.to(dtype))
            for t in ddim.timesteps:
                eps = model(x.to(dtype), torch.full((len(x),), t), cond).float()
                x = ddim.step(eps, t, x, eta=0.0).prev_sample
        size, trans, rot = unpack_pose(x)
        return {"size": size, "translation": trans + cond.centroid.float(), "rotation": rot}

    rows = []
    for scheme, prefix in (("W1", ""), ("W2", "w2_")):
        model = official.build_meta_model().to_empty(device="cpu")
        official.load_official_weights(model, official.spec_weights(manifest, scheme))
        model.eval()
        results = {mode: poses(model, mode) for mode in ("float32", "bfloat16 autocast")}
        results["bfloat16 weights"] = poses(model.to(torch.bfloat16), "bfloat16 weights")
        del model
        gc.collect()
        for mode, out in results.items():
            cells = []
            for k in ("size", "translation", "rotation"):
                want = g[f"{prefix}eval_pred_{k}"].astype(np.float64)
                cells.append(f"{np.abs(out[k].double().numpy() - want).max():.1e}")
            rows.append(f"| {scheme} | {mode} | " + " | ".join(cells) + " |")
    return rows


#: The speed targets: (preset, batch) -> the speed-up over the baseline tree (9b301c1, the code they were set on)
TARGETS = {("paper", 32): 2.0, ("paper", 1): 2.5, ("compact", 32): 1.3}


def target_cell(preset: str, batch: int, speedup: float) -> str:
    t = TARGETS.get((preset, batch))
    if t is None:
        return "–"
    return f"{t:.1f}x: {'met' if speedup >= t else '**not met**'}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", type=Path, help="the src/ folder of the code to compare with")
    ap.add_argument("--repeats", type=int, default=9, help="timed calls per tree and configuration, at least")
    ap.add_argument(
        "--min-seconds", type=float, default=30.0, help="keep alternating until a configuration has run this long"
    )
    ap.add_argument("--batch", type=int, default=32, help="objects per batch for the batched rows")
    ap.add_argument("--presets", default="paper,compact")
    ap.add_argument("--threads", type=int, default=0, help="torch threads in the workers (0: torch's default)")
    ap.add_argument(
        "--clock",
        choices=("wall", "cpu"),
        default="wall",
        help="time a call by the wall clock, or by the worker's CPU time (steadier on a busy machine with 1 thread)",
    )
    ap.add_argument("--bf16", action="store_true", help="also time this tree under bfloat16 autocast")
    ap.add_argument(
        "--golden",
        type=Path,
        default=Path(__file__).resolve().parents[2] / "shared" / "golden",
        help="the official parity data, for the bfloat16 error table (skipped when missing)",
    )
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    args = ap.parse_args()
    if args.baseline_src is not None and not (args.baseline_src / "monodiff9d").is_dir():
        ap.error(f"--baseline-src {args.baseline_src}: no monodiff9d package there (give a checkout's src/ folder)")
    if args.repeats < 1:
        ap.error(f"--repeats {args.repeats}: expected at least 1 timed call")
    if not (math.isfinite(args.min_seconds) and args.min_seconds >= 0):
        ap.error(f"--min-seconds {args.min_seconds}: expected a finite number of seconds, 0 or more")
    if args.batch < 1:
        ap.error(f"--batch {args.batch}: expected at least 1 object")
    if args.threads < 0:
        ap.error(f"--threads {args.threads}: expected 0 (torch's default) or a positive thread count")
    from monodiff9d.model.config import PRESETS

    unknown = [p for p in args.presets.split(",") if p not in PRESETS]
    if unknown:
        names = ", ".join(map(repr, unknown))
        ap.error(f"--presets {args.presets}: unknown {names}; expected some of {sorted(PRESETS)}")
    base = args.baseline_src is not None

    rows, bf16_rows = [], []
    threads = None
    for preset in args.presets.split(","):
        for batch in (1, args.batch):
            res = measure(
                preset, batch, args.repeats, args.min_seconds, args.baseline_src, args.threads, args.clock, args.bf16
            )
            rounds = len(res["walls"]["this tree"])
            threads = res["threads"]
            new = statistics.median(res["walls"]["this tree"])
            row = f"| {preset} | {batch} | {rounds} | {new * 1000:.1f} ms | {batch / new:.1f} |"
            if base:
                old = statistics.median(res["walls"]["baseline"])
                q = res["ratios"]
                fastest = min(res["walls"]["baseline"]) / min(res["walls"]["this tree"])
                row += (
                    f" {old * 1000:.1f} ms | {batch / old:.1f} | **{statistics.median(q):.2f}x** "
                    f"({min(q):.2f}-{max(q):.2f}) | {fastest:.2f}x | {res['pose_diff']:.1e} |"
                    f" {target_cell(preset, batch, statistics.median(q))} |"
                )
            rows.append(row)
            print(row, flush=True)
            if args.bf16:
                q = res["bf16_ratios"]
                bf = statistics.median(res["walls"][BF16])
                bf16_rows.append(
                    f"| {preset} | {batch} | {bf * 1000:.1f} ms | {statistics.median(q):.2f}x "
                    f"({min(q):.2f}-{max(q):.2f}) | {res['bf16_diff']:.1e} |"
                )
    error_rows = bf16_error_rows(args.golden) if (args.golden / "official_model_golden.npz").is_file() else []

    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    header = "| preset | batch | rounds | this tree: time per call | objects/s |"
    rule = "|---|---|---|---|---|"
    if base:
        header += " baseline: time per call | objects/s | speed-up (spread) | fastest calls' ratio |"
        header += " max pose difference | target |"
        rule += "---|---|---|---|---|---|"
    cmd = " ".join(["benchmarks/model_speed.py", *sys.argv[1:]])
    trees = describe(SRC) + (f", baseline: {describe(args.baseline_src)}" if base else "")
    clock = "wall clock" if args.clock == "wall" else "worker's CPU time"
    sections = [
        f"""## Pose-estimation speed (`benchmarks/model_speed.py`)

Machine: {machine()}, {threads} torch threads; load average {load} at the end (its own workers included).
Command: `.venv/bin/python {cmd}`; this tree: {trees}.

Parameters (the official `DIFFUSION` has {OFFICIAL_NUM_PARAMETERS:,}: the paper preset lacks only its 124,416
never-used LayerNorm parameters):

| preset | parameters | RGB backbone | PointNet | fusion | time embedding | 3 denoisers | blocks (width x depth) |
|---|---|---|---|---|---|---|---|
{chr(10).join(parameter_rows())}

Timed: `MonoDiff9DPipeline.predict_objects`, the inference path of `predict`, `evaluate` and training validation, on
B objects (192x192 crops, 1024 points): encode once, S = 2 DDIM steps of the three part denoisers (`paper` diffusion
preset), one hypothesis, the decoding into poses; float32, random weights (seed 0), by the {clock}. Each tree runs in
its own worker process; the calls alternate between the trees (ABBA), one call of each per round, at least
{args.repeats} rounds and {args.min_seconds:g} s per row. Time per call: the median; speed-up: the median of the
per-round ratios baseline / this tree, lowest and highest in brackets; fastest calls' ratio: of each tree's fastest
call (the least disturbed by other jobs); max pose difference: between the trees' poses (rotation entries; metres) from
the same weights and noise. On a busy machine, `--threads 1 --clock cpu` is the steadier measure: with other jobs on
the cores, 2-thread OpenMP calls wait at every barrier for a preempted thread (here they ran 5-15x slower than one
thread while other jobs ran). A baseline tree: `git worktree add --detach DIR COMMIT`, then `--baseline-src DIR/src`;
the target column holds the speed targets, set against 9b301c1 (the code they were set on) as the baseline.

{header}
{rule}
{chr(10).join(rows)}

How (`src/monodiff9d/model/fastpath.py`; taken automatically without autograd, the same function up to float
rounding, `tests/model/test_fast_path.py`): PointNet and the T-Nets pool before their last bias and ReLU
(`max_n relu(W x_n + b) = relu(max_n W x_n + b)`) with `amax` (`max` also finds the arg-max, 10x slower), fold the
point transforms into the next layer's weight, fuse the other per-point layers' bias and ReLU into one oneDNN call,
and run a few objects at a time so that the per-point activations stay in the caches; the backbones fold BatchNorm
into their convolutions, in `channels_last` (the folded weights cached until a parameter changes); the channel
attention's softmax skips the max pass (the row maximum of `a_i k_j` is `a_i max k` or `a_i min k`), exponentiates in
place and takes the sum and the weighted sum in one product, a few objects at a time. Not applicable: the
"single-token attention is its value projection" shortcut (the official attention is over each head's channels, not
over tokens: `tests/model/test_official_parity.py`), and the condition's part of the first layer computed once per
object (a LayerNorm comes first; it would save 2 % of the paper denoiser's step 2). Tried and not kept: the three part
denoisers as one batched pass (13 % on the compact step at batch 5, for a second copy of the weights: its small-batch
steps are bound by streaming the weights, not by call overhead), `torch.compile` of a block (1.16x on a paper block at
batch 32 after 23 s of compilation), and `W x^T` in place of `x W^T` (faster for 16-32 rows only, erratically). At
batch 1 the paper preset is bound by memory bandwidth: each DDIM step streams the three denoisers' 1.5 GB of float32
weights for one object, which no exact rewrite reduces.""",
    ]
    if bf16_rows:
        sections.append(f"""bfloat16 autocast (`torch.autocast("cpu", torch.bfloat16)` around `predict_objects`; AMX on
this CPU), timed in the same rounds as this tree in float32: speed-up over float32 and the largest pose difference
from it (random weights: the poses are mostly clipped, so this difference understates the error; see below).

| preset | batch | bfloat16: time per call | speed-up over float32 | max pose difference |
|---|---|---|---|---|
{chr(10).join(bf16_rows)}""")
    if error_rows:
        sections.append(f"""bfloat16 error against the official float32 poses of the golden parity inputs
(`official_model_golden.npz`: the paper preset under the spec weights W1 and W2, 4 objects, the official 2-step DDIM
loop from the recorded noise); max absolute error of size and translation (metres) and of the rotation entries.
float32 is the parity tolerance's reference (1e-5 of the array's scale). bfloat16 is therefore not offered: its error
is 3-4 orders of magnitude above the parity tolerance (W2's full-rank weights are the informative case; W1 saturates
the clipped x0). The bfloat16 errors vary from run to run with the kernels chosen (thread count): e.g. W2 autocast
size 1e-2 to 4e-2, rotation 4e-2 to 7e-2.

| weights | precision | size | translation | rotation |
|---|---|---|---|---|
{chr(10).join(error_rows)}""")
    body = "\n\n".join(sections) + "\n"
    print()
    print(body)
    if not args.no_write:
        update_section("model", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main, "model_speed.py"))
