"""Command-line start-up: whole ``monodiff9d`` processes, from interpreter start to exit.

Run: ``.venv/bin/python benchmarks/cli_startup.py [--repeats 5] [--compare OTHER/src --compare-label NAME]``;
writes the ``cli_startup`` section of docs/benchmarks.md.

Each command runs as ``python -m monodiff9d.cli.main ...`` in a fresh process with this checkout's ``src``
first on PYTHONPATH (what the ``monodiff9d`` console script runs); the median of ``--repeats`` runs after
one warm-up. ``evaluate-results`` reads 100 simulated images (``simulate_results(100)``,
seed 0), once printing the tables only and once also writing the report with its AP plots (``--out``).
``--compare`` times the same commands with another checkout's ``src`` (e.g. an older commit from
``git archive REV src | tar -x -C /tmp/rev``) in the same run, for a before/after on one machine.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from monodiff9d.evaluation.results import save_results_dir
from monodiff9d.evaluation.simulate import simulate_results

sys.path.insert(0, str(Path(__file__).parent))
from _docs import machine, median_time, update_section

SRC = Path(__file__).resolve().parents[1] / "src"
IMAGES = 100
TARGETS = {"--version": 0.5, "--help": 0.5, "evaluate-results, report + plots": 2.0}


def time_command(argv: list[str], src: Path, repeats: int) -> float:
    """Median wall time of ``python -m monodiff9d.cli.main ARGV`` with ``src`` on PYTHONPATH (``argv`` None:
    the bare interpreter), seconds."""
    env = {**os.environ, "PYTHONPATH": str(src)}
    cmd = [sys.executable, "-c", "pass"] if not argv else [sys.executable, "-m", "monodiff9d.cli.main", *argv]

    def once() -> None:
        subprocess.run(cmd, env=env, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    return median_time(once, repeats)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--compare", type=Path, default=None, metavar="SRC", help="another checkout's src folder")
    ap.add_argument("--compare-label", default=None, help="its column header (default: the folder)")
    ap.add_argument("--note", default="", help="a sentence about the conditions, added to the machine line")
    ap.add_argument("--no-write", action="store_true", help="print only, leave docs/benchmarks.md alone")
    args = ap.parse_args()

    srcs = {"this checkout": SRC}
    if args.compare is not None:
        srcs[args.compare_label or str(args.compare)] = args.compare.resolve()
    with tempfile.TemporaryDirectory() as tmp:
        results, report = Path(tmp) / "results", Path(tmp) / "report"
        save_results_dir(results, simulate_results(IMAGES, np.random.default_rng(0)))
        commands = {
            "python -c pass (interpreter only)": [],
            "--version": ["--version"],
            "--help": ["--help"],
            "evaluate-results, tables only": ["evaluate-results", str(results)],
            "evaluate-results, report + plots": ["evaluate-results", str(results), "--out", str(report)],
        }
        rows = []
        for label, argv in commands.items():
            times = [time_command(argv, src, args.repeats) for src in srcs.values()]
            target = f"< {TARGETS[label]:g} s" if label in TARGETS else "–"
            rows.append(f"| {label} | " + " | ".join(f"{t:.2f} s" for t in times) + f" | {target} |")
            print(rows[-1], flush=True)

    body = "\n".join(
        [
            "## CLI start-up (`benchmarks/cli_startup.py`)",
            "",
            f"Machine: {machine()}.{' ' + args.note if args.note else ''} "
            "Whole processes (`python -m monodiff9d.cli.main ...`, what the `monodiff9d` script runs), "
            f"median of {args.repeats} after a warm-up. `evaluate-results` reads {IMAGES} simulated "
            "images (`simulate_results(100)`, seed 0), `--iou aabb`; 'report + plots' adds `--out` "
            "(report.md, metrics.json, ap_curves.png).",
            "",
            "Rerun: `.venv/bin/python benchmarks/cli_startup.py` (add `--compare OLD/src --compare-label NAME` to time "
            "another checkout in the same run).",
            "",
            "| command | " + " | ".join(srcs) + " | target |",
            "|---|" + "---|" * len(srcs) + "---|",
            *rows,
            "",
            "`--help`/`--version` import neither numpy nor torch (the subcommand modules import the library inside "
            "`run()`; tests/cli/test_startup.py checks it); `evaluate-results` imports numpy and, for the plots, "
            "matplotlib's Agg canvas, never torch or scipy.",
        ]
    )
    if not args.no_write:
        update_section("cli_startup", body)
    print(body)
    return 0


if __name__ == "__main__":
    sys.exit(main())
