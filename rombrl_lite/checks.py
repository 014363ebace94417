"""Argument checks shared across the package, so every entry point words its errors alike.

One rule for integers everywhere: a bool is not an int here (``True`` is not a horizon).
"""

from __future__ import annotations


def is_int(value) -> bool:
    """True for ints, False for bools and everything else."""
    return isinstance(value, int) and not isinstance(value, bool)


def check_int(name: str, value, low: int = 1, where: str = "") -> None:
    """Raise a ValueError naming ``name`` unless ``value`` is an int (not a bool) >= ``low``.

    ``where`` prefixes the message with the caller, e.g. ``"collect: "``.
    """
    if not is_int(value) or value < low:
        what = {0: "a non-negative int", 1: "a positive int"}.get(low, f"an int >= {low}")
        raise ValueError(f"{where}{name} must be {what}, got {value!r}")
