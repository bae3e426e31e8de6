"""Argument checks that name the argument, the value and what would be accepted, raised before any work is done."""

import numbers
from typing import Any, Optional, Sequence

import numpy as np


def check_choice(name: str, value: Any, choices: Sequence[str], fix: str) -> None:
    """
    Refuse ``value`` unless it is one of ``choices``.

    :param name: The argument's name, as the user wrote it.
    :param value: Its value.
    :param choices: The accepted values.
    :param fix: What to pass instead, in words (ends the message).
    """
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not one of {list(choices)}: use {fix}.")


def check_range(
    name: str,
    value: Any,
    low: Optional[float],
    high: Optional[float],
    expected: str,
    strict: bool = False,
    integer: bool = False,
) -> None:
    """
    Refuse ``value`` unless it is a finite number (an integer with ``integer=True``, never a bool) within the bounds.

    :param name: The argument's name, as the user wrote it.
    :param value: Its value.
    :param low: Lower bound, or None.
    :param high: Upper bound (inclusive), or None.
    :param expected: What is accepted, in words (ends the message).
    :param strict: Whether the lower bound itself is refused.
    :param integer: Whether only integers are accepted.
    """
    valid_type = isinstance(value, (int, np.integer)) if integer else isinstance(value, (int, float, np.number))
    ok = valid_type and not isinstance(value, bool) and np.isfinite(value)
    if ok and low is not None:
        ok = value > low if strict else value >= low
    if ok and high is not None:
        ok = value <= high
    if not ok:
        raise ValueError(f"{name}={value!r} is invalid: expected {expected}.")


def is_integral(value: Any) -> bool:
    """
    Whether ``value`` is a whole number: an int, a numpy integer or an integral finite float; not a bool, a string or
    ``None`` (JSON files written by hand hold ``3.0`` as often as ``3``).

    :param value: The value.
    """
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (numbers.Real, np.number)):
        return False
    number = float(value)
    return bool(np.isfinite(number)) and number.is_integer()
