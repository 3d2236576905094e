"""Simulation scenarios: S1 (payload changes, 4.2 G) and S2 (speed, 9 G) of paper Section 4.2."""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .robot import G0
from .trajectory import PAYLOADS


class Scenario(NamedTuple):
    """Operating conditions of one run (a pytree: stack scenarios to vmap over them).

    a_max () m/s^2 maximum acceleration of the reference; payloads (8,) kg object masses;
    I_arm_error () relative error of the controller's I_arm (I_hat = (1 + err) I_arm);
    noise_std () rad, white noise on measured joint positions; vel_tau () s, time constant
    of the first-order filter on the backward-difference velocity (0: none);
    viscous, coulomb (4,) unmodelled friction Gamma_d (N m s/rad, N m); tau_dist (4,) constant
    torque disturbance (N m); saturate () 1 to clip torques at the joint-side limit;
    m_hat0 () kg, the controller's initial platform-mass estimate (paper: 0).
    """
    a_max: jax.Array
    payloads: jax.Array
    I_arm_error: jax.Array
    noise_std: jax.Array
    vel_tau: jax.Array
    viscous: jax.Array
    coulomb: jax.Array
    tau_dist: jax.Array
    saturate: jax.Array
    m_hat0: jax.Array


NOISE_STD = 1e-5  # rad; docs/MODEL.md


def make_scenario(a_max, payloads=PAYLOADS, I_arm_error=0.10, noise_std=NOISE_STD, vel_tau=0.0,
                  viscous=0.0, coulomb=0.0, tau_dist=0.0, saturate=False, m_hat0=0.0, dtype=None) -> Scenario:
    dtype = dtype or jnp.result_type(float)
    f = lambda v, shape=(): jnp.broadcast_to(jnp.asarray(v, dtype), shape)
    return Scenario(f(a_max), f(payloads, (8,)), f(I_arm_error), f(noise_std), f(vel_tau), f(viscous, (4,)),
                    f(coulomb, (4,)), f(tau_dist, (4,)), f(float(saturate)), f(m_hat0))


_NAMED = {"S1": dict(a_max=4.2 * G0), "S2": dict(a_max=9.0 * G0)}
NAMES = tuple(_NAMED)


def scenario(name: str, **overrides) -> Scenario:
    """The paper's scenarios: "S1" (4.2 G) and "S2" (9 G), 10 % I_arm error, noisy joints."""
    if name not in _NAMED:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(NAMES)}")
    return make_scenario(**{**_NAMED[name], **overrides})


def stack(scenarios) -> Scenario:
    """Stack a sequence of scenarios into one batched Scenario (leading axis)."""
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *scenarios)


def validate(sc: Scenario) -> Scenario:
    """ValueError for non-finite fields or negative std, masses, friction (concrete values only)."""
    for name, v in zip(Scenario._fields, sc):
        if isinstance(v, jax.core.Tracer):
            continue
        a = np.asarray(v)
        if not np.all(np.isfinite(a)):
            raise ValueError(f"scenario field {name} is not finite: {a}")
        if name in ("a_max", "payloads", "noise_std", "vel_tau", "viscous", "coulomb", "m_hat0") and np.any(a < 0):
            raise ValueError(f"scenario field {name} must be non-negative: {a}")
        if name == "I_arm_error" and np.any(a <= -1):
            raise ValueError(f"scenario I_arm_error must be > -1 (a positive inertia): {a}")
    return sc
