"""The ``monodiff9d`` command: one entry point, one module per subcommand."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from monodiff9d import __version__
from monodiff9d.cli import (
    convert_official,
    data,
    demo,
    depth,
    evaluate_results,
    predict,
    synth,
    train,
    train_depth,
    train_segmenter,
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="monodiff9d",
        description="MonoDiff9D: monocular category-level 9D object pose estimation via diffusion.",
    )
    parser.add_argument("--version", action="version", version=f"monodiff9d {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for module in (
        demo,
        predict,
        evaluate_results,
        synth,
        data,
        depth,
        train,
        train_depth,
        train_segmenter,
        convert_official,
    ):
        module.add_parser(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (FileNotFoundError, NotADirectoryError, PermissionError, ValueError, KeyError, OSError) as e:
        # Library code raises errors that name the file or argument; show them without a traceback.
        print(f"monodiff9d {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
