"""``monodiff9d evaluate --data ROOT --split real_test [--checkpoint C] --out DIR``: a pose model (the release one by
default) on a test split.

The frames go through :class:`monodiff9d.pipeline.MonoDiff9DPipeline` (the code training validation and ``predict``
run) with the chosen mask and depth sources; the NOCS results pickles, the evaluator's report (the chosen IoU and the
published ``legacy`` one beside it), a table laid out like the paper's Table 1, AP curves and a gallery of drawn
predictions are written to ``--out``.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from monodiff9d.cli._help import command_help, key_value
from monodiff9d.constants import IOU_VARIANTS
from monodiff9d.release import release_weight, with_release_checkpoint

#: split name -> (dataset, split) of the NOCS layout; ``wild6d_<category>`` is handled apart.
NOCS_SPLITS = {
    "real_test": ("Real", "test"),
    "real_train": ("Real", "train"),
    "camera_val": ("CAMERA", "val"),
    "camera_train": ("CAMERA", "train"),
    "synthetic_val": ("synthetic", "val"),
    "synthetic_train": ("synthetic", "train"),
}
#: The columns of the paper's Table 1 (mAP over the six classes): keys of evaluation.metrics.HEADLINE.
TABLE1 = ("IoU25", "IoU50", "IoU75", "5deg2cm", "5deg5cm", "10deg2cm", "10deg5cm", "10deg10cm")


def _split(text: str) -> str:
    if text in NOCS_SPLITS or text.startswith("wild6d_"):
        return text
    raise argparse.ArgumentTypeError(f"expected one of {sorted(NOCS_SPLITS)} or wild6d_<category>, got {text!r}")


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate",
        help="evaluate a pose model on a test split (NOCS protocol) with a report and a gallery",
        **command_help(
            "Run a pose model on the frames of a test split through the inference pipeline, with the chosen masks and "
            "depth, write the NOCS results pickles, evaluate them (the chosen 3D IoU and the published legacy one), "
            "and write report.md (the paper's Table 1 layout, per-class tables, AP curves) and a gallery.",
            "monodiff9d evaluate --data data/synth --split synthetic_val --checkpoint runs/compact/model.pt "
            "--out eval_synth",
            "monodiff9d evaluate --data $MONODIFF9D_DATA --split real_test --checkpoint paper.pt --masks mrcnn "
            "--depth dinov2_large_depth.npy --iou legacy --out eval_real275",
        ),
    )
    p.add_argument("--data", required=True, metavar="ROOT", help="dataset root (NOCS layout, or the Wild6D root)")
    p.add_argument("--split", required=True, type=_split, metavar="SPLIT", help=f"{', '.join(NOCS_SPLITS)}, wild6d_<c>")
    p.add_argument(
        "--checkpoint",
        metavar="C",
        help="pose model: train's model.pt or a checkpoint (default: the release pose model, weights/pose_model.pt)",
    )
    p.add_argument(
        "--depth",
        default="sensor",
        metavar="NAME",
        help="'sensor' (default), a precomputed file suffix (dinov2_depth.npy), or a depth backend "
        "(synthetic-trained, dinov2-dpt, simulated-lvm, ...)",
    )
    p.add_argument("--depth-option", type=key_value, action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--masks",
        default="auto",
        metavar="NAME",
        help="auto (default: NOCS Mask R-CNN for real_test and camera_val, ground truth otherwise), gt, mrcnn, "
        "segmentation (with --masks-dir), or a mask backend (synthetic-trained, maskrcnn, mask-files, ...)",
    )
    p.add_argument("--masks-dir", metavar="D", help="folder of segmentation results pickles (--masks segmentation)")
    p.add_argument("--masks-option", type=key_value, action="append", default=[], metavar="KEY=VALUE")
    p.add_argument(
        "--iou", choices=IOU_VARIANTS, default="aabb", help="3D IoU variant (default aabb; legacy beside it)"
    )
    p.add_argument(
        "--frames", type=int, default=None, metavar="N", help="a spread-out subset of N frames (default all)"
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sampling noise, point draws and frame subset")
    p.add_argument("--steps", type=int, default=None, help="DDIM steps (default: the model's, 2 in the paper)")
    p.add_argument("--hypotheses", type=int, default=None, help="pose samples per object, aggregated (default 1)")
    p.add_argument("--gallery", type=int, default=8, metavar="N", help="frames drawn into the gallery (default 8)")
    p.add_argument("--workers", type=int, default=0, help="DataLoader worker processes (default 0)")
    p.add_argument("--device", default=None, help="cpu, cuda, ... (default: CUDA when available)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (new or empty, or --force)")
    p.add_argument("--force", action="store_true", help="replace an earlier evaluate output in --out")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(run=run)


def split_frames(root: str, split: str):
    """``(frames, model_extents or None, dataset, split)`` of a split name."""
    if split.startswith("wild6d_"):
        from monodiff9d.data.wild6d import wild6d_frames

        category = split.removeprefix("wild6d_")
        return wild6d_frames(root, category), None, "Wild6D", category
    from monodiff9d.data.nocs import NocsRoot, split_model_extents

    dataset, sub = NOCS_SPLITS[split]
    data = NocsRoot.resolve(root)  # once, for the frames and the model extents
    # The official layout lists the frames (<dataset>/<split>_list.txt, as SPD writes it); without a list the
    # frames on disk are taken, in sorted order.
    frames = data.frames(dataset, sub, discover=True)
    return frames, split_model_extents(data, dataset, sub, missing_ok=True), dataset, sub


def table1(results: dict) -> str:
    """A markdown table laid out like the paper's Table 1: one row per IoU variant, mAP x 100."""
    from monodiff9d.evaluation.metrics import HEADLINE_LABELS

    lines = ["| 3D IoU | " + " | ".join(HEADLINE_LABELS[k] for k in TABLE1) + " |", "|:---|" + "---:|" * len(TABLE1)]
    for variant, res in results.items():
        mean = res.headline()["mean"]
        missing = [k for k in TABLE1 if k not in mean]
        if missing:
            raise KeyError(f"evaluation result has no {missing}; expected the paper's metrics")
        cells = [f"{100 * mean[k]:.1f}" if mean[k] == mean[k] else "–" for k in TABLE1]
        lines.append(f"| {variant} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def drawn_from_result(res):
    """Drawing records of an ImageResult's predictions (R = RT / scale, size = scales * scale)."""
    import numpy as np

    from monodiff9d.drawing import DrawnObject

    out = []
    for c, RT, sc, score in zip(res.pred_class_ids, res.pred_RTs, res.pred_scales, res.pred_scores, strict=True):
        scale = float(np.cbrt(np.linalg.det(RT[:3, :3])))
        if not np.isfinite(scale) or scale <= 0:
            continue
        out.append(DrawnObject(int(c), RT[:3, :3] / scale, RT[:3, 3], np.abs(sc) * scale, score=float(score)))
    return out


def _check_arguments(args: argparse.Namespace) -> None:
    """Refuse, before anything is loaded: ``--steps`` or ``--frames`` < 1, ``--hypotheses`` outside
    [1, MAX_HYPOTHESES], ``--seed`` outside [0, 2**64 - 1] (the pipeline's own checks, the option named), negative
    ``--gallery`` or ``--workers``, an unknown ``--device``. ``--steps`` is bounded by the model's diffusion,
    checked once it is loaded (:meth:`MonoDiff9DPipeline.check_sampling`)."""
    from monodiff9d.config_check import checked_int
    from monodiff9d.diffusion.config import check_num_hypotheses
    from monodiff9d.pipeline import check_seed

    for flag, v in (("--steps", args.steps), ("--frames", args.frames)):
        if v is not None:
            checked_int(flag, v, 1)
    if args.hypotheses is not None:
        check_num_hypotheses(args.hypotheses, "--hypotheses")
    check_seed(args.seed, "--seed")
    if args.gallery < 0 or args.workers < 0:
        raise ValueError("--gallery and --workers: expected non-negative integers")
    from monodiff9d.devices import resolve_device

    resolve_device(args.device, "--device")  # before a model is built or the output claimed


def _chosen_frames(args: argparse.Namespace):
    """``(frames, model_extents or None, dataset, split)`` of ``--split``, the frames cut to ``--frames`` (a
    spread-out subset drawn with ``--seed``)."""
    from monodiff9d.data.subsets import spread_subset

    frames, extents, dataset, sub = split_frames(args.data, args.split)
    if not frames:
        raise ValueError(f"--split {args.split}: no frames under {args.data}")
    frames = [frames[i] for i in spread_subset(len(frames), args.frames, args.seed)]
    return frames, extents, dataset, sub


def _test_sources(args: argparse.Namespace, extents, dataset: str, sub: str):
    """``(masks, depth, masks kind)``: the ``--masks`` and ``--depth`` sources of the test frames, checked."""
    from monodiff9d.perception.selection import depth_for_frames, masks_for_frames, resolve_masks

    # The same source choices as training validation (data.depth / data.val_masks), so the names mean the same.
    masks_kind = resolve_masks(args.masks, dataset, sub)
    masks = masks_for_frames(
        args.masks,
        with_release_checkpoint("segmenter", args.masks, args.masks_option),
        dataset=dataset,
        split=sub,
        masks_dir=args.masks_dir,
        model_extents=extents,
        keys=("--masks", "--masks-option", "--masks-dir"),
    )
    depth_options = with_release_checkpoint("depth", args.depth, args.depth_option)
    depth = depth_for_frames(args.depth, depth_options, keys=("--depth", "--depth-option"))
    return masks, depth, masks_kind


def _test_loader(args: argparse.Namespace, frames: list, extents, masks, depth, sample):
    """The test frames, cut as the pipeline's ``sample`` says (the model's crop size), 4 frames a batch."""
    from monodiff9d.data.loaders import TestDataset, make_test_loader

    ds = TestDataset(frames, masks, depth, sample=sample, seed=args.seed, model_extents=extents)
    return make_test_loader(ds, frames_per_batch=4, num_workers=args.workers)


def _predict(args: argparse.Namespace, pipe, loader, n_frames: int) -> tuple[list, float]:
    """``(one ImageResult per frame, seconds)``: the pipeline over ``loader``, seeded by ``--seed``, with a
    progress bar unless ``--no-progress``."""
    import torch

    gen = torch.Generator(device=pipe.device).manual_seed(args.seed)
    bar = None
    if not args.no_progress:
        from tqdm import tqdm

        bar = tqdm(total=n_frames, unit="frame", desc="predict")

    def batches():
        for b in loader:
            yield b
            if bar is not None:
                bar.update(len(b.frames))

    t0 = time.perf_counter()
    try:
        results = pipe.predict_frames(batches(), gen, num_inference_steps=args.steps, num_hypotheses=args.hypotheses)
    finally:
        if bar is not None:
            bar.close()
    return results, time.perf_counter() - t0


def _settings(args: argparse.Namespace, pipe, n_frames: int, results: list, masks_kind: str, seconds: float) -> dict:
    """``settings.json``: the run's arguments, the sampler's steps and hypotheses, what was predicted, how fast."""
    return {
        "data": str(args.data),
        "split": args.split,
        "frames": n_frames,
        "checkpoint": str(args.checkpoint),
        "provenance_steps": pipe.provenance.get("steps"),
        "depth": args.depth,
        "depth_options": with_release_checkpoint("depth", args.depth, args.depth_option),
        "masks": masks_kind,
        "masks_options": with_release_checkpoint("segmenter", args.masks, args.masks_option),
        "iou": args.iou,
        "seed": args.seed,
        "steps": args.steps or pipe.diffusion.sampling_steps,
        "hypotheses": args.hypotheses or pipe.diffusion.num_hypotheses,
        "predictions": sum(r.num_pred for r in results),
        "frames_without_predictions": sum(1 for r in results if r.num_pred == 0),
        "degenerate_predictions_scored_as_misses": sum(int(r.extra.get("dropped_predictions", 0)) for r in results),
        "predict_seconds": round(seconds, 2),
    }


def _report_intro(args: argparse.Namespace, dataset: str, sub: str, settings: dict, seconds: float) -> str:
    """The report's first paragraph: the frames, the sources, the sampler, and what was predicted how fast."""
    dropped = settings["degenerate_predictions_scored_as_misses"]
    return (
        f"{settings['frames']} frames of `{args.data}` ({dataset}/{sub}), masks **{settings['masks']}**, "
        f"depth **{args.depth}**, {settings['steps']} DDIM step(s), {settings['hypotheses']} hypothesis(es), "
        f"seed {args.seed}; {settings['predictions']} predictions in {seconds:.1f} s"
        + (f"; {dropped} degenerate predictions (singular rotation or zero size) scored as misses." if dropped else ".")
    )


def _report(args: argparse.Namespace, intro: str, evals: dict, n_results: int, gallery_names: list[str]) -> str:
    """``report.md``: the Table-1 layout, the per-class table of ``--iou``, the AP curves and the gallery."""
    from monodiff9d.evaluation.report import markdown_table

    lines = [
        f"# Evaluation: `{args.checkpoint}` on {args.split}",
        "",
        intro,
        "",
        "## mAP (× 100), laid out like the paper's Table 1",
        "",
        table1(evals),
        "`aabb`/`obb`: corrected 3D IoU; `legacy`: the published evaluator, axis bug included (what published "
        "tables report). See the README's evaluation section.",
        "",
        f"## Per class ({args.iou})",
        "",
        markdown_table(evals[args.iou]),
        "## AP curves",
        "",
        "![AP curves](ap_curves.png)",
        "",
        "## Gallery (predicted boxes)",
        "",
        *[f"![{g}](gallery/{g})" for g in gallery_names],
        "",
        f"Results pickles: `results/` ({n_results} files); all APs: `metrics.json`"
        + ("; the legacy IoU report: `iou_legacy/`." if "legacy" in evals and args.iou != "legacy" else "."),
        "",
    ]
    return "\n".join(lines)


def _write_outputs(
    args: argparse.Namespace,
    frames: list,
    results: list,
    evals: dict,
    gallery: list[tuple[int, str]],
    settings: dict,
    report: str,
) -> None:
    """Fill ``--out``: ``results/``, the evaluator's report of ``--iou`` (of another variant in ``iou_<v>/``), the
    gallery (``(frame index, file name)`` pairs drawn), ``settings.json`` and ``report.md``."""
    from monodiff9d.drawing import draw_poses, save_png
    from monodiff9d.evaluation.report import write_report
    from monodiff9d.evaluation.results import save_results_dir
    from monodiff9d.io import atomic_write_text
    from monodiff9d.outputs import staged_output_dir

    # The folder holds exactly this run's files: filled beside --out, then put in its place.
    with staged_output_dir(args.out, force=args.force, command="evaluate", inputs=_inputs(args)) as out:
        save_results_dir(out / "results", results)
        for v, res in evals.items():
            write_report(res, out if v == args.iou else out / f"iou_{v}")
        (out / "gallery").mkdir()
        for i, name in gallery:
            ref = frames[i]
            image = draw_poses(ref.read_color(), drawn_from_result(results[i]), ref.read_intrinsics())
            save_png(out / "gallery" / name, image)
        atomic_write_text(out / "settings.json", json.dumps(settings, indent=1))
        atomic_write_text(out / "report.md", report)


def _inputs(args: argparse.Namespace) -> list:
    """What the run reads (the data root, the checkpoint, --masks-dir, options naming a file): --force never replaces
    a folder that holds one of them."""
    from monodiff9d.outputs import paths_named

    return paths_named(vars(args), exclude=("out",))


def run(args: argparse.Namespace) -> int:
    """Run ``evaluate``: pose the split's frames, score them under ``--iou`` (and ``legacy``), write ``--out``."""
    from monodiff9d.data.subsets import spread_subset
    from monodiff9d.evaluation.metrics import evaluate
    from monodiff9d.evaluation.report import markdown_table
    from monodiff9d.outputs import check_output_dir
    from monodiff9d.pipeline import MonoDiff9DPipeline

    _check_arguments(args)
    if args.checkpoint is None:
        args.checkpoint = str(release_weight("pose"))  # missing: an error naming make weights, before any output
    # refuse before the predictions, not after
    check_output_dir(args.out, force=args.force, command="evaluate", inputs=_inputs(args))
    frames, extents, dataset, sub = _chosen_frames(args)
    masks, depth, masks_kind = _test_sources(args, extents, dataset, sub)
    pipe = MonoDiff9DPipeline.from_pretrained(args.checkpoint, device=args.device)
    pipe.check_sampling(args.steps, args.hypotheses, names=("--steps", "--hypotheses"))  # the model's bound on S
    loader = _test_loader(args, frames, extents, masks, depth, pipe.sample)
    results, seconds = _predict(args, pipe, loader, len(frames))
    variants = [args.iou] + (["legacy"] if args.iou != "legacy" else [])
    evals = {v: evaluate(results, iou_variant=v) for v in variants}
    gallery = [int(i) for i in spread_subset(len(frames), min(args.gallery, len(frames)), args.seed)]
    gallery_names = [f"{results[i].image_id or i}.png" for i in gallery]
    settings = _settings(args, pipe, len(frames), results, masks_kind, seconds)
    report = _report(args, _report_intro(args, dataset, sub, settings, seconds), evals, len(results), gallery_names)
    _write_outputs(args, frames, results, evals, list(zip(gallery, gallery_names, strict=True)), settings, report)
    print(table1(evals))
    print(markdown_table(evals[args.iou]))
    n_obj = settings["predictions"]
    print(f"{len(frames)} frames, {n_obj} predictions in {seconds:.1f} s; report: {Path(args.out) / 'report.md'}")
    return 0
