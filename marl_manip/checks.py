"""Argument checks shared across the package: one copy of each.

``True`` is an ``int`` in Python, so "an int" everywhere here means an int that is not a bool, and
"a real number" an int or a float that is not a bool.
"""

from __future__ import annotations

__all__ = ["check_int", "is_int", "is_real"]


def is_int(value: object) -> bool:
    """True when ``value`` is an ``int`` and not a ``bool``.

    Example:
        >>> is_int(3), is_int(True), is_int(3.0)
        (True, False, False)
    """
    return isinstance(value, int) and not isinstance(value, bool)


def is_real(value: object) -> bool:
    """True when ``value`` is an ``int`` or a ``float`` and not a ``bool``.

    Example:
        >>> is_real(3), is_real(0.5), is_real(False), is_real("1")
        (True, True, False, False)
    """
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def check_int(name: str, value: object, *, minimum: int) -> int:
    """Returns ``value`` if it is an int (not a bool) ``>= minimum``.

    Raises:
        TypeError: ``value`` is not an int, or is a bool (the message quotes it and its type).
        ValueError: ``value < minimum``.
    """
    if not is_int(value):
        raise TypeError(f"{name} must be an int, got {value!r} ({type(value).__name__})")
    if value < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {value}")
    return value
