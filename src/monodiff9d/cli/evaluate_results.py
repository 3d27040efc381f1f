"""``monodiff9d evaluate-results RESULTS_DIR --iou {legacy,aabb,obb} [--out REPORT_DIR [--force]] [--lenient]``."""

from __future__ import annotations

import argparse
import time

from monodiff9d.cli._help import command_help
from monodiff9d.constants import IOU_VARIANTS

IOU_HELP = (
    "3D IoU variant: 'legacy' reproduces the published evaluator bit for bit, axis bug included "
    "(use it to compare with published tables); 'aabb' is the corrected axis-aligned IoU; "
    "'obb' is the exact oriented-box IoU. Default: aabb."
)


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "evaluate-results",
        help="evaluate a folder of NOCS results_*.pkl files",
        **command_help(
            "Evaluate per-image NOCS results pickles with the NOCS protocol and write a report.",
            "monodiff9d evaluate-results demo_output/results --iou legacy --out report/",
        ),
    )
    p.add_argument("results_dir", metavar="RESULTS_DIR", help="folder of results_*.pkl files")
    p.add_argument("--iou", choices=IOU_VARIANTS, default="aabb", help=IOU_HELP)
    p.add_argument(
        "--out", metavar="REPORT_DIR", help="write report.md, metrics.json and AP plots here (a new or empty folder)"
    )
    p.add_argument("--force", action="store_true", help="replace an earlier report in REPORT_DIR")
    p.add_argument("--pattern", default="results_*.pkl", help="file name pattern (default: %(default)s)")
    p.add_argument(
        "--lenient",
        action="store_true",
        help="score degenerate predictions (non-finite or non-positive pred_scales, a singular or non-finite "
        "pred_RTs rotation block, a non-finite score) as misses instead of stopping with an error",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from monodiff9d.evaluation.metrics import evaluate
    from monodiff9d.evaluation.report import markdown_table, write_report
    from monodiff9d.evaluation.results import load_results_dir
    from monodiff9d.outputs import check_output_dir, paths_named, staged_output_dir

    if args.force and not args.out:
        raise ValueError("--force: only with --out")
    inputs = paths_named(vars(args), exclude=("out",))  # the results folder: --force never replaces one holding it
    if args.out:
        check_output_dir(args.out, force=args.force, command="evaluate-results", inputs=inputs)  # before the work
    results = load_results_dir(args.results_dir, pattern=args.pattern, lenient=args.lenient)
    dropped = sum(int(r.extra.get("dropped_predictions", 0)) for r in results) if args.lenient else 0
    t0 = time.perf_counter()
    res = evaluate(results, iou_variant=args.iou)
    dt = time.perf_counter() - t0
    print(markdown_table(res))
    print(f"\n{len(results)} images evaluated in {dt:.2f} s")
    if dropped:
        print(f"{dropped} degenerate predictions scored as misses (--lenient)")
    if args.out:
        with staged_output_dir(args.out, force=args.force, command="evaluate-results", inputs=inputs) as out:
            paths = write_report(res, out)
        print(f"report written to {args.out}: " + ", ".join(p.name for p in paths.values()))
    return 0
