"""Training throughput on the CPU: ``Trainer.fit()`` (what ``monodiff9d train`` runs), before and after.

Run: ``.venv/bin/python benchmarks/train_speed.py --baseline-src /path/to/old/checkout/src``; writes the
``train_speed`` section of docs/benchmarks.md.

This machine's speed varies about 2x from day to day, so speed is only compared within one run: each
configuration runs in its own process (``PYTHONPATH`` = the source tree measured), and the runs of the
code under test and of the baseline tree (e.g. a ``git worktree`` of an older commit) alternate,
``--repeats`` times each; the table gives the median. The first configuration is the recipe
``configs/compact.yaml`` had before this work (the compact network, paper diffusion, batch 32,
official augmentations, 2 DataLoader workers), which both trees run; the others change one thing at
a time on this tree. A run trains ``--steps`` steps on generated scenes and times the steps after ``--warmup``
through the trainer's progress hook: data loading, forward, backward and optimiser, all included.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, update_section
from learning import PATCH_STEM

SRC = Path(__file__).resolve().parents[1] / "src"
SAME = "same recipe: compact, paper diffusion, 2 workers"

# Runs in the tree under test and in the baseline tree: the training API of either (the harness's since
# training/loop.py; before it, training/trainer.py's Trainer).
RUN = r"""
import json, sys, time
spec = json.loads(sys.argv[1])
times = []
class Bar:
    def update(self, n): times.append(time.perf_counter())
    def set_postfix(self, **kw): pass
    def close(self): pass
try:
    from monodiff9d.training.loop import Trainer
    from monodiff9d.training.pose import PoseTrainConfig, PoseTraining
    def train(progress):
        Trainer(PoseTraining(PoseTrainConfig.from_dict(spec["config"])), progress=progress).fit()
except ImportError:
    from monodiff9d.training.config import TrainConfig
    from monodiff9d.training.trainer import Trainer
    def train(progress):
        Trainer(TrainConfig.from_dict(spec["config"]), progress=progress).fit()
