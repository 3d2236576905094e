"""Standard DCAL, eq. (12) with adaptation eq. (4).

tau = W_u m_hat + I_arm qdd_d + g M_r cos q_d + Lambda_p e + Lambda_v e_v + sigma ||e||^2 e_v.
Gains (Table 2): Lambda_p, Lambda_v, lam (lambda of e_v = de + lambda e), sigma, K.
"""

import jax.numpy as jnp

from .base import Controller, adapt, errors, feedforward

GAINS = ("Lambda_p", "Lambda_v", "lam", "sigma", "K")


def init(gains, model, ref0):
    return {"m_hat": jnp.asarray(model.m_hat0, ref0.q.dtype)}


def feedback(g, e, e_v):
    return g["Lambda_p"] * e + g["Lambda_v"] * e_v + g["sigma"] * jnp.sum(e * e) * e_v


def step(gains, state, meas, ref, model, dt):
    e, _, e_v = errors(ref, meas, gains["lam"])
    tau = feedforward(ref, state["m_hat"]) + feedback(gains, e, e_v)
    return tau, {"m_hat": adapt(state["m_hat"], gains["K"], ref, e_v, dt)}


def log(gains, state):
    one = jnp.ones(4, state["m_hat"].dtype)
    return {"m_hat": state["m_hat"], "Lambda_p": gains["Lambda_p"] * one, "Lambda_v": gains["Lambda_v"] * one}


def make(exact_sign=False):
    return Controller(init, step, log)
