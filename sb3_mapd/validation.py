"""Argument checks shared by the constructors of sb3_mapd: fail early, naming the bad value."""

from __future__ import annotations

import operator
from typing import Any


def checked_int(name: str, value: Any, minimum: int = 1) -> int:
    """``value`` as an ``int`` if it is an integer (Python or numpy, not a bool) of at least ``minimum``.

    :param name: argument name, used in the error message.
    :param value: the value to check.
    :param minimum: smallest allowed value (1: positive, 0: non-negative).
    :return: ``value`` as an ``int``.
    :raises ValueError: ``"<name>=<value>: expected a positive integer"`` (or non-negative, or ``>= minimum``).
    """
    expected = {1: "a positive integer", 0: "a non-negative integer"}.get(minimum, f"an integer >= {minimum}")
    try:
        if isinstance(value, bool):
            raise TypeError
        result = operator.index(value)
    except TypeError:
        raise ValueError(f"{name}={value!r}: expected {expected}") from None
    if result < minimum:
        raise ValueError(f"{name}={value!r}: expected {expected}")
    return result
