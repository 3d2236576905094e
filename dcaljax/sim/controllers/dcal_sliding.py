"""DCAL with the sliding term alone, the Fig. 11 ablation: eq. (12) + beta sgn(e_v).

Gains: those of DCAL plus beta (N m) and eps, the width of the smooth sign tanh(x/eps).
"""

from . import dcal
from .base import Controller, adapt, errors, feedforward, sgn

GAINS = dcal.GAINS + ("beta", "eps")


def make(exact_sign=False):
    def step(gains, state, meas, ref, model, dt):
        e, _, e_v = errors(ref, meas, gains["lam"])
        tau = (
            feedforward(ref, state["m_hat"])
            + dcal.feedback(gains, e, e_v)
            + gains["beta"] * sgn(e_v, gains["eps"], exact_sign)
        )
        return tau, {"m_hat": adapt(state["m_hat"], gains["K"], ref, e_v, dt)}

    return Controller(dcal.init, step, dcal.log)
