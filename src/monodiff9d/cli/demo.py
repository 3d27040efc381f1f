"""``monodiff9d demo``: the main job on the embedded default data.

Until the trained pipeline exists, the demo simulates a small test set (ground truth plus seeded
prediction errors), writes it as NOCS ``results_*.pkl`` files, evaluates it with all three IoU
variants, prints the tables and writes the reports.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from monodiff9d.cli._help import command_help
from monodiff9d.constants import IOU_VARIANTS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo",
        help="run the main job on the embedded default data",
        **command_help(
            "Simulate a small test set (ground truth plus seeded prediction errors), write it as NOCS "
            "results_*.pkl files under OUT/results, evaluate it with every IoU variant, print the tables and "
            "write the reports to OUT/report_<variant>.",
            "monodiff9d demo --out demo_output --images 100 --seed 0",
        ),
    )
    p.add_argument("--out", default="demo_output", help="output folder (default: %(default)s)")
    p.add_argument("--images", type=int, default=100, help="number of simulated images (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np

    from monodiff9d.evaluation.metrics import evaluate
    from monodiff9d.evaluation.report import markdown_table, write_report
    from monodiff9d.evaluation.results import load_results_dir, save_results_dir
    from monodiff9d.evaluation.simulate import simulate_results

    if args.images < 1:
        raise ValueError(f"--images must be at least 1, got {args.images}")
    out = Path(args.out)
    results_dir = out / "results"
    save_results_dir(results_dir, simulate_results(args.images, np.random.default_rng(args.seed)))
    results = load_results_dir(results_dir)  # read back through the same path users take
    print(f"Simulated {len(results)} images (seed {args.seed}) -> {results_dir}\n")
    for variant in IOU_VARIANTS:
        res = evaluate(results, iou_variant=variant)
        print(markdown_table(res))
        write_report(res, out / f"report_{variant}")
        print()
    print(f"Reports written to {out}/report_{{{','.join(IOU_VARIANTS)}}}")
    return 0
