"""Adaptive RISE (Bennehar et al., 2018), eq. (14).

tau = W_u m_hat + I_arm qdd_d + g M_r cos q_d + (K_s + 1)(e2(t) - e2(t0))
      + int_t0^t [(K_s + 1) alpha2 e2 + beta sgn(e2)] ds,     e2 = de + alpha1 e.
The paper does not print the adaptation law; we use the desired-compensation form
m_hat' = K W_u(q_d, qd_d, qdd_d)^T e2 (docs/MODEL.md). The integral is a forward-Euler sum.
The adaptation laws of the RISE literature (driven by r = e2' + alpha2 e2) are the options of
arise_r.py; normalised.py gives the normalised-regressor reading.
"""

import jax.numpy as jnp

from .base import Controller, adapt, errors, feedforward, sgn

GAINS = ("alpha1", "alpha2", "Ks", "beta", "K", "eps")


def init(gains, model, ref0):
    z = jnp.zeros_like(ref0.q)
    return {"m_hat": jnp.asarray(model.m_hat0, ref0.q.dtype), "integral": z, "e2_0": z, "started": jnp.zeros((), bool)}


def log(gains, state):
    one = jnp.ones_like(state["integral"])
    return {
        "m_hat": state["m_hat"],
        "Lambda_p": (gains["Ks"] + 1) * gains["alpha1"] * one,
        "Lambda_v": (gains["Ks"] + 1) * one,
    }


def make(exact_sign=False):
    def step(gains, state, meas, ref, model, dt):
        _, _, e2 = errors(ref, meas, gains["alpha1"])
        e2_0 = jnp.where(state["started"], state["e2_0"], e2)  # e2(t0) is the first measured e2
        ks1 = gains["Ks"] + 1
        tau = feedforward(ref, state["m_hat"]) + ks1 * (e2 - e2_0) + state["integral"]
        integral = state["integral"] + dt * (
            ks1 * gains["alpha2"] * e2 + gains["beta"] * sgn(e2, gains["eps"], exact_sign)
        )
        return tau, {
            "m_hat": adapt(state["m_hat"], gains["K"], ref, e2, dt),
            "integral": integral,
            "e2_0": e2_0,
            "started": jnp.ones((), bool),
        }

    return Controller(init, step, log)
