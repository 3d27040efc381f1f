"""Learning curves: the compact model trained on generated scenes, scored on a held-out split.

Run: ``.venv/bin/python benchmarks/learning.py [--steps 1500] [--configs paper,regression,...]``; writes
the ``learning`` section of docs/benchmarks.md, ``docs/learning_curves.png`` and ``docs/learning.json``.

Data: a synthetic train split and a held-out synthetic val split of another seed, made by
``monodiff9d synth`` (sizes and seeds in the output). Sensor depth, ground-truth masks, the ``aabb``
IoU. Every configuration trains through ``Trainer.fit()`` with the real DataLoader and the official
augmentations, and is scored every ``--eval-every`` steps by the project's one inference path
(``training.validate``) on the val split and on a spread-out subset of the *training* frames (no
augmentation), so over-fitting shows. Besides the NOCS APs, the median errors of each object's own
prediction (the prediction of its ground-truth mask) are recorded.

Resumable: each configuration's curve is written to ``--work/<name>.json`` as it finishes and is
skipped on a rerun (delete the file to redo it). One configuration is one process-sized step of a
few minutes; the whole default suite takes about an hour on a 2-core CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, update_section
from monodiff9d.data.loaders import TestDataset, make_test_loader
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import GroundTruthMasks
from monodiff9d.data.subsets import spread_subset
from monodiff9d.diffusion.config import preset as diffusion_preset
from monodiff9d.io import atomic_write_text
from monodiff9d.model.config import ModelConfig
from monodiff9d.training.loop import Trainer
from monodiff9d.training.pose import DataConfig, OptimConfig, PoseTrainConfig, PoseTraining
from monodiff9d.training.validate import validate

DOCS = Path(__file__).resolve().parents[1] / "docs"
#: headline keys of the evaluator, in the paper's order, and their labels
METRICS = ("IoU50", "IoU75", "5deg5cm", "10deg5cm", "10deg10cm", "10deg", "10cm")
LABELS = dict(zip(METRICS, ("3D50", "3D75", "5°5cm", "10°5cm", "10°10cm", "10°", "10cm"), strict=True))

#: A cheaper compact network (a 4x4 patch stem, then three stride-2 stages, instead of five 3x3 stride-2
#: stages from 192x192; no PointNet feature transform): a CPU model step of 0.19-0.25 s instead of
#: 0.29 s (float32). ``x0-patch-stem`` measures what it costs in accuracy.
PATCH_STEM = {"tiny_cnn_widths": (32, 64, 128, 128), "tiny_cnn_stem_stride": 4, "feature_transform": False}

#: The step levers of ``configs/release_pose.yaml``: those that keep float32, and the bfloat16 ones.
RELEASE_LEVERS = {"channels_last": True, "freeze_bn": True, "freeze_rgb_stages": 3}
BF16_LEVERS = {"cpu_amp": True, "float32_depthwise": True}

#: name -> (model overrides, diffusion preset and overrides, description). Model keys starting with
#: ``_`` are run settings: ``_init`` (RGB backbone init), ``_amp`` (bfloat16 autocast), ``_steps`` and
#: ``_lr_step`` (override --steps / --lr-step), ``_data`` ((scenes, frames per scene) of its own train split),
#: ``_train`` (fields of the training config: the step levers of ``benchmarks/pose_step.py``).
CONFIGS: dict[str, tuple[dict, dict, str]] = {
    "paper": ({}, {"preset": "paper"}, "the paper's objective: epsilon, linear betas, leading [500, 0], x0 clip"),
    "regression": ({"diffusion": False}, {"preset": "paper"}, "the regression twin (diffusion=False), same loss"),
    "trailing": ({}, {"preset": "paper", "timestep_spacing": "trailing"}, "epsilon, trailing [999, 499]"),
    "cosine": ({}, {"preset": "paper", "beta_schedule": "squaredcos_cap_v2"}, "epsilon, cosine schedule"),
    "x0": ({}, {"preset": "paper", "prediction_type": "sample"}, "x0 prediction"),
    "v": ({}, {"preset": "paper", "prediction_type": "v_prediction"}, "v prediction"),
    "x0-preset": ({}, {"preset": "x0"}, "the x0 preset as shipped (x0 prediction, rotation projected onto SO(3))"),
    "x0-patch-stem": (
        PATCH_STEM,
        {"preset": "x0"},
        "x0 preset, the cheaper patch-stem network (no feature T-Net)",
    ),
    "regression-patch-stem": (
        {**PATCH_STEM, "diffusion": False},
        {"preset": "paper"},
        "the regression twin of the patch-stem network",
    ),
    "x0-no-ft": ({"feature_transform": False}, {"preset": "x0"}, "x0 preset, PointNet without its feature transform"),
    "x0-bf16": ({"_amp": True}, {"preset": "x0"}, "x0 preset, bfloat16 autocast (cpu_amp)"),
    "x0-long": (
        {"_steps": 3000, "_lr_step": 1500},
        {"preset": "x0"},
        "x0 preset, 3000 steps (one LR triangle of 1500 up, 1500 down)",
    ),
    "x0-wide-data": (
        {"_data": (200, 1)},
        {"preset": "x0"},
        "x0 preset, a train split of 200 scenes x 1 frame (as many frames, more object instances)",
    ),
    # 150 steps only: on this CPU a Lite0 step takes 2.3-3 s, 6-8x the tiny_cnn one (600 steps would take over an
    # hour); with the same LR schedule, its curve is the first 150 steps of the others'.
    "x0-lite0": (
        {"rgb_backbone": "efficientnet_lite0", "_init": "imagenet", "_steps": 150},
        {"preset": "x0"},
        "x0 preset, RGB backbone EfficientNet-Lite0 from ImageNet (instead of tiny_cnn from scratch), 150 steps",
    ),
    # The step levers of configs/release_pose.yaml (benchmarks/pose_step.py), which also keep what the ImageNet start
    # learnt (BatchNorm statistics; the stem and blocks.0-1), and the same in float32 (no bfloat16). Against x0-lite0
    # at the same step, they show what the levers cost in accuracy.
    "x0-lite0-release": (
        {
            "rgb_backbone": "efficientnet_lite0",
            "_init": "imagenet",
            "_steps": 150,
            "_train": {**RELEASE_LEVERS, **BF16_LEVERS},
        },
        {"preset": "x0"},
        "x0-lite0 with the release step levers (bf16 + fp32 depthwise, channels_last, frozen BN and stages 1-3)",
    ),
    "x0-lite0-release-fp32": (
        {"rgb_backbone": "efficientnet_lite0", "_init": "imagenet", "_steps": 150, "_train": RELEASE_LEVERS},
        {"preset": "x0"},
        "x0-lite0-release in float32 (channels_last, frozen BN and stages 1-3), 150 steps",
    ),
    "unit": (
        {},
        {"preset": "paper", "size_scale": 0.1, "translation_scale": 0.05, "clip_sample_range": 10.0},
        "epsilon, sizes / 0.1 m and offsets / 0.05 m before noising",
    ),
    "unit-trailing": (
        {},
        {
            "preset": "paper",
            "size_scale": 0.1,
            "translation_scale": 0.05,
            "clip_sample_range": 10.0,
            "timestep_spacing": "trailing",
        },
        "unit scale and trailing spacing",
    ),
    "unit-x0": (
        {},
        {
            "preset": "paper",
            "size_scale": 0.1,
            "translation_scale": 0.05,
            "clip_sample_range": 10.0,
            "prediction_type": "sample",
            "timestep_spacing": "trailing",
        },
        "unit scale, x0 prediction, trailing spacing",
    ),
}


def generate(out: Path, split: str, scenes: int, frames: int, seed: int) -> None:
    if (out / "CAMERA" / f"{split}_list.txt").is_file():
        return
    # A child process: rendering loads Mesa's LLVM, which clashes with triton in this process.
    cmd = [sys.executable, "-m", "monodiff9d.cli.main", "synth", "--out", str(out), "--split", split]
    cmd += ["--scenes", str(scenes), "--frames", str(frames), "--seed", str(seed), "--workers", "2", "--no-progress"]
    subprocess.run(cmd, check=True)


def eval_loader(root: Path, split: str, n: int | None):
    frames = nocs_frames(root, "synthetic", split)
    frames = [frames[i] for i in spread_subset(len(frames), n, 0)]
    return make_test_loader(TestDataset(frames, GroundTruthMasks(), seed=0), frames_per_batch=4)


def own_errors(result) -> dict[str, float]:
    """Median errors of each GT object's own prediction (GT masks: prediction j is object j)."""
    p = result.pairs
    own = p.pred == p.gt
    return {
        "median_cm": float(np.median(p.cm[own])),
        "median_deg": float(np.median(p.degrees[own])),
        "median_iou": float(np.median(p.iou[own])),
    }


