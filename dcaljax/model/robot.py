"""T3KR parameters: Table 1 of the paper plus the documented assumptions of docs/MODEL.md.

Units are SI (m, kg, kg m^2, N m). Every field is a pytree leaf, so a robot can be
vmapped over (e.g. a batch of geometries) or differentiated with respect to.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ..rules import FINITE, NON_NEGATIVE, POSITIVE, broken, first_broken

G0 = 9.81  # gravity acceleration g (m/s^2), as in the paper

# Fields that must be strictly positive / non-negative when given as concrete numbers.
_POSITIVE = ("L", "l", "m_r", "m_f", "m_n", "I_r", "R", "r", "L_rG", "g", "tau_max", "gear_ratio")
_NON_NEGATIVE = ("I_act", "i_ip")


@dataclasses.dataclass(frozen=True)
class T3KR:
    """The T3KR Delta-like parallel robot (4 chains, articulated nacelle).

    Table 1: L rear-arm length, l forearm length, m_r rear-arm mass, m_f forearm mass,
    m_n nacelle mass, I_act actuator inertia, I_r rear-arm inertia.
    Assumptions (docs/MODEL.md): R base radius, r platform attachment radius
    (nacelle central link length m = sqrt(2) r), alpha0 angle of chain 1,
    L_rG rear-arm centre of gravity (uniform rod: L/2), i_ip platform inertia for psi,
    tau_max motor-side torque limit (paper: 28.9 N m), gear_ratio N of the reducer
    between motor and rear arm (joint-side limit N * tau_max).
    """

    L: Any = 0.400
    l: Any = 0.900
    m_r: Any = 3.28
    m_f: Any = 0.8
    m_n: Any = 5.68
    I_act: Any = 0.000969
    I_r: Any = 0.173723
    R: Any = 0.30
    r: Any = 0.10
    alpha0: Any = math.pi / 4
    L_rG: Any = 0.200
    i_ip: Any = 0.03
    g: Any = G0
    tau_max: Any = 28.9
    gear_ratio: Any = 20.0

    def __post_init__(self):
        """ValueError naming the field for a string, a bool, a non-numeric value, a non-finite
        one (alpha0 included) or one outside its domain; tracers and None (a pytree spec
        such as vmap's in_axes) are let through."""
        for name in _FIELDS:
            v = getattr(self, name)
            if v is None or isinstance(v, jax.core.Tracer):
                continue
            kind = getattr(getattr(v, "dtype", None), "kind", None)
            if (
                isinstance(v, (bool, str, bytes))
                or kind in ("b", "U", "S", "O")
                or (kind is None and not isinstance(v, (int, float, list, tuple)))
            ):
                raise ValueError(f"T3KR.{name} must be a real number, got {v!r}")
            try:
                a = np.asarray(v, float)
            except (TypeError, ValueError, OverflowError):
                raise ValueError(f"T3KR.{name} must be a real number, got {v!r}") from None
            domain = "positive" if name in _POSITIVE else "non-negative" if name in _NON_NEGATIVE else None
            if first_broken(RULES[name], a) is not None:
                raise ValueError(f"T3KR.{name} must be finite{' and ' + domain if domain else ''}, got {v!r}")

    # Derived quantities of eq. (7)-(8).
    @property
    def m_ip0(self):
        """Platform mass without payload: m_n + 4 m_f/2 (kg)."""
        return self.m_n + 2.0 * self.m_f

    @property
    def m_req(self):
        """m_req = m_r L_rG + L m_f/2 (kg m), eq. (8)."""
        return self.m_r * self.L_rG + self.L * self.m_f / 2.0

    @property
    def I_arm(self):
        """I_arm = I_act + I_r + (m_f/2) L^2 (kg m^2), one diagonal entry of eq. (8)."""
        return self.I_act + self.I_r + self.m_f / 2.0 * self.L**2

    @property
    def tau_limit(self):
        """Joint-side torque limit N * tau_max (N m)."""
        return self.gear_ratio * self.tau_max

    def replace(self, **kw) -> "T3KR":
        return dataclasses.replace(self, **kw)

    def astype(self, dtype) -> "T3KR":
        """The same robot with every field an array of `dtype` (e.g. jnp.float32)."""
        return jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype), self)


_FIELDS = tuple(f.name for f in dataclasses.fields(T3KR))
# Every field's domain (rules.Rule), behind both T3KR's check and `out_of_domain` (traced).
RULES = {
    n: (FINITE,) + ((POSITIVE,) if n in _POSITIVE else (NON_NEGATIVE,) if n in _NON_NEGATIVE else ()) for n in _FIELDS
}


def out_of_domain(robot: T3KR):
    """The traced twin of T3KR's check (the same `RULES`): True where a field (e.g. one a fit or a
    vmap traces) is outside its domain, so that `simulate` flags the run as diverged."""
    return jnp.any(jnp.stack([broken(RULES[n], getattr(robot, n)) for n in _FIELDS]))


def _flatten(rb):
    return tuple(getattr(rb, n) for n in _FIELDS), None


def _unflatten(_, leaves):
    obj = object.__new__(T3KR)  # bypass validation: leaves may be tracers or placeholders
    for n, v in zip(_FIELDS, leaves):
        object.__setattr__(obj, n, v)
    return obj


jax.tree_util.register_pytree_node(T3KR, _flatten, _unflatten)
