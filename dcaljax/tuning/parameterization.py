"""Gains <-> unconstrained parameters u (log space), with an optional box and a tuned subset.

Each tuned gain g_k > 0 of Table 2 is mapped to one real u_k (or, with `per_joint`, to four, one
per joint: the gain becomes a (4,) array, 4 n parameters in all; with `phases` = P > 1, to one
value (or four) per phase of `simulate`'s gain schedule, or per knot of a schedule in time, a
leading axis of P):

    unbounded:            g_k = exp(u_k)
    box [lo_k, hi_k]:     log g_k = log lo_k + (log hi_k - log lo_k) sigmoid(u_k)

so any u gives admissible (positive, in-box) gains. Gains not tuned keep their base value.
A `GainSpace` is static configuration (hashable tuples), u a flat (n,) array.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from dcaljax.sim import controllers as ctl
from dcaljax.sim.step import knots_of


class GainSpace(NamedTuple):
    """controller name; names tuned (order of u); base full gains as ((name, value), ...);
    bounds ((lo, hi) or None per tuned name); per_joint: each tuned gain is 4 parameters,
    u = [g1 joints 1-4, g2 joints 1-4, ...]; phases: P > 1 schedules every gain over the
    task's phases (`simulate(schedule="carry")`, P = 2), u = [g1 phase 1 (joints), g1 phase 2, ...]
    and every gain, tuned or not, gets the leading axis P; timed: the P values are knots of a
    schedule in time (`simulate(schedule="time:P")`), not phases."""

    controller: str
    names: tuple
    base: tuple
    bounds: tuple
    per_joint: bool = False
    phases: int = 1
    timed: bool = False

    @property
    def schedule(self):
        """The `simulate` gain schedule of this space (None: gains constant over the task)."""
        return f"time:{self.phases}" if self.timed else "carry" if self.phases == 2 else None

    @property
    def shape(self) -> tuple:
        """Shape of one gain: (), (4,), (P,) or (P, 4)."""
        return ((self.phases,) if self.phases > 1 else ()) + ((4,) if self.per_joint else ())

    @property
    def width(self) -> int:
        """Parameters per tuned gain (4 per joint, else 1; times the phases)."""
        return (4 if self.per_joint else 1) * self.phases

    @property
    def size(self) -> int:
        return len(self.names) * self.width

    def labels(self) -> tuple:
        """A name per entry of u ("K", "K[2]", "K@1" or "K@1[2]": phase 1, joint 2)."""
        ph = lambda i: f"@{i}" if self.phases > 1 else ""
        jt = lambda j: f"[{j}]" if self.per_joint else ""
        return tuple(
            f"{k}{ph(i)}{jt(j)}"
            for k in self.names
            for i in range(self.phases)
            for j in range(4 if self.per_joint else 1)
        )

    def base_gains(self) -> dict:
        """The base gains, each broadcast over the phases of the schedule (phases > 1)."""
        g = {k: np.asarray(v) if isinstance(v, tuple) else v for k, v in self.base}
        if self.phases > 1:  # a base value per phase (shape (P,) or (P, 4)) is kept, one for all broadcast
            g = {
                k: np.asarray(v, float)
                if np.shape(v)[:1] == (self.phases,)
                else np.broadcast_to(np.asarray(v, float), (self.phases,) + np.shape(v)).copy()
                for k, v in g.items()
            }
        return g


def _bounds_of(k, g0, bounds, box, per_joint, phased):
    """(lo, hi) of tuned gain k at base value g0 (its explicit bound, else the box about its
    largest value, else None); ValueError where the gain cannot be tuned in log space or its base
    lies outside the bounds."""
    if g0.ndim > phased and not per_joint:
        raise ValueError(f"gain {k} is per joint ({g0.tolist()}); tune it with per_joint=True")
    if not np.all(g0 > 0):
        raise ValueError(f"tuned gain {k} must be positive (log space), got {g0.tolist()!r}")
    b = bounds.get(k, (float(g0.max()) / box, float(g0.max()) * box) if box else None)
    if b is None:
        return None
    lo, hi = float(b[0]), float(b[1])
    if not (0 < lo < hi < math.inf):
        raise ValueError(f"bounds of {k} must satisfy 0 < lo < hi < inf, got {b!r}")
    if not np.all((lo < g0) & (g0 < hi)):
        raise ValueError(f"gain {k} = {g0.tolist()!r} lies outside its bounds ({lo!r}, {hi!r})")
    return (lo, hi)


def make_space(
    controller: str,
    base: dict | None = None,
    tune=None,
    bounds=None,
    box: float | None = None,
    per_joint: bool = False,
    phases: int = 1,
    knots: int = 0,
) -> GainSpace:
    """The parameter space of law `controller`.

    base: full gains (default Table 2; a gain may be per joint, shape (4,)); tune: names to tune
    (default all, eps included); bounds: {name: (lo, hi)} boxes; box: a factor F giving
    [g0/F, g0 F] to every tuned gain without an explicit bound (g0 the largest of a per-joint
    gain's values, so every joint's value lies inside); per_joint: tune each gain on each joint;
    phases: 1, or 2 for gains scheduled over the task's phases (base values shared by both, or
    given per phase: every base gain of shape (phases,) or (phases, 4), as in a schedule's file);
    knots: K >= 2 for gains scheduled in time (`simulate(schedule="time:K")`, K values of each gain
    in place of phases; base values as for phases). ValueError on unknown names, a tuned gain <= 0,
    bad boxes, a per-joint base gain in a shared space, a phase count other than 1 or 2, knots
    with phases or out of 2..MAX_KNOTS.
    """
    if isinstance(phases, bool) or phases not in (1, 2):
        raise ValueError(f"phases must be 1 (no schedule) or 2 (the carry schedule), got {phases!r}")
    if knots:
        if phases != 1:
            raise ValueError("knots (a schedule in time) and phases (the carry schedule) exclude each other")
        knots_of(f"time:{knots}")  # ValueError out of range
        phases = int(knots)
    ctl.check_name(controller)
    base = dict(ctl.paper_gains(controller) if base is None else base)
    phased = phases > 1 and all(np.shape(v)[:1] == (phases,) for v in base.values())  # a value per phase
    ctl.validate_gains(controller, base, phases=phases if phased else 1)
    law = ctl.gain_names(controller)
    names = law if tune is None else tuple(tune)
    if not names:
        raise ValueError("no gain to tune")
    bad = [k for k in names if k not in law]
    if bad:
        raise ValueError(f"unknown gain(s) {', '.join(bad)} for {controller} (expected {', '.join(law)})")
    if len(set(names)) != len(names):
        raise ValueError(f"duplicate tuned gain names: {names}")
    bounds = dict(bounds or {})
    bad = [k for k in bounds if k not in names]
    if bad:
        raise ValueError(f"bounds given for gain(s) not tuned: {', '.join(bad)}")
    if box is not None and not (math.isfinite(box) and box > 1):
        raise ValueError(f"box factor must be finite and > 1, got {box!r}")
    out = [_bounds_of(k, np.asarray(base[k], float), bounds, box, per_joint, phased) for k in names]
    frozen = lambda v: tuple(frozen(x) for x in np.asarray(v, float)) if np.ndim(v) else float(v)
    return GainSpace(
        controller,
        tuple(names),
        tuple((k, frozen(base[k])) for k in law),
        tuple(out),
        bool(per_joint),
        int(phases),
        bool(knots),
    )


def to_params(space: GainSpace, gains: dict) -> np.ndarray:
    """u (n,) float64 of the tuned gains of `gains` (inverse of `from_params`)."""
    u = []
    for k, b in zip(space.names, space.bounds):
        g = np.asarray(gains[k], np.float64)
        if space.phases > 1 and space.per_joint and g.shape == (space.phases,):
            g = g[:, None]  # one value per phase, shared by the joints
        g = np.broadcast_to(g, space.shape)
        lg = np.log(g)
        if b is None:
            u.append(np.ravel(lg))
        else:
            s = (lg - math.log(b[0])) / (math.log(b[1]) - math.log(b[0]))
            if not np.all((0 < s) & (s < 1)):
                raise ValueError(f"gain {k} = {gains[k]!r} lies outside its bounds {b!r}")
            u.append(np.ravel(np.log(s) - np.log1p(-s)))
    return np.concatenate(u).astype(np.float64)


def from_params(space: GainSpace, u) -> dict:
    """Full gains dict (jax scalars for the tuned ones) of u (n,); traceable."""
    g = space.base_gains()
    w = space.width
    for i, (k, b) in enumerate(zip(space.names, space.bounds)):
        ui = u[w * i : w * (i + 1)].reshape(space.shape) if space.shape else u[i]
        if b is None:
            g[k] = jnp.exp(ui)
        else:
            llo, lhi = math.log(b[0]), math.log(b[1])
            g[k] = jnp.exp(llo + (lhi - llo) * jax.nn.sigmoid(ui))
    return g


def to_floats(gains: dict) -> dict:
    """Plain-float copy of a gains dict (for JSON): floats, or lists of 4 for per-joint gains."""
    return {k: (np.asarray(v, float).tolist() if np.ndim(v) else float(v)) for k, v in gains.items()}
