"""Type checks of config dataclasses against their annotations, with the dotted key named in the error.

Shared by the training, depth-training and segmenter-training configs (one implementation): ``bool`` is not an
``int``, a ``float`` field takes any finite number, ``tuple[int, ...]`` a list of ints, ``Literal`` its values.
:func:`checked_int` and :func:`checked_number` apply the same rules, with a range, to single arguments (the
pipeline's, the diffusion's and the command lines' numbers).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import numbers
import os
import types
import typing
from collections.abc import Mapping
from typing import Any


def _describe(tp: Any) -> str:
    """What a value of annotation ``tp`` looks like in a config file."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        return " or ".join(_describe(a) for a in args)
    if origin is typing.Literal:
        return "one of " + ", ".join(repr(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_describe(args[0]).removeprefix('an ').removeprefix('a ')}s"
        return f"a list of {len(args)} {_describe(args[0]).removeprefix('an ').removeprefix('a ')}s"
    return {
        bool: "true or false",
        int: "an integer",
        float: "a number",
        str: "a string",
        type(None): "null",
        dict: "a mapping",
    }.get(origin or tp, f"a {getattr(tp, '__name__', tp)}")


def _conforms(value: Any, tp: Any) -> bool:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is Any:
        return True
    if origin is typing.Literal:
        return any(value == a and type(value) is type(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return any(_conforms(value, a) for a in args)
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(v, args[0]) for v in value)
        return len(value) == len(args) and all(_conforms(v, a) for v, a in zip(value, args, strict=True))
    if origin is dict or tp is dict:
        return isinstance(value, Mapping)
    if tp is type(None):
        return value is None
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, int) and not isinstance(value, bool)
    if tp is float:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return isinstance(value, tp)


def show(value: Any) -> str:
    """A value as the config file would write it (tuples as lists)."""
    if isinstance(value, tuple):
        return "[" + ", ".join(show(v) for v in value) + "]"
    return repr(value)


@functools.cache
def _hints(cls: type) -> dict[str, Any]:
    return typing.get_type_hints(cls)


def check_types(obj: Any, prefix: str, expected: Mapping[str, str] | None = None) -> None:
    """Check every field of the dataclass ``obj`` against its annotation.

    ``bool`` is not an ``int`` here, a ``float`` field takes any finite number, a ``tuple[int, ...]``
    field a list (tuple) of ints; path-like values of ``str`` fields become strings. ``expected``
    overrides the description of what a field should be.

    Raises:
        ValueError: ``{prefix}{field}: expected ..., got ...`` for the first field that does not conform.
    """
    for f in dataclasses.fields(obj):
        tp, value = _hints(type(obj))[f.name], getattr(obj, f.name)
        if isinstance(value, os.PathLike) and _conforms("", tp):
            value = os.fspath(value)
            object.__setattr__(obj, f.name, value)
        if not _conforms(value, tp):
            want = (expected or {}).get(f.name) or _describe(tp)
            hint = ""
            if isinstance(value, str) and _conforms(1.0, tp):
                with contextlib.suppress(ValueError):
                    float(value)
                    hint = " (YAML reads a number such as 1e-4 without a decimal point as a string: write 1.0e-4)"
            raise ValueError(f"{prefix}{f.name}: expected {want}, got {show(value)}{hint}")


def checked_int(name: str, value: Any, low: int, high: int | None = None, *, why: str = "") -> int:
    """``value`` as an int in ``[low, high]`` (``high`` None: no upper bound).

    2.5, True or '3' are errors, never truncated or parsed; ``why`` (where ``high`` comes from) ends the
    message of a value above ``high``.

    Raises:
        ValueError: ``"{name}: expected ..., got ..."``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise ValueError(f"{name}: expected an integer, got {value!r}")
    if value < low or (high is not None and value > high):
        if high is not None:
            bound = f"an integer in [{low}, {high}]"
        else:
            bound = "a positive integer" if low == 1 else f"an integer >= {low}"
        reason = f" ({why})" if why and high is not None and value > high else ""
        raise ValueError(f"{name}: expected {bound}, got {value}{reason}")
    return int(value)


def checked_number(name: str, value: Any, low: float | None = None, high: float | None = None) -> float:
    """``value`` as a finite float in ``[low, high]`` (None: unbounded on that side); True and '0.5' are errors.

    Raises:
        ValueError: ``"{name}: expected ..., got ..."``.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        raise ValueError(f"{name}: expected a finite number, got {value!r}")
    if (low is not None and value < low) or (high is not None and value > high):
        if low is not None and high is not None:
            bound = f"a number in [{low:g}, {high:g}]"
        else:
            bound = f"a number >= {low:g}" if low is not None else f"a number <= {high:g}"
        raise ValueError(f"{name}: expected {bound}, got {value:g}")
    return float(value)
