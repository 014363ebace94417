"""Argument checks shared across the package, so every entry point words its errors alike.

One rule for integers everywhere: a bool is not an int here (``True`` is not a horizon). One rule
for choices: ``check_choice`` names the bad value, the choices and the closest one.
"""

from __future__ import annotations

import difflib
import math
from collections.abc import Iterable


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
