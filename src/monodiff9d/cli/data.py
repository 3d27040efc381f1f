"""``monodiff9d data check ROOT``: report what a dataset root holds (frames, objects per
category, missing and unreadable files).

Wire into the main parser with ``add_parser(subparsers)``; the handler is ``run(args) -> int``
(stored as ``args.run``). Exit status: 0 when nothing is missing, 1 when problems were found.
"""

from __future__ import annotations

import argparse

from monodiff9d.cli._help import command_help
from monodiff9d.constants import DATA_ENV


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``data`` command (with its ``check`` sub-command) to ``sub``; returns its parser."""
    p = sub.add_parser(
        "data",
        help="inspect datasets",
        **command_help(
            "Inspect NOCS / Wild6D / synthetic dataset roots.", "monodiff9d data check data/ --max-frames 50"
        ),
    )
    actions = p.add_subparsers(dest="data_command", required=True, metavar="ACTION")
    c = actions.add_parser(
        "check",
        help="report frames, objects per category and missing files under a dataset root",
        **command_help(
            "Inspect a dataset root laid out as the MonoDiff9D/DPDN/IST-Net READMEs describe "
            "(CAMERA/, camera_full_depths/, Real/, obj_models/, mrcnn_results/, segmentation_results/, gts/, "
            "Wild6D/test_set/) or written by 'monodiff9d synth', and report frames, objects per category, "
            "monocular depth files and missing or unreadable files.",
            "monodiff9d data check data/ --max-frames 50",
        ),
    )
    c.add_argument("root", metavar="ROOT", nargs="?", default=None, help=f"dataset root (default: ${DATA_ENV})")
    c.add_argument(
        "--max-frames", type=int, default=None, metavar="N", help="inspect at most N frames per split (default: all)"
    )
    c.add_argument("--no-labels", action="store_true", help="do not read the labels (faster; no object counts)")
    c.set_defaults(run=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``data check``; returns 0 when the root is complete, 1 when something is missing."""
    from monodiff9d.data.check import check_root

    if args.max_frames is not None and args.max_frames < 1:
        raise ValueError(f"--max-frames must be at least 1, got {args.max_frames}")
    report = check_root(args.root, max_frames=args.max_frames, read_labels=not args.no_labels)
    print(report.format())
    return 0 if report.ok else 1
