"""Gains <-> unconstrained parameters u (log space), with an optional box and a tuned subset.

Each tuned gain g_k > 0 of Table 2 is mapped to one real u_k:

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

from dcaljax import controllers as ctl


class GainSpace(NamedTuple):
    """controller name; names tuned (order of u); base full gains as ((name, value), ...);
    bounds ((lo, hi) or None per tuned name)."""
    controller: str
    names: tuple
    base: tuple
    bounds: tuple

    @property
    def size(self) -> int:
        return len(self.names)

    def base_gains(self) -> dict:
        return dict(self.base)


def make_space(controller: str, base: dict | None = None, tune=None, bounds=None, box: float | None = None) -> GainSpace:
    """The parameter space of law `controller`.

    base: full gains (default Table 2); tune: names to tune (default all, eps included);
    bounds: {name: (lo, hi)} boxes; box: a factor F giving [g0/F, g0 F] to every tuned gain
    without an explicit bound. ValueError on unknown names, a tuned gain <= 0, bad boxes.
    """
    ctl.check_name(controller)
    base = dict(ctl.paper_gains(controller) if base is None else base)
    ctl.validate_gains(controller, base)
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
    out = []
    for k in names:
        g0 = float(base[k])
        if not g0 > 0:
            raise ValueError(f"tuned gain {k} must be positive (log space), got {g0!r}")
        b = bounds.get(k, (g0 / box, g0 * box) if box else None)
        if b is not None:
            lo, hi = float(b[0]), float(b[1])
            if not (0 < lo < hi < math.inf):
                raise ValueError(f"bounds of {k} must satisfy 0 < lo < hi < inf, got {b!r}")
            if not lo < g0 < hi:
                raise ValueError(f"gain {k} = {g0!r} lies outside its bounds ({lo!r}, {hi!r})")
            b = (lo, hi)
        out.append(b)
    return GainSpace(controller, tuple(names), tuple((k, float(base[k])) for k in law), tuple(out))


def to_params(space: GainSpace, gains: dict) -> np.ndarray:
    """u (n,) float64 of the tuned gains of `gains` (inverse of `from_params`)."""
    u = []
    for k, b in zip(space.names, space.bounds):
        lg = math.log(float(gains[k]))
        if b is None:
            u.append(lg)
        else:
            s = (lg - math.log(b[0])) / (math.log(b[1]) - math.log(b[0]))
            if not 0 < s < 1:
                raise ValueError(f"gain {k} = {gains[k]!r} lies outside its bounds {b!r}")
            u.append(math.log(s) - math.log1p(-s))
    return np.asarray(u, np.float64)


def from_params(space: GainSpace, u) -> dict:
    """Full gains dict (jax scalars for the tuned ones) of u (n,); traceable."""
    g = space.base_gains()
    for i, (k, b) in enumerate(zip(space.names, space.bounds)):
        if b is None:
            g[k] = jnp.exp(u[i])
        else:
            llo, lhi = math.log(b[0]), math.log(b[1])
            g[k] = jnp.exp(llo + (lhi - llo) * jax.nn.sigmoid(u[i]))
    return g


def to_floats(gains: dict) -> dict:
    """Plain-float copy of a gains dict (for JSON)."""
    return {k: float(v) for k, v in gains.items()}
