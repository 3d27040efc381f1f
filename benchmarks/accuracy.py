"""The paper's accuracy claims tested in our synthetic world: depth, diffusion vs regression, the DDIM
sampler's settings, hypotheses and their spread, the Table 4 switches, the RGB backbone; and a one-frame
sim-to-real check on the REAL275 frame.

Run: ``.venv/bin/python benchmarks/accuracy.py [--budget-minutes 100] [--seeds 0,1,2] [--runs a,b]``; rerun until
it prints ``all runs done`` (each run's result is written as it finishes and skipped on a rerun, and no new
training starts after ``--budget-minutes``, so the suite runs in parts of under two hours). ``--report`` writes
the ``accuracy`` section of docs/benchmarks.md, ``docs/accuracy.json`` and the figures from what is done so far.

Setting (the same for every row unless the row says otherwise):

* data: ``monodiff9d synth`` train split 40 scenes x 5 frames (seed 100), held-out val split 8 x 5 (seed 101,
  other object instances); the val split is scored whole, with ground-truth masks;
* model and recipe: ``configs/compact.yaml`` (the compact network, the x0 diffusion preset, 600 steps of batch
  32, one LR triangle 1e-5..1e-3), trained by ``Trainer.fit()`` with the real DataLoader and augmentations;
  three training seeds per configuration (the seed of initialisation, batches and augmentation);
* depth, for training and test alike: ``sensor`` (the rendered depth: the RGB-D upper bound), ``simlvm`` (the
  sensor depth corrupted like a monocular estimate, :mod:`monodiff9d.perception.depth.simulated`, 10-20 cm
  object error) or ``trained`` (the release monocular depth network ``weights/depth_net.pt`` on the colour
  image: the paper's setting, an RGB-only pipeline); both precomputed once per frame with ``depth precompute``,
  as the paper precomputes DINOv2 depth;
* scoring: the project's one inference path (``MonoDiff9DPipeline.predict_objects``) and the NOCS evaluator, the
  corrected ``aabb`` 3D IoU as the main number and the published ``legacy`` one beside it.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, run_child, run_main, update_section
from monodiff9d.data.loaders import TestDataset, make_test_loader
from monodiff9d.data.nocs import nocs_frames
from monodiff9d.data.sources import DepthFile, GroundTruthMasks, SensorDepth
from monodiff9d.evaluation.metrics import evaluate
from monodiff9d.io import atomic_write_text
from monodiff9d.pipeline import MonoDiff9DPipeline, frame_results
from monodiff9d.training.interrupt import stop_on_signals
from monodiff9d.training.loop import Trainer
from monodiff9d.training.pose import PoseTrainConfig, PoseTraining

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
TRAIN = {"scenes": 40, "frames": 5, "seed": 100}
VAL = {"scenes": 8, "frames": 5, "seed": 101}
#: evaluator headline keys in the order of the paper's metrics, and their labels
METRICS = ("IoU50", "IoU75", "10cm", "10deg", "10deg10cm", "5deg5cm")
LABELS = dict(zip(METRICS, ("3D50", "3D75", "10cm", "10°", "10°10cm", "5°5cm"), strict=True))
#: depth name -> the data.depth value: the sensor, or the precomputed files' suffix
DEPTHS = {"sensor": "sensor", "simlvm": "simlvm_depth.npy", "trained": "trained_depth.npy"}

#: run name -> (model overrides, depth, extra PoseTrainConfig fields, what it tests)
RUNS: dict[str, tuple[dict, str, dict, str]] = {
    "diffusion-sensor": ({}, "sensor", {}, "the compact default, sensor depth (RGB-D upper bound)"),
    "diffusion-simlvm": ({}, "simlvm", {}, "simulated monocular depth"),
    "diffusion-trained": ({}, "trained", {}, "the synthetic-trained monocular depth network (RGB only)"),
    "regression-sensor": ({"diffusion": False}, "sensor", {}, "regression twin (Table 3 'w/o diffusion'), sensor"),
    "regression-simlvm": ({"diffusion": False}, "simlvm", {}, "regression twin, simulated monocular depth"),
    "regression-trained": ({"diffusion": False}, "trained", {}, "regression twin, trained monocular depth"),
    "no-fusion": ({"fusion": False}, "trained", {}, "Table 4 G_f off: no self/cross-attention fusion"),
    "no-timestep": ({"timestep_condition": False}, "trained", {}, "Table 4 T_s off: t is not a condition"),
    "mlp-blocks": ({"block_type": "mlp"}, "trained", {}, "Table 4 T_b: MLP blocks instead of transformer blocks"),
    "no-skip": ({"skip": "none"}, "trained", {}, "Table 4 S_c off: no U-Net skip connections"),
    "skip-residual": ({"skip": "residual"}, "trained", {}, "Table 4 S_c: skips added (residual), not concatenated"),
    "lite0-imagenet": (
        {"rgb_backbone": "efficientnet_lite0"},
        "trained",
        {"rgb_backbone_init": "imagenet"},
        "RGB backbone EfficientNet-Lite0 from ImageNet (instead of tiny_cnn from scratch)",
    ),
}
#: the runs whose weights are scored under every inference variant (and on the real frame)
SAMPLER_RUNS = ("diffusion-sensor", "diffusion-trained")
#: inference-time variants scored on the SAMPLER_RUNS' weights: name -> (diffusion overrides, steps, K)
VARIANTS: dict[str, tuple[dict, int | None, int | None]] = {
    "default": ({}, None, None),
    **{f"S={s}": ({}, s, None) for s in (1, 3, 5, 10)},
    "leading": ({"timestep_spacing": "leading"}, None, None),
    "trailing": ({"timestep_spacing": "trailing"}, None, None),
    "clip-off": ({"clip_sample": False}, None, None),
    "clip-on": ({"clip_sample": True}, None, None),
    "project-off": ({"project_rotation": False}, None, None),
    "project-on": ({"project_rotation": True}, None, None),
    "K=5": ({}, None, 5),
    "K=20": ({}, None, 20),
}


# ------------------------------------------------------------------------------------------------------------
# data


def cli(*args: str) -> None:
    """A ``monodiff9d`` command in a child process (rendering loads Mesa's LLVM, which clashes with triton here)."""
    run_child([sys.executable, "-m", "monodiff9d.cli.main", *args])


def prepare_data(root: Path) -> None:
    """Both splits and their monocular depth files (each step skipped when done)."""
    for split, spec in (("train", TRAIN), ("val", VAL)):
        if not (root / "CAMERA" / f"{split}_list.txt").is_file():
            sizes = ["--scenes", str(spec["scenes"]), "--frames", str(spec["frames"]), "--seed", str(spec["seed"])]
            cli("synth", "--out", str(root), "--split", split, *sizes, "--workers", "2", "--no-progress")
    estimators = {
        "simlvm": ["--estimator", "simulated-lvm"],
        "trained": ["--estimator", "synthetic-trained", "--option", f"checkpoint={REPO / 'weights' / 'depth_net.pt'}"],
    }
    for name, est in estimators.items():
        summary = ["--summary", str(root / f"{name}_precompute.json")]
        cli("depth", "precompute", str(root), *est, "--suffix", DEPTHS[name], "--no-progress", *summary)


def depth_source(name: str):
    return SensorDepth() if name == "sensor" else DepthFile(DEPTHS[name])


def val_loader(root: Path, depth: str, frames=None):
    frames = frames if frames is not None else nocs_frames(root, "synthetic", "val")
    return make_test_loader(TestDataset(frames, GroundTruthMasks(), depth_source(depth), seed=0), frames_per_batch=4)


# ------------------------------------------------------------------------------------------------------------
# training and scoring


def train_config(name: str, seed: int, work: Path, steps: int | None = None):
    model, depth, extra, _ = RUNS[name]
    sets = {
        **({"max_steps": steps, "optim.step_size": max(1, steps // 2), "ckpt_every": steps} if steps else {}),
        "out_dir": str(work / "runs" / f"{name}-s{seed}"),
        "seed": seed,
        "data.synthetic_root": str(work / "data"),
        "data.val_root": str(work / "data"),
        "data.depth": DEPTHS[depth],
        "val_every": None,
        "tensorboard": False,
        **{f"model.{k}": v for k, v in model.items()},
        **extra,
    }
    return PoseTrainConfig.load(REPO / "configs" / "compact.yaml", sets)


def config_key(cfg) -> dict:
    return json.loads(json.dumps(cfg.to_dict()))


def headline(results, variant: str) -> dict:
    head = evaluate(results, iou_variant=variant).headline()["mean"]
    return {m: float(head[m]) for m in METRICS}


def score(pipe: MonoDiff9DPipeline, loader, *, steps=None, hypotheses=None, seed: int = 0) -> dict:
    """APs (aabb and legacy) of the val split, per-object errors of each object's own prediction (GT masks:
    prediction j is object j) and, with K > 1 hypotheses, each object's reported spread."""
    gen = torch.Generator(device=pipe.device).manual_seed(seed)
    results, spreads = [], []
    for batch in loader:
        pred = pipe.predict_objects(batch.objects, gen, num_inference_steps=steps, num_hypotheses=hypotheses)
        results.extend(frame_results(batch, pred))
        if pred.spread is not None:
            spreads.append(pred.spread)
    res = evaluate(results, iou_variant="aabb")
    head = res.headline()["mean"]
    p = res.pairs
    own = p.pred == p.gt
    out = {
        "aabb": {m: float(head[m]) for m in METRICS},
        "legacy": headline(results, "legacy"),
        "median_deg": float(np.median(p.degrees[own])),
        "median_cm": float(np.median(p.cm[own])),
        "objects": int(own.sum()),
    }
    if spreads:
        # own pairs come in (image, pred) order, the order of the objects the pipeline saw
        spread = np.concatenate(spreads)
        if len(spread) == int(own.sum()):
            out["spread"] = {
                "rotation_deg": spread[:, 0].tolist(),
                "translation_m": spread[:, 1].tolist(),
                "error_deg": p.degrees[own].tolist(),
                "error_cm": p.cm[own].tolist(),
            }
    return out


def git_commit() -> str:
    r = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--short", "HEAD"], capture_output=True, text=True)
    return r.stdout.strip() or "unknown"


def run_one(name: str, seed: int, work: Path, steps: int | None) -> dict:
    """Train one configuration; a run a killed earlier part left half done continues from its last checkpoint
    (resume is exact: the trainer's interrupt tests check it bitwise)."""
    cfg = train_config(name, seed, work, steps)
    last = Path(cfg.out_dir) / "checkpoints" / "last.pt"
    resume = last if last.is_file() else None
    t0 = time.perf_counter()
    try:
        trainer = Trainer(PoseTraining(cfg), resume=resume)
    except (OSError, ValueError) as e:
        if resume is None:
            raise
        # the checkpoints are written atomically, so only an outside edit or a bad disk damages one
        raise SystemExit(f"accuracy.py: {e}; delete {last.parent} to train this run from the start") from e
    resumed_at = trainer.step
    # as `monodiff9d train` does: Ctrl-C (or SIGTERM) checkpoints the step it ends on and raises
    # TrainingInterrupted, so the next part resumes from that step, not from the last periodic checkpoint
    with stop_on_signals() as stop:
        trainer.fit(stop=stop)
    train_s = time.perf_counter() - t0
    weights = Path(cfg.out_dir) / "model.pt"
    # the last logged loss of the whole run (fit() returns only the steps of this part when resumed)
    rows = (Path(cfg.out_dir) / "train_log.csv").read_text().splitlines()[1:]
    losses = [float(r.split(",")[1]) for r in rows if r]
    return {
        "name": name,
        "seed": seed,
        "config": config_key(cfg),
        "weights": str(weights),
        "train_seconds": round(train_s, 1),
        "resumed_at_step": resumed_at,
        "git_commit": git_commit(),
        "final_loss": losses[-1] if losses else float("nan"),
        "variants": {},
    }


def score_variants(record: dict, work: Path) -> bool:
    """Fill in the missing inference variants of a finished run; True when something was added."""
    depth = RUNS[record["name"]][1]
    # the sampler's settings are studied on two runs' weights (the tables show no others); every run gets its default
    names = list(VARIANTS) if record["name"] in SAMPLER_RUNS else ["default"]
    missing = [v for v in names if v not in record["variants"]]
    if not missing:
        return False
    base = MonoDiff9DPipeline.from_pretrained(record["weights"], device="cpu")
    loader = val_loader(work / "data", depth)
    for v in missing:
        over, steps, k = VARIANTS[v]
        pipe = MonoDiff9DPipeline(base.model, base.diffusion.replace(**over)) if over else base
        record["variants"][v] = score(pipe, loader, steps=steps, hypotheses=k)
    if record["name"] in SAMPLER_RUNS:
        record["real"] = real_frame(base, record)
    return True


def real_frame(pipe: MonoDiff9DPipeline, record: dict) -> dict:
    """The one REAL275 test frame in ../shared/data/real275: NOCS Mask R-CNN masks (the published protocol), sensor
    depth and then the synthetic-trained depth network. Per GT object: the matched prediction's errors."""
    from monodiff9d.data.nocs import split_model_extents
    from monodiff9d.data.sources import MrcnnMasks
    from monodiff9d.perception import depth_source as registry_depth

    root = Path(os.environ.get("MONODIFF9D_SHARED", REPO.parent / "shared")) / "data" / "real275"
    frames = nocs_frames(root, "Real", "test", discover=True)
    extents = split_model_extents(root, "Real", "test", missing_ok=True)
    out = {}
    for depth_name, depth in (
        ("sensor", SensorDepth()),
        ("trained", registry_depth("synthetic-trained", checkpoint=str(REPO / "weights" / "depth_net.pt"))),
    ):
        ds = TestDataset(frames, MrcnnMasks(), depth, seed=0, model_extents=extents)
        loader = make_test_loader(ds, frames_per_batch=1)
        gen = torch.Generator().manual_seed(0)
        results = pipe.predict_frames(loader, gen)
        res = evaluate(results, iou_variant="aabb")
        p, r = res.pairs, results[0]
        objects = []
        for g, c in enumerate(r.gt_class_ids):
            sel = np.flatnonzero(p.gt == g)
            if len(sel) == 0:
                objects.append({"class_id": int(c), "detected": False})
                continue
            best = sel[np.argmax(p.iou[sel])]
            objects.append(
                {
                    "class_id": int(c),
                    "detected": True,
                    "iou": float(p.iou[best]),
                    "deg": float(p.degrees[best]),
                    "cm": float(p.cm[best]),
                }
            )
        out[depth_name] = objects
    return out


# ------------------------------------------------------------------------------------------------------------
# report


def read_record(path: Path) -> dict:
    """One run's result file; a damaged one stops the script with a line naming it (results are written
    atomically, so only an outside edit or a bad disk leaves one)."""
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise SystemExit(f"accuracy.py: {path}: not a readable result file ({e}); delete it to run it again") from e


def load_records(work: Path) -> list[dict]:
    return [read_record(p) for p in sorted((work / "results").glob("*.json"))]


def summarise(records: list[dict], name: str, variant: str = "default", key: str = "aabb") -> dict | None:
    vals = [r["variants"][variant] for r in records if r["name"] == name and variant in r.get("variants", {})]
    if not vals:
        return None
    out = {"seeds": len(vals)}
    for m in METRICS:
        xs = np.array([v[key][m] for v in vals]) * 100
        out[m] = (float(xs.mean()), float(xs.std(ddof=0)), float(xs.min()), float(xs.max()))
    return out


def cell(s: dict | None, m: str) -> str:
    if s is None:
        return "–"
    mean, std, _, _ = s[m]
    return f"{mean:.1f} ± {std:.1f}" if s["seeds"] > 1 else f"{mean:.1f}"


def table(records: list[dict], rows: list[tuple[str, str, str]], legacy: bool = True) -> str:
    head = " | ".join(LABELS[m] for m in METRICS)
    lines = [f"| row | seeds | {head} | legacy 3D50 / 3D75 |", f"|---|---|{'---|' * len(METRICS)}---|"]
    for label, name, variant in rows:
        s = summarise(records, name, variant)
        g = summarise(records, name, variant, "legacy")
        leg = f"{cell(g, 'IoU50')} / {cell(g, 'IoU75')}" if (legacy and g) else "–"
        lines.append(
            f"| {label} | {s['seeds'] if s else 0} | " + " | ".join(cell(s, m) for m in METRICS) + f" | {leg} |"
        )
    return "\n".join(lines)


def spread_stats(records: list[dict], name: str, variant: str) -> dict | None:
    from scipy.stats import spearmanr

    per_seed = []
    for r in records:
        v = r.get("variants", {}).get(variant)
        if r["name"] != name or not v or "spread" not in v:
            continue
        sp = v["spread"]
        rho_r = spearmanr(sp["rotation_deg"], sp["error_deg"]).statistic
        rho_t = spearmanr(sp["translation_m"], sp["error_cm"]).statistic
        per_seed.append((rho_r, rho_t, np.median(sp["rotation_deg"]), np.median(sp["translation_m"])))
    if not per_seed:
        return None
    a = np.array(per_seed)
    return {
        "rotation": (a[:, 0].mean(), a[:, 0].std()),
        "translation": (a[:, 1].mean(), a[:, 1].std()),
        "median_spread_deg": float(a[:, 2].mean()),
        "median_spread_mm": float(a[:, 3].mean() * 1000),
        "n": len(a),
    }


def plot(records: list[dict], path_s: Path, path_k: Path, path_cal: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter

    for path, xs, label, fmt in (
        (path_s, [1, 2, 3, 5, 10], "DDIM steps S", lambda x: "default" if x == 2 else f"S={x}"),
        (path_k, [1, 5, 20], "hypotheses K", lambda x: "default" if x == 1 else f"K={x}"),
    ):
        fig, ax = plt.subplots(figsize=(5, 3.4))
        for name in ("diffusion-sensor", "diffusion-trained"):
            pts = [(x, summarise(records, name, fmt(x))) for x in xs]
            pts = [(x, s["10deg10cm"]) for x, s in pts if s]
            if pts:
                ax.errorbar([p[0] for p in pts], [p[1][0] for p in pts], yerr=[p[1][1] for p in pts],
                            marker="o", capsize=3, label=name)  # fmt: skip
        ax.set_xscale("log")
        ax.set_xticks(xs, [str(x) for x in xs])
        ax.set_xlabel(label)
        ax.set_ylabel("10°10cm mAP (%)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(path, dpi=90)
        plt.close(fig)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for name, colour in (("diffusion-sensor", "C0"), ("diffusion-trained", "C1")):
        for ax, (sk, ek, unit) in zip(
            axes, (("rotation_deg", "error_deg", "°"), ("translation_m", "error_cm", "cm")), strict=True
        ):
            xs, ys = [], []
            for r in records:
                v = r.get("variants", {}).get("K=20")
                if r["name"] == name and v and "spread" in v:
                    xs += v["spread"][sk]
                    ys += v["spread"][ek]
            if not xs:
                continue
            xs, ys = np.array(xs), np.array(ys)
            edges = np.quantile(xs, np.linspace(0, 1, 9))
            idx = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, 7)
            mid = [np.median(xs[idx == b]) for b in range(8) if (idx == b).any()]
            med = [np.median(ys[idx == b]) for b in range(8) if (idx == b).any()]
            ax.scatter(xs * (100 if unit == "cm" else 1), ys, s=4, alpha=0.25, color=colour)
            ax.plot(np.array(mid) * (100 if unit == "cm" else 1), med, marker="o", color=colour, label=name)
            ax.set_xscale("log")
            ax.set_yscale("log")
            ax.xaxis.set_minor_formatter(NullFormatter())  # a narrow decade otherwise labels every minor tick
            ax.set_xlabel(f"reported spread ({'deg' if unit == '°' else 'cm, translation std'})")
            ax.set_ylabel(f"error ({unit})")
            ax.grid(alpha=0.3)
    axes[0].set_title("rotation: spread vs error (K = 20)")
    axes[1].set_title("translation: spread vs error (K = 20)")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path_cal, dpi=90)
    plt.close(fig)


def real_table(records: list[dict]) -> str:
    from monodiff9d.data.categories import category

    lines = ["| model (trained on) | test depth | per GT object: class IoU / rotation error / translation error |",
             "|---|---|---|"]  # fmt: skip
    for name in ("diffusion-sensor", "diffusion-trained"):
        for depth in ("sensor", "trained"):
            for r in records:
                if r["name"] != name or "real" not in r:
                    continue
                objs = r["real"][depth]
                cells = [
                    f"{category(o['class_id']).name} {o['iou']:.2f}/{o['deg']:.0f}°/{o['cm']:.1f}cm"
                    if o["detected"]
                    else f"{category(o['class_id']).name} not detected"
                    for o in objs
                ]
                lines.append(f"| {name} seed {r['seed']} | {depth} | " + "; ".join(cells) + " |")
    return "\n".join(lines)


def compare(records: list[dict], a: tuple[str, str], b: tuple[str, str], metric: str = "10deg10cm") -> str:
    """One claim checked on the data: run/variant ``a`` against ``b`` on ``metric``, with a verdict that counts
    the seeds. A difference counts only when both rows have 2+ seeds and it exceeds twice the combined seed
    std; with one seed the numbers are given as indicative only."""
    sa, sb = summarise(records, *a), summarise(records, *b)
    if sa is None or sb is None:
        return "not run yet"
    (ma, da, _, _), (mb, db, _, _) = sa[metric], sb[metric]
    n = min(sa["seeds"], sb["seeds"])
    nums = f"{ma:.1f} vs {mb:.1f} ({LABELS[metric]}, {n} seed{'s' if n > 1 else ''})"
    if n < 2:
        return f"{nums}: one seed, indicative only"
    margin = 2 * float(np.hypot(da, db))
    if ma - mb > margin:
        return f"{nums}: higher, beyond the seed spread (2σ = {margin:.1f})"
    if mb - ma > margin:
        return f"{nums}: LOWER, beyond the seed spread (2σ = {margin:.1f})"
    return f"{nums}: no difference beyond the seed spread (2σ = {margin:.1f})"


def claims(records: list[dict]) -> str:
    """The paper's claims, each as the comparison that tests it in this world (the verdicts are computed)."""
    d = "default"
    rows = [
        ("Table 3: with coarse depth, diffusion beats regression (25.7 vs 19.3 10°10cm on REAL275)",
         "diffusion vs regression, simulated monocular depth", ("diffusion-simlvm", d), ("regression-simlvm", d)),
        ("", "diffusion vs regression, trained monocular depth", ("diffusion-trained", d), ("regression-trained", d)),
        ("", "diffusion vs regression, sensor depth (not a paper claim: the RGB-D control)",
         ("diffusion-sensor", d), ("regression-sensor", d)),
        ("Table 4: the fusion G_f helps", "with vs without fusion", ("diffusion-trained", d), ("no-fusion", d)),
        ("Table 4: the timestep condition T_s helps", "with vs without", ("diffusion-trained", d), ("no-timestep", d)),
        ("Table 4: transformer blocks T_b beat MLP blocks", "transformer vs MLP",
         ("diffusion-trained", d), ("mlp-blocks", d)),
        ("Table 4: the skip connections S_c help", "concatenated skips vs none",
         ("diffusion-trained", d), ("no-skip", d)),
        ("", "concatenated vs added (residual) skips", ("diffusion-trained", d), ("skip-residual", d)),
        ("two DDIM steps suffice", "S=2 vs S=10, trained depth",
         ("diffusion-trained", d), ("diffusion-trained", "S=10")),
        ("", "S=2 vs S=1, trained depth", ("diffusion-trained", d), ("diffusion-trained", "S=1")),
        ("(ours) ImageNet Lite0 vs tiny_cnn from scratch", "Lite0 vs tiny_cnn, trained depth",
         ("lite0-imagenet", d), ("diffusion-trained", d)),
    ]  # fmt: skip
    lines = ["| paper's claim | comparison | result |", "|---|---|---|"]
    lines += [f"| {claim} | {what} | {compare(records, a, b)} |" for claim, what, a, b in rows]
    return "\n".join(lines)


def report(work: Path, args) -> str:
    records = load_records(work)
    plot(records, DOCS / "accuracy_steps.png", DOCS / "accuracy_hypotheses.png", DOCS / "accuracy_calibration.png")
    atomic_write_text(
        DOCS / "accuracy.json", json.dumps({"train": TRAIN, "val": VAL, "records": records}, separators=(",", ":"))
    )
    done = sorted({(r["name"], r["seed"]) for r in records})
    depth_rows = [
        (f"{kind}, {d} depth", f"{kind}-{d}", "default")
        for d in ("sensor", "simlvm", "trained")
        for kind in ("diffusion", "regression")
    ]
    sampler = [("S=1", "S=1"), ("S=2 (default)", "default"), ("S=3", "S=3"), ("S=5", "S=5"), ("S=10", "S=10"),
               ("leading spacing", "leading"), ("trailing spacing", "trailing"), ("x0 clip on", "clip-on"),
               ("x0 clip off", "clip-off"), ("SO(3) projection on", "project-on"),
               ("SO(3) projection off", "project-off"), ("K=1 (default)", "default"), ("K=5", "K=5"),
               ("K=20", "K=20")]  # fmt: skip
    sampler_rows = [(f"{lab} — {n.split('-')[1]} depth", n, v) for n in ("diffusion-sensor", "diffusion-trained")
                    for lab, v in sampler]  # fmt: skip
    ablation_rows = [(RUNS[n][3], n, "default") for n in
                     ("diffusion-trained", "no-fusion", "no-timestep", "mlp-blocks", "no-skip", "skip-residual",
                      "lite0-imagenet")]  # fmt: skip
    cal = []
    for name in ("diffusion-sensor", "diffusion-trained"):
        for v in ("K=5", "K=20"):
            s = spread_stats(records, name, v)
            if s:
                cal.append(
                    f"| {name} | {v} | {s['rotation'][0]:.2f} ± {s['rotation'][1]:.2f} | "
                    f"{s['translation'][0]:.2f} ± {s['translation'][1]:.2f} | "
                    f"{s['median_spread_deg']:.3f}° / {s['median_spread_mm']:.3f} mm | {s['n']} |"
                )
    # the suite's command (the one that trains and scores), not this --report call
    cmd = " ".join(["benchmarks/accuracy.py", *(a for a in sys.argv[1:] if a != "--report")])
    return f"""## Accuracy in the synthetic world (`benchmarks/accuracy.py`)

Machine: {machine()}. Command: `.venv/bin/python {cmd}` (rerun until `all runs done`; the same command with
`--report` rewrites this section from the finished runs). Runs finished: {len(done)} of {len(RUNS) * len(args.seeds)}.

**Synthetic scenes, not REAL275.** Train: {TRAIN["scenes"]} x {TRAIN["frames"]} generated frames (seed
{TRAIN["seed"]}); val: {VAL["scenes"]} x {VAL["frames"]} frames of other object instances (seed {VAL["seed"]}),
ground-truth masks. `configs/compact.yaml` (compact network, x0 preset, 600 steps) unless a row says otherwise;
mAP (%) as mean ± std over the training seeds (the `seeds` column); the corrected `aabb` IoU, the published
`legacy` IoU beside it. Depth is the same in training and test: `sensor` (rendered, the RGB-D upper bound),
`simlvm` (sensor depth corrupted like a monocular estimate), `trained` (the release monocular depth network on
the colour image: the paper's RGB-only setting).

### The paper's claims, checked (computed from the tables below)

{claims(records)}

### Depth, and diffusion against the regression twin (Table 3)

{table(records, depth_rows)}

### The sampler: DDIM steps, spacing, x0 clipping, SO(3) projection, hypotheses (same weights per depth)

{table(records, sampler_rows)}

![10°10cm against S](accuracy_steps.png) ![10°10cm against K](accuracy_hypotheses.png)

Does the spread of the K hypotheses predict the error? Spearman rank correlation of each object's reported
spread with its error (mean ± std over seeds):

| model | K | rotation spread vs error | translation std vs error | median spread (rotation / translation) | seeds |
|---|---|---|---|---|---|
{chr(10).join(cal)}

![spread against error](accuracy_calibration.png)

### Table 4 switches and the RGB backbone (trained monocular depth)

{table(records, ablation_rows)}

### One real frame (a sim-to-real check, not a REAL275 result)

The REAL275 test frame in `../shared/data/real275` (scene 4, frame 4), NOCS Mask R-CNN masks, scored per GT
object (the matched prediction of the highest IoU): models trained only on synthetic scenes.

{real_table(records)}
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("runs/bench_accuracy"))
    ap.add_argument("--runs", default=",".join(RUNS), help=f"comma-separated, of {list(RUNS)}")
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--budget-minutes", type=float, default=100.0, help="start no new training after this")
    ap.add_argument("--report", action="store_true", help="write the docs from the finished runs, then stop")
    ap.add_argument("--steps", type=int, default=None, help="training steps (default: the config's 600)")
    ap.add_argument("--tiny", action="store_true", help="2 x 2 train and 1 x 2 val frames: a smoke run of the script")
    args = ap.parse_args()
    if args.tiny:
        TRAIN.update(scenes=2, frames=2)
        VAL.update(scenes=1, frames=2)
    try:
        args.seeds = [int(s) for s in args.seeds.split(",")]
    except ValueError:
        ap.error(f"--seeds: expected comma-separated integers, got {args.seeds!r}")
    names = [n for n in args.runs.split(",") if n]
    unknown = sorted(set(names) - set(RUNS))
    if unknown:
        ap.error(f"--runs: unknown {unknown}; expected some of {list(RUNS)}")
    if not (math.isfinite(args.budget_minutes) and args.budget_minutes >= 0):
        ap.error(f"--budget-minutes {args.budget_minutes}: expected a finite number of minutes, 0 or more")
    if args.steps is not None and args.steps < 1:
        ap.error(f"--steps {args.steps}: expected at least 1 training step")
    work = args.work
    if args.report:
        # an empty (or mistyped) work folder would otherwise replace the docs' tables with empty ones
        if not any((work / "results").glob("*.json")):
            ap.error(f"--work {work}: no finished runs in {work / 'results'} (run the suite without --report first)")
        body = report(work, args)
        update_section("accuracy", body)
        print(body)
        return 0
    (work / "results").mkdir(parents=True, exist_ok=True)
    for name in names:  # every configuration is checked before hours of work start, not when its turn comes
        train_config(name, args.seeds[0], work, args.steps)
    prepare_data(work / "data")
    t_start = time.perf_counter()
    pending = 0
    for seed in args.seeds:  # seed-major: one seed of every row first, so a partial suite covers every row
        for name in names:
            path = work / "results" / f"{name}-s{seed}.json"
            record = read_record(path) if path.is_file() else None
            if record is not None and record["config"] != config_key(train_config(name, seed, work, args.steps)):
                print(f"== {name} seed {seed}: made with another configuration; training again", flush=True)
                record = None
            if record is None:
                if (time.perf_counter() - t_start) / 60 > args.budget_minutes:
                    pending += 1
                    continue
                print(f"== {name} seed {seed}: training", flush=True)
                record = run_one(name, seed, work, args.steps)
                atomic_write_text(path, json.dumps(record, indent=1))
                # the training checkpoints (130 MB each for compact) are not needed once model.pt is written
                shutil.rmtree(Path(record["weights"]).parent / "checkpoints", ignore_errors=True)
            if score_variants(record, work):
                atomic_write_text(path, json.dumps(record, indent=1))
                d = record["variants"]["default"]["aabb"]
                print(f"== {name} seed {seed}: 3D50 {100 * d['IoU50']:.1f}, 10°10cm {100 * d['10deg10cm']:.1f}")
    if pending:
        print(f"budget reached: {pending} runs left; run the same command again", flush=True)
        return 0
    print("all runs done", flush=True)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(run_main(main, "accuracy.py", "finished runs and checkpoints are kept: the same command resumes"))
