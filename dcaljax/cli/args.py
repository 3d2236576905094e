"""Argument types and the `Parser` of every program (errors raise `UsageError`)."""

from __future__ import annotations

import argparse
import math
import re

from .errors import UsageError


NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$|^-(inf|infinity|nan)$", re.IGNORECASE)
MAX_COUNT = 2**31 - 1  # counts (runs, steps, devices): JAX indexes with int32
MAX_SEED = 2**63 - 1  # seeds and ids: int64


class Parser(argparse.ArgumentParser):
    """argparse without prefix abbreviations whose errors raise UsageError."""

    def __init__(self, *args, **kw):
        kw.setdefault("allow_abbrev", False)
        super().__init__(*args, **kw)
        # "-1e-3" (and "-inf", refused by the type with a clear message) is a value, not an option
        self._negative_number_matcher = NEGATIVE_NUMBER

    def error(self, message):
        raise UsageError(message)


def _number(text, kind):
    try:
        return kind(text)
    except (TypeError, ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"invalid {kind.__name__} value: {text!r}") from None


def positive_int(text) -> int:
    """A count: 1 .. MAX_COUNT."""
    v = _number(text, int)
    if not 0 < v <= MAX_COUNT:
        raise argparse.ArgumentTypeError(f"must be a positive integer up to {MAX_COUNT}, got {str(text)[:40]}")
    return v


def non_negative_int(text) -> int:
    """A seed or an index: 0 .. MAX_SEED."""
    v = _number(text, int)
    if not 0 <= v <= MAX_SEED:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer up to {MAX_SEED}, got {str(text)[:40]}")
    return v


def finite_float(text) -> float:
    v = _number(text, float)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def float_or_inf(text) -> float:
    """A float that may be infinite (e.g. a rigid joint's stiffness), not NaN."""
    v = _number(text, float)
    if math.isnan(v):
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}")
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
        raise UsageError(
            f"{what}: unknown {kind}{'s' if len(bad) > 1 else ''} {', '.join(map(repr, bad))}; "
            f"choose from {', '.join(choices)}"
        )
    if len(set(items)) != len(items):
        raise UsageError(f"{what} repeats a {kind}: {text}")
    return tuple(items)


def output_options(p, prog: str, shown=None, *, default=None, required=False, resume=None, also=""):
    """The output options every program that writes a folder declares, on parser (or group) p:
    --out (`default` its value when not given, `shown` the default its help names, or
    `required`), --overwrite (of a folder `prog` wrote; `also`: what else it replaces) and, given
    its help text `resume`, --resume DIR."""
    shown = shown or default
    help_out = "output folder" + (f" (default {shown})" if shown else "")
    p.add_argument("--out", type=non_empty, default=default, required=required, help=help_out)
    p.add_argument("--overwrite", action="store_true", help=f"replace an output folder{also} written by {prog}")
    if resume is not None:
        p.add_argument("--resume", type=non_empty, default=None, metavar="DIR", help=resume)


PLANTS = ("dcaljax", "mujoco")  # the library's plant; the MuJoCo robot (docs/MODEL.md, "MuJoCo plant")
MASSES = ("full", "paper")  # the MuJoCo robot's mass models (dcaljax.mujoco.mjcf.MASS_MODELS)


def plant_options(p, what: str = "the runs are made on"):
    """--plant and --masses: the robot `what` (dcaljax's plant or the MuJoCo robot) and its mass model."""
    p.add_argument(
        "--plant",
        choices=PLANTS,
        default=None,
        help=f"the robot {what}: dcaljax's own plant (default) or the MuJoCo robot, an engine nobody here wrote, "
        "with the same laws, reference, sensor, delay and current loop (docs/MODEL.md)",
    )
    p.add_argument(
        "--masses",
        choices=MASSES,
        default=None,
        help="with --plant mujoco: its mass model, full (uniform forearm rods, the nacelle's bars and link as "
        "bodies; default) or paper (the paper's split: reproduces dcaljax)",
    )


def plant_of(a) -> tuple[str, str]:
    """(plant, masses) of --plant/--masses; UsageError for --masses without --plant mujoco."""
    from .errors import UsageError

    if a.masses is not None and a.plant != "mujoco":
        raise UsageError("--masses is the MuJoCo robot's mass model: give it with --plant mujoco")
    return a.plant or "dcaljax", a.masses or "full"
