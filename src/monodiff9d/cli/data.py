"""``monodiff9d data check ROOT``: decode what a dataset root holds and report frames, objects per
category, and missing, unreadable, inconsistent and orphan files.

Wire into the main parser with ``add_parser(subparsers)``; the handler is ``run(args) -> int``
(stored as ``args.run``). Exit status: 0 when nothing is wrong, 1 when problems were found; bad
arguments raise ``ValueError`` / ``NotADirectoryError`` naming the option or path (exit 2 through
``monodiff9d.cli.main``).
"""

from __future__ import annotations

import argparse

from monodiff9d.cli._help import command_help
from monodiff9d.constants import DATA_ENV

#: Frames per split of a bare ``--quick`` (keep equal to monodiff9d.data.check.QUICK_FRAMES; not imported
#: here so that ``--help`` loads no numpy).
QUICK_FRAMES = 20


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``data`` command (with its ``check`` sub-command) to ``sub``; returns its parser."""
    p = sub.add_parser(
        "data",
        help="inspect datasets",
        **command_help("Inspect NOCS / Wild6D / synthetic dataset roots.", "monodiff9d data check data/ --quick"),
    )
    actions = p.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    c = actions.add_parser(
        "check",
        help="decode a dataset root's files and report frames, objects, missing, unreadable and inconsistent files",
        **command_help(
            "Inspect a dataset root laid out as the MonoDiff9D/DPDN/IST-Net READMEs describe "
            "(CAMERA/, camera_full_depths/, Real/, obj_models/, mrcnn_results/, segmentation_results/, gts/, "
            "Wild6D/test_set/) or written by 'monodiff9d synth'. Every inspected frame's colour, depth, mask, "
            "coord, meta, label, monocular depth and Mask R-CNN files are decoded in full and checked against "
            "each other (sizes, instance ids, boxes); files that belong to no frame are listed as orphans. "
            "Reports frames, objects per category and the decode rate."
            "\n\n"
            "Speed: 25-35 frames/s per core for 640x480 frames (measured on an 80-frame 'monodiff9d synth' root "
            "and on copies of a REAL275 frame, one thread, warm cache), so CAMERA train's 275K frames take about "
            "2-3 h on one core; each split's 'inspected in' line gives the rate seen. Use --quick for a first "
            "look and --workers for the full pass."
            "\n\n"
            "Exit status: 0 nothing wrong, 1 problems found, 2 bad arguments.",
            "monodiff9d data check data/ --quick",
            "monodiff9d data check data/ --workers 8",
        ),
    )
    c.add_argument("root", metavar="ROOT", nargs="?", default=None, help=f"dataset root (default: ${DATA_ENV})")
    which = c.add_mutually_exclusive_group()
    which.add_argument(
        "--quick",
        type=int,
        nargs="?",
        const=QUICK_FRAMES,
        default=None,
        metavar="N",
        help=f"inspect a seeded sample of N frames (default {QUICK_FRAMES}) spread over each split (default: all "
        "frames); give ROOT before a bare --quick",
    )
    which.add_argument(
        "--max-frames", type=int, default=None, metavar="N", help="inspect the first N frames of each split"
    )
    c.add_argument(
        "--workers", type=int, default=1, metavar="N", help="threads decoding frames (default 1; same report)"
    )
    c.add_argument(
        "--no-labels", action="store_true", help="do not read the labels (faster; no object counts or label checks)"
    )
    c.set_defaults(run=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``data check``; returns 0 when nothing is wrong, 1 when problems were found."""
    for option, value in (("--quick", args.quick), ("--max-frames", args.max_frames), ("--workers", args.workers)):
        if value is not None and value < 1:
            raise ValueError(f"{option} must be at least 1, got {value}")
    from monodiff9d.data.check import check_root

    report = check_root(
        args.root, max_frames=args.max_frames, quick=args.quick, read_labels=not args.no_labels, workers=args.workers
    )
    print(report.format())
    return 0 if report.ok else 1
