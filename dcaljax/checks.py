"""Argument checks shared by the library's entry points: one message for each kind of bad value."""

from __future__ import annotations

import numbers
import os

MAX_PER_CORE = 8  # host devices per core at most: more only pad every batch (a run per device) and cost memory


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not isinstance(v, bool)


def positive_int(v, what: str, none_ok: bool = False, hint: str = ""):
    """v if it is an int >= 1 (or None when `none_ok`), else ValueError naming `what`."""
    if (v is None and none_ok) or (_is_int(v) and v >= 1):
        return v
    raise ValueError(f"{what} must be a positive integer{hint}, got {v!r}")


def non_negative_int(v, what: str, none_ok: bool = False, hint: str = ""):
    """v if it is an int >= 0 (or None when `none_ok`), else ValueError naming `what`."""
    if (v is None and none_ok) or (_is_int(v) and v >= 0):
        return v
    raise ValueError(f"{what} must be a non-negative integer{hint}, got {v!r}")


def max_cpu_devices() -> int:
    """The most host devices `devices.use_cpu_devices` asks for on this machine: MAX_PER_CORE per core."""
    return MAX_PER_CORE * (os.cpu_count() or 1)
