"""Argument checks shared across the package, so every entry point words its errors alike.

One rule for integers everywhere: a bool is not an int here (``True`` is not a horizon). One rule
for choices: ``check_choice`` names the bad value, the choices and the closest one.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Iterable
from typing import Any


def is_int(value) -> bool:
    """True for ints, False for bools and everything else."""
    return isinstance(value, int) and not isinstance(value, bool)


def is_number(value) -> bool:
    """True for ints and floats, False for bools and everything else."""
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(name: str, value, low: int = 1, where: str = "") -> None:
    """Raise a ValueError naming ``name`` unless ``value`` is an int (not a bool) >= ``low``.

    ``where`` prefixes the message with the caller, e.g. ``"collect: "``.
    """
    if not is_int(value) or value < low:
        what = {0: "a non-negative int", 1: "a positive int"}.get(low, f"an int >= {low}")
        raise ValueError(f"{where}{name} must be {what}, got {value!r}")


def check_positive(name: str, value, where: str = "") -> None:
    """Raise a ValueError unless ``value`` is a finite number > 0 (not a bool)."""
    if not is_number(value) or not math.isfinite(value) or value <= 0:
        raise ValueError(f"{where}{name} must be a finite number > 0, got {value!r}")


def check_choice(name: str, value, choices: Iterable, where: str = ""):
    """Return ``value`` if it is one of ``choices``; else raise a ValueError naming the choices
    and, when one is close, the likely intended one."""
    choices = list(choices)
    if value in choices:
        return value
    hint = difflib.get_close_matches(str(value), [str(c) for c in choices], n=1)
    maybe = f" Did you mean {hint[0]!r}?" if hint else ""
    raise ValueError(f"{where}unknown {name} {value!r}: choose one of "
                     f"{', '.join(str(c) for c in choices)}.{maybe}")


def as_float(value) -> float:
    """``float(value)``, or NaN for what is not a number (an empty CSV cell, None)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return float("nan")


# ---- a value against a declared type (the run options, rombrl_lite.config) ----------------------
def is_node_type(tp) -> bool:
    """True when a declared type is (or admits) a dataclass: a nested node of a settings tree."""
    args = typing.get_args(tp) if is_union_type(tp) else (tp,)
    return any(dataclasses.is_dataclass(a) for a in args)


def is_union_type(tp) -> bool:
    """True for ``X | Y`` and ``Optional[X]``."""
    return typing.get_origin(tp) in (typing.Union, types.UnionType)


def coerce(name: str, value: Any, annotation: Any) -> Any:
    """``value`` checked (and, for CLI strings, converted) against a field's declared type.

    One rule for every option: bool accepts only True/False (or the strings "true"/"false");
    int accepts ints (not bools); float accepts ints and floats (not bools); str accepts
    strings; tuple[int, ...] accepts a list or tuple of ints; ``X | None`` accepts None (or the
    string "none"). Raises a ValueError naming the option and the expected type.
    """
    if is_union_type(annotation):
        args = [a for a in typing.get_args(annotation) if a is not type(None)]
        if value is None or (isinstance(value, str) and value.lower() == "none"):
            return None
        if len(args) == 1:
            return coerce(name, value, args[0])
        raise TypeError(f"option {name!r}: unsupported type {annotation}")  # not in the tree
    if annotation is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false"):
            return value.lower() == "true"
        raise ValueError(f"option {name!r} must be true or false, got {value!r}")
    if annotation is int:
        if is_int(value):
            return value
        raise ValueError(f"option {name!r} must be an int, got {value!r}")
    if annotation is float:
        if is_number(value):
            return float(value)
        raise ValueError(f"option {name!r} must be a number, got {value!r}")
    if annotation is str:
        if isinstance(value, str):
            return value
        raise ValueError(f"option {name!r} must be a string, got {value!r}")
    if typing.get_origin(annotation) is tuple:
        if isinstance(value, (list, tuple)) and value and all(is_int(v) for v in value):
            return tuple(value)
        raise ValueError(f"option {name!r} must be a list of ints, e.g. [256, 256], got "
                         f"{value!r}")
    raise TypeError(f"option {name!r}: unsupported type {annotation}")
