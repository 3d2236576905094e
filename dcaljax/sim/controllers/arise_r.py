"""Adaptive RISE, eq. (14), with the adaptation law of the RISE literature: driven by the
filtered error r = de2 + alpha2 e2 (e2 = de + alpha1 e), implemented by integration by
parts so that no acceleration is measured.

  m_hat' = K V^T r,   r = e2' + alpha2 e2
  m_hat(t) = m_hat(t0) + K [V(t)^T e2(t) - V(t0)^T e2(t0)] + K int_t0^t [alpha2 V^T e2 - V'^T e2] ds

V is the adaptation regressor, a function of the reference only:
  "arise_r":  V = W_u(q_d, qd_d, qdd_d)              (the regressor of the feedforward, eq. 11)
  "arise_rd": V = d/dt W_u(q_d, qd_d, qdd_d)         (desired-compensation adaptive RISE of
              Patre et al., whose analysis differentiates the closed loop)
In discrete time (backward differences of V at the control period, sums by forward Euler) the
by-parts form equals m_hat_k = m_hat_k-1 + K V_k-1^T (e2_k - e2_k-1 + dt alpha2 e2_k-1) exactly.
A per-joint K (4,) weighs each joint's term (V^T K e2). `norm=True` divides V by
sqrt(1 + |W_u|^2) (|W_u| in N m/kg): K acts on a normalised regressor (normalised gradient
adaptation), the "_nrm" variants. Gains as "arise"; the feedback part is eq. (14) unchanged.
"""

from types import SimpleNamespace

import jax.numpy as jnp

from .base import Controller, errors, feedforward, sgn

GAINS = ("alpha1", "alpha2", "Ks", "beta", "K", "eps")


def init(gains, model, ref0):
    z = jnp.zeros_like(ref0.q)
    s = jnp.zeros((), ref0.q.dtype)
    return {
        "m_hat": jnp.asarray(model.m_hat0, ref0.q.dtype),
        "m_int": s,
        "V0e2_0": s,
        "integral": z,
        "e2_0": z,
        "W_prev": ref0.W,
        "V_prev": jnp.zeros_like(ref0.W),
        "started": jnp.zeros((), bool),
    }


def log(gains, state):
    one = jnp.ones_like(state["integral"])
    return {
        "m_hat": state["m_hat"],
        "Lambda_p": (gains["Ks"] + 1) * gains["alpha1"] * one,
        "Lambda_v": (gains["Ks"] + 1) * one,
    }


def regressor(derivative: bool, norm: bool):
    """V(ref, W_prev, started, dt): the adaptation regressor of the variant."""

    def V(ref, W_prev, started, dt):
        v = jnp.where(started, (ref.W - W_prev) / dt, 0.0) if derivative else ref.W
        return v / jnp.sqrt(1.0 + jnp.sum(ref.W * ref.W)) if norm else v

    return V


def make_variant(derivative: bool, norm: bool = False):
    reg = regressor(derivative, norm)

    def make(exact_sign=False):
        def step(gains, state, meas, ref, model, dt):
            _, _, e2 = errors(ref, meas, gains["alpha1"])
            st = state["started"]
            e2_0 = jnp.where(st, state["e2_0"], e2)  # e2(t0) is the first measured e2
            V = reg(ref, state["W_prev"], st, dt)
            V_prev = jnp.where(st, state["V_prev"], V)
            K, a2 = gains["K"], gains["alpha2"]
            VKe2 = jnp.dot(V, K * e2)  # V^T K e2 (K scalar or per joint)
            V0e2_0 = jnp.where(st, state["V0e2_0"], VKe2)
            m_int = state["m_int"] - jnp.dot(V - V_prev, K * e2)  # - int V'^T K e2
            m_hat = model.m_hat0 + (VKe2 - V0e2_0) + m_int
            ks1 = gains["Ks"] + 1
            tau = feedforward(ref, m_hat) + ks1 * (e2 - e2_0) + state["integral"]
            integral = state["integral"] + dt * (ks1 * a2 * e2 + gains["beta"] * sgn(e2, gains["eps"], exact_sign))
            return tau, {
                "m_hat": m_hat,
                "m_int": m_int + dt * jnp.dot(V, K * a2 * e2),
                "V0e2_0": V0e2_0,
                "integral": integral,
                "e2_0": e2_0,
                "W_prev": ref.W,
                "V_prev": V,
                "started": jnp.ones((), bool),
            }

        return Controller(init, step, log)

    return make


make = make_variant(derivative=False)


def _law(derivative, norm):
    return SimpleNamespace(GAINS=GAINS, make=make_variant(derivative, norm))


# Registered names (dcaljax.sim.controllers): V = W_u or its derivative, plain or normalised.
VARIANTS = {
    "arise_r": _law(False, False),
    "arise_rd": _law(True, False),
    "arise_r_nrm": _law(False, True),
    "arise_rd_nrm": _law(True, True),
}
