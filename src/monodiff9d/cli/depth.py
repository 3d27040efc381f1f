"""``monodiff9d depth precompute ROOT --estimator NAME``: write a depth backend's maps next to every image.

Registered in :mod:`monodiff9d.cli.main` through ``add_parser(subparsers)``; the handler is
``run(args) -> int`` (0: every frame done or already complete, 1: some frames failed, 2: bad arguments,
130 / 143: stopped by SIGINT / SIGTERM). The work is :func:`monodiff9d.perception.depth.precompute.precompute`; this
module adds the progress bar and prints the summary.

``precompute`` resumes by design (the output-folder rule's exception, :mod:`monodiff9d.outputs`): it writes next
to the dataset's images, skips the frames whose file is complete, and ``--force`` (formerly ``--overwrite``, still
accepted) redoes them. Ctrl-C or SIGTERM stops it where it is: the file being written is dropped (every file is
written atomically), the complete ones stay, and the command prints one line saying so and exits 130 / 143.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

from monodiff9d.cli._help import command_help, key_value
from monodiff9d.constants import DATA_ENV


def _shard(text: str) -> tuple[int, int]:
    from monodiff9d.perception.depth.precompute import parse_shard

    try:
        return parse_shard(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _split(text: str) -> str:
    from monodiff9d.perception.depth.precompute import parse_split

    try:
        d, s = parse_split(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None
    return f"{d}/{s}"


def _positive(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        v = 0
    if v < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return v


def add_parser(sub: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Add the ``depth`` command (with its ``precompute`` sub-command) to ``sub``; returns its parser."""
    p = sub.add_parser(
        "depth",
        help="monocular depth maps",
        **command_help(
            "Monocular depth for dataset frames.", "monodiff9d depth precompute data/ --estimator dinov2-dpt"
        ),
    )
    actions = p.add_subparsers(dest="depth_command", required=True, metavar="ACTION")
    c = actions.add_parser(
        "precompute",
        help="run a depth backend on every frame of NOCS-layout splits and save <frame>_<suffix>.npy",
        **command_help(
            "Run a registered depth backend (an image-only estimator such as dinov2-dpt, or "
            "simulated-lvm, the sensor depth corrupted like a monocular estimate: a benchmark tool) on every "
            "frame of the given splits and write <frame>_<suffix> (float32 metres, .npy) next to each image, "
            "the files 'data.depth: <suffix>' reads. Atomic, resumable (complete files are skipped; --force redoes "
            "them; Ctrl-C keeps the complete ones), shardable "
            "(--shard i/n, or RANK/WORLD_SIZE under torchrun). A JSON summary is written to --summary "
            "(default ROOT/<suffix stem>_precompute.json).",
            "monodiff9d depth precompute data/ --estimator dinov2-dpt --split Real/test --device cuda",
        ),
    )
    c.add_argument("root", metavar="ROOT", nargs="?", default=None, help=f"dataset root (default: ${DATA_ENV})")
    c.add_argument("--estimator", required=True, metavar="NAME", help="depth backend (e.g. dinov2-dpt, simulated-lvm)")
    c.add_argument("--model", default=None, metavar="PATH", help="model folder or hub id (passed as option 'model')")
    c.add_argument("--size", default=None, help="model size, e.g. large (passed as option 'size')")
    c.add_argument(
        "--device",
        default=None,
        help="e.g. cpu, cuda, cuda:1 (passed as option 'device'; under torchrun 'cuda' becomes cuda:$LOCAL_RANK)",
    )
    c.add_argument("--dtype", default=None, help="e.g. float16 (passed as option 'dtype')")
    c.add_argument(
        "--option",
        type=key_value,
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other backend option (VALUE read as JSON when it parses: seed=3, thin_px=0); repeatable",
    )
    c.add_argument(
        "--split",
        type=_split,
        action="append",
        default=None,
        metavar="DATASET/SPLIT",
        help="CAMERA/train, CAMERA/val, Real/train, Real/test, synthetic/<split>; repeatable (default: every "
        "split found under ROOT)",
    )
    c.add_argument(
        "--suffix", default=None, help="output file suffix (default: the estimator's, e.g. dinov2_depth.npy)"
    )
    c.add_argument(
        "--shard",
        type=_shard,
        default=None,
        metavar="I/N",
        help="take frames I, I+N, ... (default: all, or RANK/WORLD_SIZE)",
    )
    c.add_argument(
        "--batch-size",
        type=_positive,
        default=1,
        metavar="B",
        help="images per call when the backend batches (default 1)",
    )
    c.add_argument(
        "--force", action="store_true", help="redo the frames whose file is already complete (default: skip them)"
    )
    c.add_argument("--overwrite", dest="force", action="store_true", help=argparse.SUPPRESS)  # the old name
    c.add_argument(
        "--verify",
        choices=("header", "full"),
        default="header",
        help="how an existing file is checked before it is skipped: its .npy header and size (default) or a full load",
    )
    c.add_argument(
        "--max-failures", type=int, default=100, metavar="N", help="stop after more than N failed frames (default 100)"
    )
    c.add_argument(
        "--summary",
        default=None,
        metavar="PATH",
        help="write the JSON summary here (an earlier summary there is replaced; any other file is refused)",
    )
    c.add_argument("--no-progress", action="store_true", help="no progress bar")
    c.set_defaults(run=run)
    return p


def run(args: argparse.Namespace) -> int:
    """Run ``depth precompute``; returns 0 when every frame is done, 1 when some failed."""
    from tqdm import tqdm

    from monodiff9d.perception.depth.precompute import precompute
    from monodiff9d.training.interrupt import Interrupted, raise_on_signals, signal_name

    if args.max_failures < 0:
        raise ValueError(f"--max-failures must be at least 0, got {args.max_failures}")
    options = dict(args.option)
    for name in ("model", "size", "device", "dtype"):
        value = getattr(args, name)
        if value is not None:
            options[name] = value
    if args.device is not None:  # checked (and, under torchrun, made the rank's cuda:LOCAL_RANK) before any work
        from monodiff9d.devices import resolve_device

        local, world = int(os.environ.get("LOCAL_RANK", "0")), int(os.environ.get("WORLD_SIZE", "1"))
        options["device"] = str(resolve_device(args.device, "--device", local_rank=local, world_size=world))
    bar = None

    def start(total: int) -> None:
        nonlocal bar
        bar = tqdm(total=total, unit="img", desc=f"depth {args.estimator}", disable=args.no_progress)

    try:
        with raise_on_signals():
            summary = precompute(
                args.root,
                args.estimator,
                splits=args.split,
                options=options,
                suffix=args.suffix,
                shard=args.shard,
                batch_size=args.batch_size,
                overwrite=args.force,
                verify=args.verify,
                max_failures=args.max_failures,
                on_start=start,
                on_progress=lambda n: bar.update(n) if bar is not None else None,
                summary_path=args.summary,
                summary_key="--summary",
            )
    except Interrupted as e:
        if bar is not None:
            bar.close()
            bar = None
        print(
            f"monodiff9d depth precompute: stopped by {signal_name(e.signum)}; the complete files are kept and "
            "nothing half-written is left; run the same command again to do the rest",
            file=sys.stderr,
            flush=True,
        )
        return e.exit_code
    finally:
        if bar is not None:
            bar.close()
    print(summary.format())
    if summary.summary_file:
        print(f"  summary: {summary.summary_file}")
    if summary.metadata:
        print("  metadata: " + json.dumps(summary.metadata, default=str))
    return 1 if summary.failed else 0
