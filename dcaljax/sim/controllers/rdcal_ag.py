"""RDCAL-AG, the proposed law: eq. (13) with adaptive gains eq. (6) and (11), adaptation eq. (4).

Lambda_p(t) = Lambda_p_bar |eta_p| + Lambda_pm,  eta_p' = tanh(e) - eta_p     (6)
Lambda_v(t) = Lambda_v_bar |eta_v| + Lambda_vm,  eta_v' = tanh(e_v) - eta_v   (11)
tau = W_u m_hat + I_arm qdd_d + g M_r cos q_d + Lambda_p(t) e + Lambda_v(t) e_v
      + sigma ||e||^2 e_v + beta sgn(e_v)                                      (13)
Element-wise |eta| (diagonal gain matrices). eps is the width of the smooth sign.
"""

import jax.numpy as jnp

from .base import Controller, adapt, errors, feedforward, sgn

GAINS = ("Lambda_pm", "Lambda_p_bar", "Lambda_vm", "Lambda_v_bar", "lam", "sigma", "K", "beta", "eps")


def init(gains, model, ref0):
    z = jnp.zeros_like(ref0.q)
    return {"m_hat": jnp.asarray(model.m_hat0, ref0.q.dtype), "eta_p": z, "eta_v": z}


def adaptive_gains(g, state):
    return (
        g["Lambda_p_bar"] * jnp.abs(state["eta_p"]) + g["Lambda_pm"],
        g["Lambda_v_bar"] * jnp.abs(state["eta_v"]) + g["Lambda_vm"],
    )


def log(gains, state):
    Lp, Lv = adaptive_gains(gains, state)
    return {"m_hat": state["m_hat"], "Lambda_p": Lp, "Lambda_v": Lv}


def make(exact_sign=False):
    def step(gains, state, meas, ref, model, dt):
        e, _, e_v = errors(ref, meas, gains["lam"])
        Lp, Lv = adaptive_gains(gains, state)
        tau = (
            feedforward(ref, state["m_hat"])
            + Lp * e
            + Lv * e_v
            + gains["sigma"] * jnp.sum(e * e) * e_v
            + gains["beta"] * sgn(e_v, gains["eps"], exact_sign)
        )
        new = {
            "m_hat": adapt(state["m_hat"], gains["K"], ref, e_v, dt),
            "eta_p": state["eta_p"] + dt * (jnp.tanh(e) - state["eta_p"]),
            "eta_v": state["eta_v"] + dt * (jnp.tanh(e_v) - state["eta_v"]),
        }
        return tau, new

    return Controller(init, step, log)
