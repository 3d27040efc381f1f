"""The ``monodiff9d`` command: one entry point, one module per subcommand.

A subcommand is a module ``monodiff9d.cli.<name>`` with ``add_parser(subparsers)`` (which registers
the command and sets ``run`` as its default) and ``run(args) -> int``. To add one, write the module and
append its name to :data:`SUBCOMMANDS`. A subcommand module imports only light modules at top level
(argparse, the standard library, :mod:`monodiff9d.constants`) and the library inside ``run``, so
``monodiff9d --help`` and ``monodiff9d --version`` start without loading numpy or torch.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from monodiff9d import __version__

#: The subcommand modules of ``monodiff9d.cli``, in the order ``--help`` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "demo",
    "predict",
    "evaluate",
    "evaluate_results",
    "synth",
    "data",
    "depth",
    "train",
    "train_depth",
    "train_segmenter",
    "convert_official",
    "env",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="monodiff9d",
        description="MonoDiff9D: monocular category-level 9D object pose estimation via diffusion.",
        epilog="Run 'monodiff9d COMMAND --help' for a command's options and an example.",
    )
    parser.add_argument("--version", action="version", version=f"monodiff9d {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name in SUBCOMMANDS:
        importlib.import_module(f"monodiff9d.cli.{name}").add_parser(sub)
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
        # One line, whatever the message: a library's multi-line text must not break the promise.
        message = " ".join(line.strip() for line in str(e).splitlines() if line.strip())
        action = getattr(args, f"{args.command}_command", None)  # `data check`, `depth precompute`
        print(f"monodiff9d {args.command}{f' {action}' if action else ''}: error: {message}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