class CurveTrainer(Trainer):
    """Scores the val split *and* the training frames at every validation step."""

    def __init__(self, cfg: PoseTrainConfig, train_eval, val_eval) -> None:
        super().__init__(PoseTraining(cfg))
        self.train_eval, self.val_eval = train_eval, val_eval
        self.curve: list[dict] = []
        self.t0 = time.perf_counter()

    def evaluate(self):
        row = {"step": self.step, "train_s": time.perf_counter() - self.t0}
        out = None
        for name, loader in (("val", self.val_eval), ("train", self.train_eval)):
            gen = torch.Generator(device=self.device).manual_seed(self.cfg.seed)
            result, _ = validate(self.net, self.cfg.diffusion, loader, gen, self.device)
            head = result.headline()["mean"]
            per_class = {c: v["10deg10cm"] for c, v in result.headline().items() if c != "mean"}
            row[name] = {**{m: head[m] for m in METRICS}, **own_errors(result), "class_10deg10cm": per_class}
            out = out or result
        self.curve.append(row)
        print(json.dumps(row), flush=True)
        self.t0 = time.perf_counter() - row["train_s"]  # evaluation time is not training time
        return out.headline()["mean"]  # the val split's row of val_log.csv


def centroid_reference(root: Path) -> dict:
    """No network: translation = the point centroid, size = the category's mean training size,
    rotation = identity. What the val metrics give for a model that learnt nothing from its input."""
    from monodiff9d.evaluation.metrics import evaluate
    from monodiff9d.pipeline import ObjectPredictions, frame_results

    sizes: dict[int, list] = {}
    for ref in nocs_frames(root, "synthetic", "train"):
        gt = ref.read_ground_truth()
        for c, sz in zip(gt.class_ids, gt.sizes, strict=True):
            sizes.setdefault(int(c), []).append(sz)
    mean = {c: np.mean(v, axis=0) for c, v in sizes.items()}
    overall = np.mean([x for v in sizes.values() for x in v], axis=0)  # for a class absent from train
    results = []
    for fb in eval_loader(root, "val", None):
        ob = fb.objects
        t = ob.points.double().mean(dim=1).numpy()
        s = np.stack([mean.get(int(c), overall) for c in ob.category]) if len(ob) else np.zeros((0, 3))
        R = np.repeat(np.eye(3)[None], len(ob), axis=0)
        results.extend(frame_results(fb, ObjectPredictions(R, t, s)))
    result = evaluate(results, iou_variant="aabb")
    head = result.headline()["mean"]
    return {**{m: head[m] for m in METRICS}, **own_errors(result)}


