"""The control-law interface (Optax-style pair of pure functions) and shared pieces.

A law is `Controller(init, step, log)`:
  init(gains, model, ref0) -> state
  step(gains, state, meas, ref, model, dt) -> (tau, state)
  log(gains, state) -> {"m_hat", "Lambda_p", "Lambda_v"}   (what the figures plot)
Adaptive states are integrated by forward Euler at the control period dt.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp

from ...model.reference import Ref  # noqa: F401 -- the desired motion a law is given


class Controller(NamedTuple):
    init: Callable
    step: Callable
    log: Callable


class Model(NamedTuple):
    """What the controller knows: I_arm (4,) (off by the scenario's error), g m_req (4,) and
    the initial mass estimate m_hat(0) (kg; the paper's is 0)."""

    I_arm: jnp.ndarray
    g_m_req: jnp.ndarray
    m_hat0: jnp.ndarray


class Meas(NamedTuple):
    """Measured joint positions (noisy) and their velocity estimate."""

    q: jnp.ndarray
    qd: jnp.ndarray


def sgn(x, eps, exact: bool = False):
    """sgn(x); smooth surrogate tanh(x/eps) unless `exact` (eps in the units of x)."""
    return jnp.sign(x) if exact else jnp.tanh(x / eps)


def errors(ref: Ref, meas: Meas, lam):
    """e = q_d - q, its derivative and e_v = de + lam e."""
    e = ref.q - meas.q
    de = ref.qd - meas.qd
    return e, de, de + lam * e


def feedforward(ref: Ref, m_hat):
    """W_u(q_d, qd_d, qdd_d) m_hat + I_arm qdd_d + g M_r cos q_d (first terms of eq. 12-14)."""
    return ref.W * m_hat + ref.ff


def adapt(m_hat, K, ref: Ref, s, dt):
    """Forward-Euler step of the adaptation law m_hat' = K W_u^T s (eq. 4), s the combined error.
    A per-joint K (4,) weighs each joint's term: m_hat' = W_u^T (K s)."""
    if jnp.ndim(K) == 0:
        return m_hat + dt * K * jnp.dot(ref.W, s)
    return m_hat + dt * jnp.dot(ref.W, K * s)
