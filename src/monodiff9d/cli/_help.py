"""Help-text layout shared by the subcommands: a wrapped description and a verbatim example epilog.

Light on purpose (argparse, shutil, textwrap): every subcommand module imports it at start-up.
"""

from __future__ import annotations

import argparse
import re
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


#: A number in exponent form without a decimal point (``1e-3``).
_EXPONENT = re.compile(r"[-+]?\d+[eE][-+]?\d+")


class Assignment(tuple):
    """``(key, value)`` of one ``KEY=VALUE`` argument; :attr:`text` is the argument as given (for a resume hint)."""

    text: str


def assignment(text: str, *, dotted: bool) -> Assignment:
    """The one parser of ``KEY=VALUE`` arguments (``--set``, ``--depth-option``, ``--masks-option``, ...): the value
    is YAML (``1.0e-3``, ``true``, ``[1, 2]``, ``null``; anything else a string), read with ``yaml.safe_load``, so a
    tag such as ``!!python/object`` is refused, never run. ``dotted``: the key may name a nested field
    (``optim.lr_max``); else it is an option name.

    Raises:
        argparse.ArgumentTypeError: no ``=``, a key that is not a name, or a value that is not YAML (one usage line).
    """
    import yaml

    key, sep, value = text.partition("=")
    key = key.strip()
    parts = key.split(".") if dotted else [key]
    if not sep or not all(p.isidentifier() for p in parts):
        example = "optim.lr_max=1.0e-3" if dotted else "checkpoint=weights/depth_net.pt"
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE (e.g. {example}), got {text!r}")
    try:
        parsed = yaml.safe_load(value)
    except yaml.YAMLError as e:
        first = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise argparse.ArgumentTypeError(f"{text!r}: the value is not valid YAML ({first})") from None
    if isinstance(parsed, str) and _EXPONENT.fullmatch(parsed.strip()):
        parsed = float(parsed)  # 1e-3: YAML 1.1 (PyYAML) reads it as a string, YAML 1.2 and every user as a number
    out = Assignment((key, parsed))
    out.text = text
    return out


def key_value(text: str) -> Assignment:
    """An argparse ``type`` for ``KEY=VALUE`` backend options (:func:`assignment`, the key an option name)."""
    return assignment(text, dotted=False)


def dotted_key_value(text: str) -> Assignment:
    """An argparse ``type`` for ``--set KEY=VALUE`` config overrides (:func:`assignment`, dotted keys)."""
    return assignment(text, dotted=True)


def explain_dash_values(parser: argparse.ArgumentParser, notes: dict[str, str] | None = None) -> None:
    """Make ``parser``'s "expected one argument" error say what to do.

    argparse reads a value that starts with ``-`` and is not a plain negative number (``-591,590,322,244``)
    as an option, so ``--intrinsics -591,...`` stops with only "argument --intrinsics: expected one argument".
    The message then adds that such a value must be written ``--option=VALUE``, and ``notes[option]`` (e.g. that
    the value must be positive anyway).
    """
    notes = dict(notes or {})
    report = parser.error

    def error(message: str):  # argparse calls self.error: an instance attribute overrides the method
        m = re.fullmatch(r"argument (-[\w-]+)(?:/-[\w-]+)*: expected one argument", message)
        if m:
            option = m[1]
            note = f"; {notes[option]}" if option in notes else ""
            message += f" (a value that starts with '-' is read as an option: write {option}=VALUE{note})"
        report(message)

    parser.error = error  # type: ignore[method-assign]