def build_config(name: str, args) -> tuple[PoseTrainConfig, dict]:
    """The PoseTrainConfig of configuration ``name`` and its run settings (the ``_`` keys)."""
    model_over, diff, _ = CONFIGS[name]
    diff, model_over = dict(diff), dict(model_over)
    run = {k: model_over.pop(k) for k in list(model_over) if k.startswith("_")}
    run.setdefault("_init", args.rgb_backbone_init)
    run.setdefault("_data", (args.train_scenes, args.frames))
    steps = run.get("_steps", args.steps)
    model = ModelConfig.preset("compact", **{**model_over, **args.model})
    cfg = PoseTrainConfig(
        model=model,
        diffusion=diffusion_preset(diff.pop("preset"), **diff),
        data=DataConfig(
            synthetic_root=str(train_root(args, run["_data"])),
            real_dataset=None,
            val_dataset=None,
            batch_sizes=(args.batch,),
            num_workers=args.workers,
        ),
        optim=OptimConfig(
            lr_min=args.lr_min, lr_max=args.lr_max, step_size=run.get("_lr_step", args.lr_step), grad_clip_norm=1.0
        ),
        out_dir=str(args.work / name),
        max_steps=steps,
        log_every=50,
        val_every=max(args.eval_every, steps // 6),
        ckpt_every=steps,
        seed=args.seed,
        cpu_amp=run.get("_amp", args.cpu_amp),
        tensorboard=False,
        rgb_backbone_init=run["_init"],
    )
    return cfg.replace(**run.get("_train", {})), run


def train_root(args, data: tuple[int, int]) -> Path:
    """The train split's root: the shared one, or a configuration's own (``_data``)."""
    if tuple(data) == (args.train_scenes, args.frames):
        return args.work / "data"
    return args.work / f"data-{data[0]}x{data[1]}"


def config_key(cfg: PoseTrainConfig) -> dict:
    """The configuration as JSON gives it back (tuples become lists): what a cached result must match."""
    return json.loads(json.dumps(cfg.to_dict()))


def run_config(name: str, args, val_root: Path) -> dict:
    cfg, run = build_config(name, args)
    root = Path(cfg.data.synthetic_root)
    generate(root, "train", *run["_data"], args.data_seed)
    tr = CurveTrainer(cfg, eval_loader(root, "train", args.eval_frames), eval_loader(val_root, "val", None))
    tr.evaluate()  # step 0: the untrained model
    tr.t0 = time.perf_counter()
    logs = tr.fit()
    return {
        "name": name,
        "description": CONFIGS[name][2],
        "config": config_key(cfg),
        "train_split": {"scenes": run["_data"][0], "frames": run["_data"][1], "seed": args.data_seed},
        "parameters": sum(p.numel() for p in tr.net.parameters()),
        "curve": tr.curve,
        "final_loss": float(np.mean([s.loss for s in logs[-20:]])),
        "objects_per_s": float(np.median([s.samples_per_s for s in logs[len(logs) // 2 :]])),
    }


def plot(results: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = [
        ("val", "10deg10cm"),
        ("val", "IoU50"),
        ("val", "median_deg"),
        ("val", "median_cm"),
        ("train", "10deg10cm"),
    ]
    fig, axes = plt.subplots(1, len(panels), figsize=(4 * len(panels), 3.6))
    for ax, (split, key) in zip(axes, panels, strict=True):
        for r in results:
            steps = [c["step"] for c in r["curve"]]
            vals = [c[split][key] * (100 if not key.startswith("median") else 1) for c in r["curve"]]
            ax.plot(steps, vals, marker=".", label=r["name"])
        unit = "AP %" if not key.startswith("median") else ("deg" if key.endswith("deg") else "cm")
        ax.set_title(f"{split}: {LABELS.get(key, key)} ({unit})")
        ax.set_xlabel("step")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def write_docs(results: list[dict], args, sizes: dict) -> str:
    rows = []
    for r in results:
        last = r["curve"][-1]
        v, t = last["val"], last["train"]
        rows.append(
            f"| {r['name']} | {CONFIGS.get(r['name'], (0, 0, r['description']))[2]} | {last['step']} | "
            + " | ".join(f"{100 * v[m]:.1f}" for m in METRICS)
            + f" | {v['median_deg']:.1f}° / {v['median_cm']:.1f} cm"
            + f" | {100 * t['10deg10cm']:.1f} / {100 * t['IoU50']:.1f}"
            + f" | {r['final_loss']:.3f} | {r['objects_per_s']:.0f} |"
        )
    ref = sizes.get("reference")
    if ref is not None:
        rows.append(
            "| reference | no network: point centroid, mean training size, identity rotation | – | "
            + " | ".join(f"{100 * ref[m]:.1f}" for m in METRICS)
            + f" | {ref['median_deg']:.1f}° / {ref['median_cm']:.1f} cm | – | – | – |"
        )
    head = " | ".join(LABELS[m] for m in METRICS)
    cmd = " ".join(["benchmarks/learning.py", *sys.argv[1:]])
    classes = None
    class_rows = []
    for r in results:
        last = r["curve"][-1]
        per = last["val"].get("class_10deg10cm")
        if per is None:
            continue
        classes = classes or list(per)
        tr = last["train"].get("class_10deg10cm", {})
        class_rows.append(
            f"| {r['name']} | "
            + " | ".join(f"{100 * per[c]:.0f} / {100 * tr.get(c, float('nan')):.0f}" for c in classes)
            + " |"
        )
    class_table = ""
    if classes:
        class_table = (
            "Per category, 10°10cm AP (%) at the last step, val / train frames (the mean above averages these six):\n\n"
            + f"| config | {' | '.join(classes)} |\n|---|{'---|' * len(classes)}\n"
            + "\n".join(class_rows)
            + "\n"
        )
    backbone = backbone_comparison({r["name"]: r for r in results})
    body = f"""## Learning curves (`benchmarks/learning.py`)

Machine: {machine()}, {torch.get_num_threads()} torch threads.
Command: `.venv/bin/python {cmd}`.

Data: synthetic train split of {sizes["train_frames"]} frames ({sizes["train_scenes"]} scenes x
{args.frames} frames, {sizes["train_objects"]} object instances, seed {args.data_seed}); held-out val split of
{sizes["val_frames"]} frames ({sizes["val_scenes"]} scenes, seed {args.data_seed + 1}, other object instances).
Sensor depth, ground-truth masks, `aabb` IoU. `compact` network ({results[0]["parameters"]:,} parameters),
batch {args.batch}, {args.steps} steps, Adam with the cyclic LR {args.lr_min:g}..{args.lr_max:g} (step {args.lr_step}),
official augmentations, seed {args.seed}; DDIM with 2 steps at test time. Train columns: {args.eval_frames}
training frames, unaugmented.

Val APs (%) at the last step, median errors of each object's own prediction, and on the training frames
(10°10cm / 3D50):

| config | objective | step | {head} | val median rot / trans | train 10°10cm / 3D50 | loss | objects/s |
|---|---|---|{"---|" * len(METRICS)}---|---|---|---|
{chr(10).join(rows)}

{class_table}
`objects/s` is each run's training throughput; several runs shared the CPU with other jobs, so it is
not a speed measurement (that is `benchmarks/train_speed.py`, below). A configuration's own
`_steps` / `_data` (see `CONFIGS` in the script) override the step count and train split above.

{backbone}![learning curves](learning_curves.png)

Every point of every curve is in `docs/learning.json`.
"""
    return body


def backbone_comparison(by_name: dict[str, dict]) -> str:
    """The ImageNet Lite0 start against tiny_cnn from scratch: at the same step, and at about the same CPU time."""
    lite, tiny = by_name.get("x0-lite0"), by_name.get("x0-preset")
    if lite is None or tiny is None:
        return ""
    step = lite["curve"][-1]["step"]
    same = next((row for row in tiny["curve"] if row["step"] == step), None)
    if same is None:
        return ""
    a, b, c = lite["curve"][-1]["val"], same["val"], tiny["curve"][-1]["val"]

    def cell(v):
        return f"{100 * v['IoU50']:.1f} / {100 * v['10deg10cm']:.1f} / {v['median_deg']:.1f}°"

    return f"""**RGB backbone** (val 3D50 / 10°10cm / median rotation error; same LR schedule, so step {step} of both
runs saw the same learning rates):

| backbone | at step {step} | at its last step |
|---|---|---|
| EfficientNet-Lite0, ImageNet start (x0-lite0) | {cell(a)} | (step {step}) |
| tiny_cnn, random start (x0-preset, the shipped compact) | {cell(b)} | {cell(c)} (step {tiny["curve"][-1]["step"]}) |

Step for step the pretrained Lite0 learns much faster, but on this CPU its step costs 6-8x a tiny_cnn step (2.3-3 s
against 0.38 s at batch 32, measured alone), so in about the same CPU time ({step} Lite0 steps took 7 minutes with
their evaluations, {tiny["curve"][-1]["step"]} tiny_cnn steps take 4-6.5 minutes) the tiny_cnn run is far
ahead. The compact preset keeps tiny_cnn for the CPU budget of the embedded default; with a GPU or a longer budget
the ImageNet Lite0 start is the better choice (`model.rgb_backbone: efficientnet_lite0`,
`rgb_backbone_init: imagenet`). Not measured here: Lite0 for the full {tiny["curve"][-1]["step"]} steps of this
benchmark (over an hour here); the accuracy suite below does train it for 600 steps, with trained depth instead of
sensor depth: see its Lite0 row.

"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--configs", default=",".join(CONFIGS), help=f"comma-separated, of {list(CONFIGS)}")
    ap.add_argument("--work", type=Path, default=Path("runs/bench_learning"))
    ap.add_argument("--train-scenes", type=int, default=40)
    ap.add_argument("--val-scenes", type=int, default=8)
    ap.add_argument("--frames", type=int, default=5, help="frames per scene")
    ap.add_argument("--data-seed", type=int, default=100)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--eval-every", type=int, default=250)
    ap.add_argument("--eval-frames", type=int, default=40, help="training frames scored per evaluation")
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--workers", type=int, default=1)
    ap.add_argument("--lr-min", type=float, default=1e-5)
    ap.add_argument("--lr-max", type=float, default=1e-3)
    ap.add_argument("--lr-step", type=int, default=750)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--cpu-amp", action="store_true")
    ap.add_argument("--rgb-backbone", default=None, help="override the compact preset's RGB backbone")
    ap.add_argument("--rgb-backbone-init", default=None)
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args()
    args.model = {"rgb_backbone": args.rgb_backbone} if args.rgb_backbone else {}
    args.work.mkdir(parents=True, exist_ok=True)
    root = args.work / "data"
    generate(root, "train", args.train_scenes, args.frames, args.data_seed)
    generate(root, "val", args.val_scenes, args.frames, args.data_seed + 1)
    meta = json.loads((root / "dataset.json").read_text())
    sizes = {
        "train_scenes": args.train_scenes,
        "val_scenes": args.val_scenes,
        "train_frames": len(nocs_frames(root, "synthetic", "train")),
        "val_frames": len(nocs_frames(root, "synthetic", "val")),
        "train_objects": meta["splits"]["train"]["counts"]["models"],
    }
    names = [n for n in args.configs.split(",") if n]
    unknown = [n for n in names if n not in CONFIGS]
    if unknown:
        ap.error(f"--configs: unknown {unknown}; expected some of {list(CONFIGS)}")
    results = []
    for name in names:
        path = args.work / f"{name}.json"
        if path.is_file():
            cached = json.loads(path.read_text())
            if cached.get("config") == config_key(build_config(name, args)[0]):
                results.append(cached)
                continue
            print(f"== {name}: {path} was made with another configuration; training again", flush=True)
        print(f"== {name}", flush=True)
        r = run_config(name, args, root)
        atomic_write_text(path, json.dumps(r, indent=1))
        results.append(r)
    if args.no_write:
        return 0
    sizes["reference"] = centroid_reference(root)
    atomic_write_text(DOCS / "learning.json", json.dumps({"sizes": sizes, "results": results}, indent=1))
    plot(results, DOCS / "learning_curves.png")
    body = write_docs(results, args, sizes)
    print(body)
    update_section("learning", body)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