train(lambda total, initial, **kw: Bar())
w = spec["warmup"]
print(json.dumps({"step_s": (times[-1] - times[w - 1]) / (len(times) - w)}))
"""


def config(data: str, out: str, steps: int, preset: str, batch: int, extra: dict) -> dict:
    cfg = {
        "model": {"preset": preset},
        "diffusion": {"preset": "paper"},
        "data": {"synthetic_root": data, "batch_sizes": [batch], "depth": "sensor", "augment": "official"},
        "optim": {"lr_min": 1e-5, "lr_max": 1e-3, "step_size": 500, "grad_clip_norm": 1.0},
        "out_dir": out,
        "max_steps": steps,
        "log_every": 10_000,
        "val_every": None,
        "ckpt_every": 10_000,
        "seed": 0,
        "tensorboard": False,
    }
    for key, value in extra.items():
        node = cfg
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    cfg["data"].setdefault("num_workers", 2)
    return cfg


def measure(src: Path, cfg: dict, warmup: int) -> float:
    env = {**os.environ, "PYTHONPATH": str(src)}
    r = subprocess.run(
        [sys.executable, "-c", RUN, json.dumps({"config": cfg, "warmup": warmup})],
        capture_output=True,
        text=True,
        env=env,
    )
    if r.returncode != 0:
        raise RuntimeError(f"run failed ({src}):\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])["step_s"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline-src", type=Path, help="the src/ folder of the code to compare with")
    ap.add_argument("--baseline-label", default="baseline")
    ap.add_argument("--steps", type=int, default=40)
    ap.add_argument("--warmup", type=int, default=8)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--paper-steps", type=int, default=6, help="steps of the paper preset (0: skip)")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()

    # The cheaper network the learning benchmark measures as x0-patch-stem.
    patch = {f"model.{k}": list(v) if isinstance(v, tuple) else v for k, v in PATCH_STEM.items()}
    # name -> (overrides of this tree's config, run on the baseline too?)
    variants = {
        SAME: ({}, True),
        "without the frame cache": ({"data.frame_cache_mb": 0}, False),
        "Adam per-tensor loop": ({"optim.fused": False}, False),
        "1 worker": ({"data.num_workers": 1}, False),
        "1 worker + bfloat16 autocast (cpu_amp)": ({"data.num_workers": 1, "cpu_amp": True}, False),
        "1 worker, bf16, the patch-stem network": ({**patch, "data.num_workers": 1, "cpu_amp": True}, False),
    }
    res: dict[tuple[str, str], list[float]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        data = Path(tmp) / "data"
        code = (
            "import sys; from monodiff9d.data.synthetic import SynthConfig, generate\n"
            "if __name__ == '__main__':\n"
            "    generate(sys.argv[1], SynthConfig(split='train', scenes=20, frames_per_scene=10, seed=0))"
        )
        subprocess.run([sys.executable, "-c", code, str(data)], check=True, env={**os.environ, "PYTHONPATH": str(SRC)})
        for rep in range(args.repeats):
            for name, (extra, on_baseline) in variants.items():
                trees = [("this tree", SRC, extra)]
                if on_baseline and args.baseline_src is not None:
                    trees.append((args.baseline_label, args.baseline_src, {}))
                for label, src, over in trees:
                    out = str(Path(tmp) / f"run_{rep}")
                    cfg = config(str(data), out, args.steps, "compact", 32, over)
                    if label != "this tree":  # the old config has none of the new fields
                        cfg["data"].pop("frame_cache_mb", None)
                    s = measure(src, cfg, args.warmup)
                    res.setdefault((name, label), []).append(s)
                    print(f"[{rep}] {name} / {label}: {s:.3f} s/step, {32 / s:.1f} objects/s", flush=True)
        paper = {}
        if args.paper_steps:
            for label, src in [("this tree", SRC)] + (
                [(args.baseline_label, args.baseline_src)] if args.baseline_src else []
            ):
                cfg = config(str(data), str(Path(tmp) / "paper"), args.paper_steps + 2, "paper", 32, {})
                paper[label] = measure(src, cfg, 2)
                print(f"paper / {label}: {paper[label]:.2f} s/step", flush=True)

    med = {k: statistics.median(v) for k, v in res.items()}
    base = med.get((SAME, args.baseline_label))
    rows = []
    for (name, label), s in med.items():
        ratio = f"{base / s:.2f}x" if base else "–"
        runs = ", ".join(f"{32 / x:.0f}" for x in res[(name, label)])
        rows.append(f"| {name} | {label} | {s:.3f} s | {32 / s:.1f} | {ratio} | {runs} |")
    prow = "\n".join(f"| paper, batch 32 | {label} | {s:.2f} s | {32 / s:.1f} |" for label, s in paper.items())
    load = "/".join(f"{x:.1f}" for x in os.getloadavg())
    body = f"""## Training throughput on the CPU (`benchmarks/train_speed.py`)

Machine: {machine()}; load average {load} at the end. Command:
`.venv/bin/python benchmarks/train_speed.py {" ".join(sys.argv[1:])}`.

`Trainer.fit()` on 200 generated frames (20 scenes), batch 32, official augmentations, paper diffusion. The
first row is the recipe `configs/compact.yaml` had before this work (the compact network, 2 DataLoader
workers), run by both trees; the rows below change one thing at a time on this tree. The last row is the
cheaper patch-stem network, which the learning benchmark shows learning rotation more slowly.
{args.steps} steps per run, the
first {args.warmup} not timed; median of {args.repeats} runs, each in its own process, the trees
alternating. `{args.baseline_label}`: the code before this change (`--baseline-src`).

| configuration | code | time per step | objects/s | vs {args.baseline_label} | objects/s per run |
|---|---|---|---|---|---|
{chr(10).join(rows)}

The paper preset (394M parameters) on the same data:

| network | code | time per step | objects/s |
|---|---|---|---|
{prow}
"""
    print(body)
    if not args.no_write:
        update_section("train_speed", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
