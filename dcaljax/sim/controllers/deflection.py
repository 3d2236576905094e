"""Deflection feedforward for elastic joints (docs/MODEL.md, *Deflection compensation*).

On two-mass joints the encoder reads the rotor, theta = q + tau / k at rest: a law that servoes
theta on q_d leaves the link off by the deflection tau / k, which no gain removes. The wrapper
gives the law the motor-side reference

  q_m,d = q_d + tau_ff / k_hat,    qd_m,d = qd_d + [(W_u,k - W_u,k-1) m_hat + ff_k - ff_k-1] / (k_hat dt),

tau_ff = W_u m_hat + ff, ff = I_arm qdd_d + g M_r cos q_d, the law's own feedforward torque (m_hat
its current estimate; the rate follows the reference with m_hat held, so that the estimate's
step-to-step jitter is not differentiated), k_hat (gain "k_hat", N m/rad joint side, > 0) the
stiffness estimate, to be tuned with the gains or identified. k_hat = inf gives the wrapped law (to round-off: the same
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

        def m_hat(gains, state):
            return inner.log(own(gains), state)["m_hat"]

        def init(gains, model, ref0):
            state = inner.init(own(gains), model, ref0)
            return {"law": state, "W": ref0.W, "ff": ref0.ff}

        def step(gains, state, meas, ref, model, dt):
            m = m_hat(gains, state["law"])
            d = feedforward(ref, m) / gains["k_hat"]
            dd = ((ref.W - state["W"]) * m + (ref.ff - state["ff"])) / (gains["k_hat"] * dt)  # m_hat held
            tau, law_state = inner.step(
                own(gains), state["law"], meas, ref._replace(q=ref.q + d, qd=ref.qd + dd), model, dt
            )
            return tau, {"law": law_state, "W": ref.W, "ff": ref.ff}

        return Controller(init, step, lambda gains, state: inner.log(own(gains), state["law"]))

    return SimpleNamespace(GAINS=(*law.GAINS, "k_hat"), make=make)
