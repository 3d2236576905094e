"""Normalised-gradient reading of the adaptation law (a calibration option, docs/MODEL.md).

  m_hat' = K W_u^T s / (1 + |W_u|^2)     (|W_u| in N m/kg; s = e_v, or e2 for RISE)

instead of eq. (4)'s m_hat' = K W_u^T s: K acts on the regressor normalised by
m^2 = 1 + W_u^T W_u, the standard normalised gradient law of adaptive control. Everything
else of the wrapped law is unchanged; "<law>_nrm" is registered for dcal, arise and rdcal_ag
with the gains of the law (the RISE variants of arise_r.py normalise V themselves).
"""

from types import SimpleNamespace

import jax.numpy as jnp

from . import arise, dcal, rdcal_ag
from .base import Controller


def wrap(law):
    """`law` (a controller module) with K replaced by K / (1 + |W_u|^2) at every step."""

    def make(exact_sign=False):
        inner = law.make(exact_sign)

        def step(gains, state, meas, ref, model, dt):
            g = {**gains, "K": gains["K"] / (1.0 + jnp.sum(ref.W * ref.W))}
            return inner.step(g, state, meas, ref, model, dt)

        return Controller(inner.init, step, inner.log)

    return SimpleNamespace(GAINS=law.GAINS, make=make)


VARIANTS = {f"{n}_nrm": wrap(m) for n, m in (("dcal", dcal), ("arise", arise), ("rdcal_ag", rdcal_ag))}
