"""The synthetic-trained segmenter: mask AP50 / recall50 on a held-out synthetic split and on the real frame.

Run: ``.venv/bin/python benchmarks/segmenter_trained.py [--config configs/segmenter.yaml] [--checkpoint CKPT]``;
writes the ``segmenter_trained`` section of docs/benchmarks.md.

1. Data: the training split named by the config (``data_root``/``split``, the release set) and the held-out split
   ``--heldout-root`` (``data/heldout``, generator seed 900, which no training or validation uses; shared with
   benchmarks/depth_trained.py) are generated with ``monodiff9d synth`` in a child process when missing (sizes and
   seeds below; the renderer's Mesa LLVM must not share a process with torchvision.ops).
2. Training: ``Trainer(SegmenterTraining(cfg)).fit()`` with the config (resumed from ``out_dir/checkpoints/last.pt``
   when present), unless ``--checkpoint`` names a model to score instead.
3. Scores (:mod:`monodiff9d.perception.segment.evaluate`, class-aware, masks at IoU 0.5): mask AP50 over
   every detection above 0.05, recall50 over the detections with score >= 0.5 (the segmenter's
   default operating point), on every frame of the held-out split and on the one REAL275 frame in
   ``--real-root`` (one real frame, sim-to-real), where the NOCS Mask R-CNN's published detections
   of that frame are scored the same way for reference; the picture of its detections (score >= 0.5) goes to
   ``docs/segmenter_real.png``.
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
from _docs import machine, median_time, update_section
from monodiff9d.data.nocs import nocs_frames, read_mrcnn, results_path, split_model_extents
from monodiff9d.drawing import draw_masks, save_png
from monodiff9d.perception import Instance
from monodiff9d.perception.segment.evaluate import MaskEvaluation, evaluate_masks, ground_truth_instances, mask_iou
from monodiff9d.perception.segment.trained import SyntheticTrainedSegmenter
from monodiff9d.training.loop import Trainer
from monodiff9d.training.segmenter import SegmenterTrainConfig, SegmenterTraining

REPO = Path(__file__).resolve().parents[1]
CATEGORY_ORDER = ("bottle", "bowl", "camera", "can", "laptop", "mug")


def _override(text: str) -> tuple[str, object]:
    import yaml

    key, _, value = text.partition("=")
    return key.strip(), yaml.safe_load(value)


def split_seed(root: Path, split: str) -> int | None:
    path = root / "dataset.json"
    if not path.is_file():
        return None
    meta = json.loads(path.read_text())
    return meta.get("splits", {}).get(split, {}).get("params", {}).get("seed")


def ensure_split(root: Path, split: str, scenes: int, frames: int, seed: int, workers: int) -> None:
    """Generate ``split`` under ``root`` with ``monodiff9d synth`` (a child process) unless it is listed."""
    if (root / "CAMERA" / f"{split}_list.txt").is_file() and split_seed(root, split) is not None:
        return
    cmd = [sys.executable, "-m", "monodiff9d.cli.main", "synth", "--out", str(root), "--scenes", str(scenes)]
    cmd += ["--frames", str(frames), "--split", split, "--seed", str(seed), "--workers", str(workers), "--no-progress"]
    print("generating:", " ".join(cmd[2:]), flush=True)
    subprocess.run(cmd, check=True)


def score_frames(seg: SyntheticTrainedSegmenter, frames, extents) -> tuple[MaskEvaluation, list]:
    """The scores on ``frames`` and the (predictions, ground truth) of each frame."""
    preds, gts = [], []
    for ref in frames:
        preds.append(seg(ref.read_color()))
        gts.append(ground_truth_instances(ref, extents))
    return evaluate_masks(preds, gts, recall_score_threshold=0.5), list(zip(preds, gts, strict=True))


def pct(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{100 * v:.1f}"


def per_class_rows(result: MaskEvaluation) -> list[str]:
    rows = []
    for name in CATEGORY_ORDER:
        c = result.per_class.get(name)
        if c is None:
            continue
        rows.append(f"| {name} | {c['gt']} | {c['predictions']} | {pct(c['ap50'])} | {pct(c['recall50'])} |")
    return rows


def detections_table(preds: list[Instance], gts: list[Instance]) -> list[str]:
    """Each detection with score >= 0.05: class, score, best mask IoU with a true object of its class."""
    rows = []
    for p in preds:
        same = [g.mask for g in gts if g.category == p.category]
        iou = float(mask_iou(p.mask[None], np.stack(same)).max()) if same else 0.0
        name = CATEGORY_ORDER[p.category - 1]
        rows.append(f"| {name} | {p.score:.2f} | {iou:.2f} |")
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(REPO / "configs" / "segmenter.yaml"))
    ap.add_argument("--set", dest="overrides", type=_override, action="append", default=[], metavar="KEY=VALUE")
    ap.add_argument("--checkpoint", help="score this segmenter checkpoint instead of training")
    ap.add_argument("--train-scenes", type=int, default=1000)
    ap.add_argument("--train-frames", type=int, default=4)
    ap.add_argument("--train-seed", type=int, default=100)
    ap.add_argument("--heldout-root", default=str(REPO / "data" / "heldout"))
    ap.add_argument("--heldout-scenes", type=int, default=20)
    ap.add_argument("--heldout-frames", type=int, default=4)
    ap.add_argument("--heldout-seed", type=int, default=900)
    ap.add_argument("--workers", type=int, default=os.cpu_count() or 1, help="generator processes")
    ap.add_argument("--real-root", default=str(REPO.parent / "shared" / "data" / "real275"))
    ap.add_argument("--threads", type=int, default=1, help="torch threads for the scoring (default 1)")
    ap.add_argument("--no-docs", action="store_true", help="print the section, do not write docs/benchmarks.md")
    args = ap.parse_args()

    cfg = SegmenterTrainConfig.load(args.config, dict(args.overrides)).resolved()
    root = Path(cfg.data_root)
    ensure_split(root, cfg.split, args.train_scenes, args.train_frames, args.train_seed, args.workers)
    val_root, val_split = Path(args.heldout_root), "val"
    ensure_split(val_root, val_split, args.heldout_scenes, args.heldout_frames, args.heldout_seed, args.workers)
    train_seed, val_seed = split_seed(root, cfg.split), split_seed(val_root, val_split)
    if train_seed == val_seed:
        raise SystemExit(f"the held-out split {val_root} has the training split's generator seed ({val_seed})")

    train_s = None
    if args.checkpoint is None:
        last = Path(cfg.out_dir) / "checkpoints" / "last.pt"
        trainer = Trainer(SegmenterTraining(cfg), resume=last if last.is_file() else None)
        start = trainer.step
        t0 = time.perf_counter()
        trainer.fit()
        train_s = time.perf_counter() - t0
        trained_steps = trainer.step - start
        ckpt = Path(cfg.out_dir) / "segmenter.pt"
        del trainer
    else:
        ckpt = Path(args.checkpoint)
        trained_steps = 0
    # the run's own log: next to segmenter.pt, or above checkpoints/last.pt
    logs = [p / "train_log.csv" for p in (ckpt.parent, ckpt.parent.parent) if (p / "train_log.csv").is_file()]
    step_s = None
    if logs:
        import csv

        # the harness logs samples/s over each stretch of log_every steps: a step is batch_size / that
        batch = SegmenterTrainConfig.load(args.config, dict(args.overrides)).batch_size
        rows = list(csv.DictReader(logs[0].open()))[1:]
        secs = [batch / float(r["samples_per_s"]) for r in rows if float(r["samples_per_s"]) > 0]
        step_s = float(np.median(secs)) if secs else None

    torch.set_num_threads(args.threads)
    seg = SyntheticTrainedSegmenter(ckpt, score_threshold=0.05, device="cpu")
    meta = seg.metadata
    held = nocs_frames(val_root, "synthetic", val_split)
    held_ext = split_model_extents(val_root, "synthetic", val_split, missing_ok=True)
    held_res, _ = score_frames(seg, held, held_ext)
    infer_s = median_time(lambda: seg(held[0].read_color()), 5)

    real_lines: list[str] = []
    real_root = Path(args.real_root)
    if real_root.is_dir():
        real = nocs_frames(real_root, "Real", "test", discover=True)
        real_ext = split_model_extents(real_root, "Real", "test", missing_ok=True)
        real_res, pairs = score_frames(seg, real, real_ext)
        ref_preds = []
        for ref in real:
            path = results_path(real_root / "mrcnn_results" / "real_test", ref)
            if path.is_file():
                d = read_mrcnn(path)
                dets = zip(d.class_ids, d.scores, d.masks, strict=True)
                ref_preds.append([Instance(int(c), float(s), m) for c, s, m in dets])
        real_lines += [
            f"**The real REAL275 frame** (`{real[0].key}`, {real_res.gt} labelled objects; one real frame, "
            "sim-to-real: the segmenter has seen no real image):",
            "",
            "| segmenter | detections >= 0.05 | mask AP50 | recall50 (score >= 0.5) |",
            "|---|---|---|---|",
            f"| synthetic-trained | {real_res.predictions} | {pct(real_res.ap50)} | {pct(real_res.recall50)} |",
        ]
        if len(ref_preds) == len(real):
            nocs = evaluate_masks(ref_preds, [g for _, g in pairs], recall_score_threshold=0.5)
            real_lines.append(
                f"| NOCS Mask R-CNN (published detections, trained on CAMERA + REAL) | {nocs.predictions} | "
                f"{pct(nocs.ap50)} | {pct(nocs.recall50)} |"
            )
        picture = REPO / "docs" / "segmenter_real.png"
        preds = sorted((p for p in pairs[0][0] if p.score >= 0.5), key=lambda p: p.score)
        if not args.no_docs:
            rgb = real[0].read_color()
            masks = np.stack([p.mask for p in preds]) if preds else np.zeros((0, *rgb.shape[:2]), bool)
            save_png(picture, draw_masks(rgb, masks, [p.category for p in preds], scores=[p.score for p in preds]))
        real_lines += ["", f"![its detections with score >= 0.5](segmenter_real.png) ({len(preds)} detections)"]
        real_lines += ["", "Its detections on that frame (best mask IoU with a true object of the same class):", ""]
        real_lines += ["| class | score | IoU |", "|---|---|---|", *detections_table(*pairs[0])[:20]]
    else:
        real_lines.append(f"(no REAL275 frame: {real_root} not found)")

    prov = meta["provenance"]
    net = meta["config"]
    if prov.get("data_root"):  # the generator seed of the data the checkpoint was trained on
        train_seed = split_seed(Path(prov["data_root"]), prov.get("split", cfg.split))
    trained = (
        f"trained here: {trained_steps} steps in {train_s / 60:.1f} min"
        if train_s is not None and trained_steps
        else f"checkpoint `{ckpt}` (step {meta['step']})"
    )
    body = [
        "## Synthetic-trained segmenter (`benchmarks/segmenter_trained.py`)",
        "",
        f"Machine: {machine()}, {torch.get_num_threads()} torch thread(s) for scoring. Command: "
        f"`.venv/bin/python benchmarks/{Path(__file__).name} {' '.join(sys.argv[1:])}`.",
        "",
        f"Model: torchvision Mask R-CNN, EfficientNet-Lite0 (ImageNet) + FPN ({net['fpn_channels']} channels, "
        f"stages {net['feature_stages']}), input {net['max_size']}x{net['min_size']} for 640x480; "
        f"{meta['step']} steps of batch {prov.get('batch_size')} on {prov.get('frames')} generated frames "
        f"(`{prov.get('data_root')}`, split {prov.get('split')}, generator seed {train_seed}), "
        f"seed {prov.get('seed')}, "
        f"code {prov.get('git_commit')}; {trained}"
        + (f", median {step_s:.2f} s a step (train_log.csv)." if step_s else "."),
        f"Inference: {infer_s:.2f} s per 640x480 frame (median of 5, CPU).",
        "",
        f"**Held-out synthetic split** (`{val_root.name}`, generator seed {val_seed}: other scenes, other "
        f"object instances; {held_res.images} frames, {held_res.gt} visible objects): mask AP50 "
        f"**{pct(held_res.ap50)}**, recall50 **{pct(held_res.recall50)}** (score >= 0.5), "
        f"{held_res.predictions} detections >= 0.05.",
        "",
        "| class | objects | detections | mask AP50 | recall50 |",
        "|---|---|---|---|---|",
        *per_class_rows(held_res),
        "",
        *real_lines,
        "",
        "AP50: COCO-style 101-point AP at mask IoU 0.5 per class, averaged over the classes present; "
        "recall50: the share of objects matched (IoU >= 0.5, same class) by a detection with score >= 0.5.",
    ]
    text = "\n".join(body)
    print(text)
    if not args.no_docs:
        update_section("segmenter_trained", text)


if __name__ == "__main__":
    main()
