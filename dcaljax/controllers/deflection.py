"""Deflection feedforward for elastic joints (docs/MODEL.md, *Deflection compensation*).

On two-mass joints the encoder reads the rotor, theta = q + tau / k at rest: a law that servoes
theta on q_d leaves the link off by the deflection tau / k, which no gain removes. The wrapper
gives the law the motor-side reference

  q_m,d = q_d + tau_ff / k_hat,    qd_m,d = qd_d + (tau_ff,k - tau_ff,k-1) / (k_hat dt),

tau_ff = W_u m_hat + I_arm qdd_d + g M_r cos q_d the law's own feedforward torque (m_hat its
current estimate), k_hat (gain "k_hat", N m/rad joint side, > 0) the stiffness estimate, to be
tuned with the gains or identified. k_hat = inf gives the wrapped law (to round-off: the same
values reach it, but XLA compiles the larger graph differently, 1 ulp in tau). Everything else
of the law is unchanged; "<law>_defl" is registered for every law with its gains and k_hat.
"""
from types import SimpleNamespace

from .base import Controller, feedforward

K_HAT0 = 5.0e4  # N m/rad: the nominal joint stiffness of S1-hw / S2-hw (scenarios.hardware)


def wrap(law):
    """`law` (a controller module) with its reference shifted by the deflection of its feedforward."""
    def make(exact_sign=False):
        inner = law.make(exact_sign)
        own = lambda gains: {k: v for k, v in gains.items() if k != "k_hat"}

        def shift(gains, state, ref):
            return feedforward(ref, inner.log(own(gains), state)["m_hat"]) / gains["k_hat"]

        def init(gains, model, ref0):
            state = inner.init(own(gains), model, ref0)
            return {"law": state, "shift": shift(gains, state, ref0)}

        def step(gains, state, meas, ref, model, dt):
            d = shift(gains, state["law"], ref)
            ref_m = ref._replace(q=ref.q + d, qd=ref.qd + (d - state["shift"]) / dt)
            tau, law_state = inner.step(own(gains), state["law"], meas, ref_m, model, dt)
            return tau, {"law": law_state, "shift": d}

        return Controller(init, step, lambda gains, state: inner.log(own(gains), state["law"]))

    return SimpleNamespace(GAINS=(*law.GAINS, "k_hat"), make=make)
