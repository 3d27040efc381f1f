"""Help-text layout shared by the subcommands: a wrapped description and a verbatim example epilog.

Light on purpose (argparse, shutil, textwrap): every subcommand module imports it at start-up.
"""

from __future__ import annotations

import argparse
import shutil
import textwrap
from typing import Any


def command_help(description: str, *examples: str) -> dict[str, Any]:
    """Keyword arguments for ``add_parser``: ``description`` wrapped to the terminal (as argparse would),
    the ``examples`` kept line by line under an ``example:`` epilog."""
    width = max(shutil.get_terminal_size().columns - 2, 40)
    paragraphs = [textwrap.fill(" ".join(p.split()), width) for p in description.split("\n\n")]
    header = "example:" if len(examples) == 1 else "examples:"
    return {
        "description": "\n\n".join(paragraphs),
        "epilog": "\n".join([header, *(f"  {e}" for e in examples)]) if examples else None,
        "formatter_class": argparse.RawDescriptionHelpFormatter,
    }


def key_value(text: str) -> tuple[str, object]:
    """An argparse ``type`` for ``KEY=VALUE`` backend options: the value is read as JSON when it parses
    (numbers, true/false, lists), else kept as a string."""
    import json

    key, sep, value = text.partition("=")
    if not sep or not key.isidentifier():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE with KEY an option name, got {text!r}")
    try:
        return key, json.loads(value)
    except ValueError:
        return key, value
