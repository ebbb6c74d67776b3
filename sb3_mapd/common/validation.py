"""Argument checks shared by the constructors of sb3_mapd: fail early, naming the bad value."""

from __future__ import annotations

import math
import operator
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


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


def checked_float(
    name: str,
    value: Any,
    minimum: float | None = None,
    maximum: float | None = None,
    exclusive_minimum: bool = False,
) -> float:
    """``value`` as a ``float`` if it is a finite real number (not a bool) within the bounds.

    :param name: argument name, used in the error message.
    :param value: the value to check.
    :param minimum: smallest allowed value (``None``: no lower bound).
    :param maximum: largest allowed value (``None``: no upper bound).
    :param exclusive_minimum: the minimum itself is not allowed.
    :return: ``value`` as a ``float``.
    :raises ValueError: ``"<name>=<value>: expected a finite number in [a, b]"`` (or ``> a``, ``>= a``, ...).
    """
    low = "" if minimum is None else ("(" if exclusive_minimum else "[") + f"{minimum:g}"
    if minimum is not None and maximum is not None:
        expected = f"a finite number in {low}, {maximum:g}]"
    elif minimum is not None:
        expected = f"a finite number {'>' if exclusive_minimum else '>='} {minimum:g}"
    elif maximum is not None:
        expected = f"a finite number <= {maximum:g}"
    else:
        expected = "a finite number"
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name}={value!r}: expected {expected}")
    result = float(value)
    too_low = minimum is not None and (result <= minimum if exclusive_minimum else result < minimum)
    too_high = maximum is not None and result > maximum
    if not math.isfinite(result) or too_low or too_high:
        raise ValueError(f"{name}={value!r}: expected {expected}")
    return result


def checked_choice(name: str, value: Any, choices: tuple[str, ...]) -> str:
    """``value`` if it is one of ``choices``.

    :raises ValueError: ``"<name>=<value>: expected one of [...]"``.
    """
    if not isinstance(value, str) or value not in choices:
        raise ValueError(f"{name}={value!r}: expected one of {list(choices)}")
    return value


def checked_writable_folder(name: str, path: str | Path) -> Path:
    """Create the folder ``path`` if needed and check that files can be written in it, before any work is done.

    :param name: argument name, used in the error message.
    :param path: the folder.
    :return: ``path`` as a ``Path``.
    :raises ValueError: ``"<name>='<path>' is not a writable folder: <reason>"``.
    """
    folder = Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=folder, prefix=".write-test-"):
            pass
    except OSError as error:
        raise ValueError(f"{name}={str(path)!r} is not a writable folder: {error.strerror or error}") from None
    return folder


def one_line(error: BaseException, limit: int | None = None) -> str:
    """The message of ``error`` on one line (the command line prints one line per error).

    :param limit: at most this many characters (``None``: all of it)
    """
    text = " ".join(str(error).split())
    return text if limit is None else text[:limit]
