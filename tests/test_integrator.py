"""The simulator's own integrator, `plant.rk4` on the Cartesian plant of `simulate`
(platform state (X, Xdot), eq. (1)/(9) multiplied by K^T): energy conservation with zero
torque and fourth-order convergence shown by halving the step."""

from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.sim.plant import rk4 as _rk4

X0 = jnp.array([0.05, -0.04, -0.80, 0.0])  # inside the workspace
XD0 = jnp.array([0.1, 0.05, 1.8, -0.2])  # tossed upward: stays inside for 0.3 s (test_dynamics.py)


@pytest.fixture(scope="module")
def flight(robot, m_tp):
    """jit: n RK4 steps of size dt of the zero-torque (or constant-torque) Cartesian plant, as
    `simulate` steps it: `_rk4(f, X, Xd, dt)` with f = cartesian_forward_dynamics. Returns the
    states (n + 1, 8) and the Cartesian energy along them."""

    @partial(jax.jit, static_argnums=0)
    def run(n, dt, tau):
        f = lambda X, Xd: dj.cartesian_forward_dynamics(robot, X, Xd, tau, m_tp)

        def step(c, _):
            c = _rk4(f, *c, dt)
            return c, jnp.concatenate(c)

        _, ys = jax.lax.scan(step, (X0, XD0), None, length=n)
        ys = jnp.concatenate([jnp.concatenate([X0, XD0])[None], ys])
        return ys, jax.vmap(lambda y: dj.cartesian_energy(robot, y[:4], y[4:], m_tp))(ys)

    return run


@pytest.mark.slow
def test_cartesian_energy_conserved_without_torque(flight, workspace, robot, m_tp):
    """tau = 0: cartesian_energy is constant along 0.3 s of `_rk4` at dt = 0.4 ms. The drift
    (measured 3e-13 of the initial kinetic energy, 18.5 J) is held to 1e-10 of it: an
    integrator of lower order, or a plant term that is not conservative (a wrong velocity-product
    term K^T I Kdot Xd), drifts far more over this flight."""
    ys, E = flight(750, 4e-4, jnp.zeros(4))
    assert np.all(workspace(ys[:, :4]))
    kinetic = float(dj.cartesian_energy(robot, X0, XD0, m_tp) - dj.cartesian_energy(robot, X0, 0 * XD0, m_tp))
    assert np.ptp(np.asarray(ys[:, 2])) > 0.1 and np.max(np.abs(ys[:, 4:])) > 1.0  # it really moved
    drift = float(np.max(np.abs(E - E[0])))
    assert kinetic > 10.0 and drift < 1e-10 * kinetic, (drift, kinetic)


@pytest.mark.slow
@pytest.mark.parametrize("torque", [0.0, 15.0])
def test_rk4_is_fourth_order(flight, torque):
    """Global error at T = 0.2 s against a run at dt/16 for dt = 2, 1, 0.5 ms: each halving divides
    it by 2^4 = 16 (measured 14.9-16.0; accepted 12-20: a scheme of order 3 gives 8, of order 2 gives 4)."""
    tau = torque * jnp.array([1.0, -1.0, 0.5, -0.5])
    T, dts = 0.2, (2e-3, 1e-3, 5e-4)
    ref, _ = flight(int(round(T / (dts[-1] / 16))), dts[-1] / 16, tau)
    errs = []
    for dt in dts:
        ys, _ = flight(int(round(T / dt)), dt, tau)
        errs.append(float(np.max(np.abs(np.asarray(ys[-1]) - np.asarray(ref[-1])))))
    ratios = [errs[i] / errs[i + 1] for i in range(len(errs) - 1)]
    assert errs[-1] > 1e-13, errs  # above round-off, so the ratios mean something
    assert all(12 < r < 20 for r in ratios), (errs, ratios)


@pytest.mark.slow
def test_friction_dissipates_what_the_power_balance_says(robot, m_tp, workspace):
    """Zero torque, viscous and Coulomb joint friction Gamma_d (eq. 1) on: the energy falls, and
    E(T) - E(0) = -int qd . Gamma_d(qd) dt along the `_rk4` flight (trapezoid rule on the 0.4 ms
    samples; measured agreement 2e-6 of the 9 J dissipated, held to 1e-3). Friction of the wrong
    sign gives E(T) - E(0) = +W instead of -W."""
    visc, coul = jnp.array([0.8, 1.2, 0.5, 1.0]), jnp.array([2.0, 1.0, 3.0, 1.5])
    dt, n = 4e-4, 750

    @jax.jit
    def run():
        f = lambda X, Xd: dj.cartesian_forward_dynamics(robot, X, Xd, jnp.zeros(4), m_tp, viscous=visc, coulomb=coul)
        step = lambda c, _: (c := _rk4(f, *c, dt), jnp.concatenate(c))
        ys = jnp.concatenate([jnp.concatenate([X0, XD0])[None], jax.lax.scan(step, (X0, XD0), None, length=n)[1]])
        E = jax.vmap(lambda y: dj.cartesian_energy(robot, y[:4], y[4:], m_tp))(ys)
        qd = jax.vmap(lambda y: dj.ik_derivatives(robot, y[:4], y[4:])[1])(ys)
        return ys, E, jnp.sum(qd * dj.model.dynamics.friction(qd, visc, coul), -1)

    ys, E, P = (np.asarray(a) for a in run())
    assert np.all(workspace(ys[:, :4]))
    W = float(np.sum(0.5 * (P[1:] + P[:-1])) * dt)  # work done against friction (J)
    assert W > 1.0 and np.all(P >= 0)
    assert E[-1] < E[0]
    assert abs((E[-1] - E[0]) + W) < 1e-3 * W, (E[-1] - E[0], W)
