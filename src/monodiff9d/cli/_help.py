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
