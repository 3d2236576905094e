"""Argument types and the `Parser` of every program (errors raise `UsageError`)."""
from __future__ import annotations

import argparse
import math

from .errors import UsageError


class Parser(argparse.ArgumentParser):
    """argparse without prefix abbreviations whose errors raise UsageError."""

    def __init__(self, *args, **kw):
        kw.setdefault("allow_abbrev", False)
        super().__init__(*args, **kw)

    def error(self, message):
        raise UsageError(message)


def _number(text, kind):
    try:
        return kind(text)
    except (TypeError, ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"invalid {kind.__name__} value: {text!r}") from None


def positive_int(text) -> int:
    v = _number(text, int)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def non_negative_int(text) -> int:
    v = _number(text, int)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {v}")
    return v


def finite_float(text) -> float:
    v = _number(text, float)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def positive_float(text) -> float:
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be finite and positive, got {text!r}")
    return v


def non_empty(text) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def names(text: str, choices, what: str, kind: str = "name") -> tuple[str, ...]:
    """The comma-separated names of `text`: UsageError for an empty list or item, a repeat, or
    a name outside `choices`; `what` is the option (e.g. "--controllers"), `kind` what a name
    is (e.g. "controller")."""
    items = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in items):
        raise UsageError(f"{what} {text!r} has an empty {kind}; choose from {', '.join(choices)}")
    bad = [s for s in items if s not in choices]
    if bad:
        raise UsageError(f"{what}: unknown {kind}{'s' if len(bad) > 1 else ''} {', '.join(map(repr, bad))}; "
                         f"choose from {', '.join(choices)}")
    if len(set(items)) != len(items):
        raise UsageError(f"{what} repeats a {kind}: {text}")
    return tuple(items)
