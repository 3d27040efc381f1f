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
import signal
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
    "export",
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
    from monodiff9d.training.interrupt import raise_on_signals, signal_name

    parser = build_parser()
    args = parser.parse_args(argv)
    action = getattr(args, f"{args.command}_command", None)  # `data check`, `depth precompute`
    name = f"monodiff9d {args.command}{f' {action}' if action else ''}"
    try:
        # Every command runs with SIGINT and SIGTERM raised as exceptions where the program is (the training
        # commands, synth and depth precompute install their own handling inside): the default SIGTERM ends the
        # process at once, with no clean-up, and would leave a staging folder or a temporary file behind.
        with raise_on_signals():
            return int(args.run(args))
    except KeyboardInterrupt as e:
        _forget_unhandled_interrupt()
        signum = getattr(e, "signum", signal.SIGINT)
        print(f"{name}: interrupted by {signal_name(signum)}; nothing half-written is left", file=sys.stderr)
        return 128 + signum
    except (FileNotFoundError, NotADirectoryError, PermissionError, ValueError, KeyError, OSError) as e:
        # Library code raises errors that name the file or argument; show them without a traceback.
        # One line, whatever the message: a library's multi-line text must not break the promise.
        message = " ".join(line.strip() for line in str(e).splitlines() if line.strip())
        print(f"{name}: error: {message}", file=sys.stderr)
        return 2


def _forget_unhandled_interrupt() -> None:
    """CPython (3.11 ``run_eval_code_obj``) sets a flag when a KeyboardInterrupt leaves an ``exec`` of a string
    (dataclasses are made that way while modules import, so a signal during an import does it) and, if the flag is
    still set at exit, kills itself with SIGINT instead of exiting with our status. The next such ``exec`` clears
    it; this is one."""
    exec("pass")


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
