"""The mask noise of training (``data.train_masks: gt_noisy``) against a real segmenter's errors.

    python benchmarks/mask_noise.py [--draws 200] [--segmenter weights/segmenter.pt] [--no-write]

On the REAL275 frame beside the checkout (``../shared/data/real275``, ``Real/test/scene_4/0004``): every
ground-truth object's best mask (by IoU) among the NOCS Mask R-CNN results, and among the release synthetic
segmenter's instances with ``--segmenter``; then ``--draws`` draws of the default noise
(:func:`monodiff9d.data.augment.noisy_mask`) on each ground-truth mask. Per object: IoU, boundary F-score at 2 px,
mean boundary distance (px and in units of ``sqrt(area)``), over- and under-segmentation (fractions of the
object's area). The tables go into docs/benchmarks.md (``--no-write``: printed only).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from monodiff9d.data.augment import AugmentConfig, AugmentStreams, mask_error_stats, noisy_mask
from monodiff9d.data.categories import category
from monodiff9d.data.nocs import nocs_frames, read_mrcnn

sys.path.insert(0, str(Path(__file__).parent))
from _docs import run_main, update_section

REPO = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("MONODIFF9D_SHARED", REPO.parent / "shared"))
MIN_IOU = 0.5  # a segmenter's mask counts as the object's when their IoU is at least this


def best_matches(gt_masks: list[np.ndarray], masks: np.ndarray) -> list[tuple[int, dict[str, float]]]:
    """Each ground-truth mask's best-IoU mask of ``masks`` ``(N, H, W)``: ``(index or -1, stats)``."""
    out = []
    for g in gt_masks:
        stats = [mask_error_stats(p, g) for p in masks]
        j = int(np.argmax([s["iou"] for s in stats])) if stats else -1
        out.append((j, stats[j]) if j >= 0 else (-1, mask_error_stats(np.zeros_like(g), g)))
    return out


def noise_stats(gt_masks: list[np.ndarray], others: list[np.ndarray], draws: int, config: AugmentConfig):
    """Per object, the stats of ``draws`` noisy masks (fall-backs to the ground truth included)."""
    rows = []
    for k, (g, o) in enumerate(zip(gt_masks, others, strict=True)):
        stats = []
        for i in range(draws):
            rng = AugmentStreams.from_seed(np.random.SeedSequence(1000, spawn_key=(k, i))).mask
            stats.append(mask_error_stats(noisy_mask(g, rng, config, o).mask, g))
        rows.append(stats)
    return rows


def table(title: str, names: list[str], stats: list[dict[str, float] | None]) -> str:
    lines = [
        f"**{title}**",
        "",
        "| object | IoU | boundary F (2 px) | boundary distance px (/ size) | over | under |",
        "|---|---|---|---|---|---|",
    ]
    for n, s in zip(names, stats, strict=True):
        if s is None:
            lines.append(f"| {n} | missed | | | | |")
            continue
        d = s["boundary_distance"]
        lines.append(
            f"| {n} | {s['iou']:.3f} | {s['boundary_f']:.2f} | {d:.2f} ({d / s['size']:.3f}) | "
            f"{s['over']:.3f} | {s['under']:.3f} |"
        )
    return "\n".join(lines)


def quantiles(values: list[float]) -> str:
    q = np.quantile(values, [0.1, 0.5, 0.9])
    return f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=SHARED / "data" / "real275")
    ap.add_argument("--draws", type=int, default=200)
    ap.add_argument("--segmenter", type=Path, default=None, help="the release synthetic segmenter (segmenter.pt)")
    ap.add_argument("--no-write", action="store_true", help="print only; leave docs/benchmarks.md as it is")
    args = ap.parse_args()
    if args.draws < 1:
        ap.error(f"--draws {args.draws}: expected at least 1")
    if args.segmenter is not None and not args.segmenter.is_file():
        ap.error(f"--segmenter {args.segmenter}: no such file")
    if not (args.root / "mrcnn_results").is_dir():
        ap.error(f"--root {args.root}: no REAL275 frame with mrcnn_results there")

    ref = nocs_frames(args.root, "Real", "test", discover=True)[0]
    gt, imap = ref.read_ground_truth(), ref.read_instance_map()
    gt_masks = [imap == i for i in gt.instance_ids]
    others = [np.isin(imap, [j for j in gt.instance_ids if j != i]) for i in gt.instance_ids]
    names = [f"{k} {category(int(c)).name}" for k, c in enumerate(gt.class_ids)]
    det = read_mrcnn(args.root / "mrcnn_results" / "real_test" / f"results_test_{ref.scene}_{ref.frame}.pkl")
    parts = [f"Frame `Real/test/{ref.scene}/{ref.frame}`, {len(gt)} objects; size = sqrt(mask area)."]

    real = [s if s["iou"] >= MIN_IOU else None for _, s in best_matches(gt_masks, det.masks)]
    parts.append(table("NOCS Mask R-CNN", names, real))
    matched = [s for s in real if s is not None]
    summary = [f"NOCS Mask R-CNN: {len(matched)}/{len(gt)} matched, IoU {quantiles([s['iou'] for s in matched])}"]

    if args.segmenter is not None:
        from monodiff9d.perception import registry

        seg = registry.segmenter("synthetic-trained", checkpoint=str(args.segmenter))
        inst = seg(ref.read_color())
        masks = np.stack([i.mask for i in inst]) if inst else np.zeros((0, *imap.shape), bool)
        syn = [s if s["iou"] >= MIN_IOU else None for _, s in best_matches(gt_masks, masks)]
        parts.append(table("The release synthetic segmenter", names, syn))
        m = [s for s in syn if s is not None]
        summary.append(f"synthetic segmenter: {len(m)}/{len(gt)} matched, IoU {quantiles([s['iou'] for s in m])}")

    cfg = AugmentConfig(mask_noise=True)
    rows = noise_stats(gt_masks, others, args.draws, cfg)
    med = [{k: float(np.median([s[k] for s in r])) for k in r[0]} for r in rows]
    parts.append(table(f"The default mask noise, median of {args.draws} draws per object", names, med))
    ious = [s["iou"] for r in rows for s in r]
    summary.append(f"default noise: IoU {quantiles(ious)} over {len(ious)} draws (min {min(ious):.3f})")
    parts.append("IoU quantiles 10 / 50 / 90 %: " + "; ".join(summary) + ".")
    text = "\n\n".join(parts)
    print(text)
    if not args.no_write:
        run = f"`python benchmarks/mask_noise.py --draws {args.draws}" + (
            " --segmenter SEGMENTER.pt`" if args.segmenter else "`"
        )
        body = (
            "## Training mask noise against a real segmenter (`benchmarks/mask_noise.py`)\n\n"
            f"{run}: the masks of `data.train_masks: gt_noisy` (`AugmentConfig.mask_*` defaults) against the "
            "NOCS Mask R-CNN's (and the release synthetic segmenter's) on one real frame.\n\n" + text
        )
        update_section("mask_noise", body)
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main, "mask_noise"))
