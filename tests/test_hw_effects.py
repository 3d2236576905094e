"""The size of each hardware effect, pinned by a hand computation on the simulator's own plant
(`dcaljax.sim.plant`): each test fails when its effect is wrong or missing.

Encoder: the measurement sits on the grid of one count of the motor encoder seen behind the
gear ratio, 2 pi / (counts N). Joint damping: over one step the energy of the free two-mass
plant falls by the power c |thetad - qd|^2 the damper dissipates. Current loop: a step of the
command reaches 1 - exp(-2 pi f t). Delay: a command reaches the joints exactly d periods later.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.model.dynamics import platform_mass, two_mass_energy
from dcaljax.model.kinematics import chain_constants, chain_rates, chain_state
from dcaljax.sim.plant import PlantState, make_plant, measure, plant_init, plant_step
from dcaljax.sim.scenarios import DELAY_MAX, HW_OFF

M_TP = 7.28


def plant(robot, dt=4e-4, n_sub=1, **hw):
    """The plant of S1 with the hardware fields `hw` (the others absent), friction off."""
    sc = dj.scenario("S1", **hw)
    return make_plant(robot, sc, chain_constants(robot, jnp.float64), jnp.asarray(dt), n_sub)


@pytest.mark.slow
def test_encoder_quantum_is_one_count_behind_the_gear_ratio(robot):
    """q_m = round(q / quantum) quantum with quantum = 2 pi / (counts N): on the grid, within
    half a quantum of q; a quantum without N (20x coarser) leaves most samples off this grid."""
    counts = 2.0**17
    P = plant(robot, encoder_counts=counts)
    quantum = 2 * np.pi / (counts * robot.gear_ratio)
    q = jax.random.uniform(jax.random.key(0), (1000, 4), minval=-1.0, maxval=1.0)
    qm = np.asarray(jax.vmap(lambda x: measure(P, x, PlantState(), jnp.zeros(4)))(q))
    steps = qm / quantum
    np.testing.assert_allclose(steps, np.round(steps), rtol=0, atol=1e-6)
    err = np.abs(qm - np.asarray(q))
    assert np.max(err) <= quantum / 2 * (1 + 1e-9)
    assert np.mean(err) > quantum / 8  # the counts really quantise (uniform error: mean quantum / 4)
    off = P._replace(sc=P.sc._replace(encoder_counts=jnp.asarray(0.0)))  # counts 0: no quantisation
    np.testing.assert_array_equal(np.asarray(measure(off, q[0], PlantState(), jnp.zeros(4))), np.asarray(q[0]))


def test_rotor_encoder_reads_theta(robot):
    """On two-mass joints the encoder reads the rotor angle theta (plus noise), not the link q."""
    P = plant(robot, joint_stiffness=5e4, I_act_motor_side=1.0)
    q, theta, nk = jnp.array([0.1, 0.2, 0.3, 0.4]), jnp.array([0.11, 0.19, 0.32, 0.41]), jnp.full(4, 1e-5)
    np.testing.assert_array_equal(np.asarray(measure(P, q, PlantState(theta=theta), nk)), np.asarray(theta + nk))


@pytest.mark.slow
@pytest.mark.parametrize("c", [6.0, 60.0])
def test_joint_damping_dissipates_c_times_slip_squared(robot, c):
    """No torque, no friction: E(dt) - E(0) = -c int |thetad - qd|^2 dt (trapezoid over a step
    short against the joint mode, 1e-5 s); without the damper the energy would not move."""
    k, dt = 5e4, 1e-5
    P = plant(robot, dt=dt, joint_stiffness=k, joint_damping=c, I_act_motor_side=1.0)
    X = jnp.array([0.02, -0.01, -0.75, 0.0])
    Xd = jnp.array([0.3, -0.2, 0.1, 0.0])
    q = dj.inverse_kinematics(robot, X)
    s = PlantState(theta=q + jnp.array([2e-3, -1e-3, 1.5e-3, -2e-3]), thetad=jnp.array([1.0, -0.5, 0.3, 0.8]))
    ch = P.ch
    Xn, Xdn, sn, _ = plant_step(P, X, Xd, chain_state(ch, X), s, jnp.zeros(4), platform_mass(robot, M_TP, jnp.float64))
    E = lambda X, Xd, s: float(two_mass_energy(robot, X, Xd, s.theta, s.thetad, M_TP, k, P.J_m, P.I_l))
    slip2 = lambda X, Xd, s: float(jnp.sum((s.thetad - chain_rates(ch, chain_state(ch, X), Xd)[0]) ** 2))
    dissipated = c * dt * 0.5 * (slip2(X, Xd, s) + slip2(Xn, Xdn, sn))
    assert dissipated > 1e-6 * c  # J: the joints really slip
    np.testing.assert_allclose(E(X, Xd, s) - E(Xn, Xdn, sn), dissipated, rtol=1e-3)


@pytest.mark.slow
def test_current_loop_step_response(robot):
    """A step of the command from rest: the joints see u (1 - exp(-2 pi f t_k)) at t_k, 63 % of
    the step after one time constant 1 / (2 pi f)."""
    f, dt = 1000.0, 4e-4
    P = plant(robot, dt=dt, torque_bw_hz=f)
    u = jnp.array([10.0, -20.0, 5.0, 1.0])
    s, X, Xd = PlantState(tau_a=jnp.zeros(4)), jnp.array([0.0, 0.0, -0.8, 0.0]), jnp.zeros(4)
    seen = []
    for _ in range(4):
        _, _, s, tau_j = plant_step(P, X, Xd, chain_state(P.ch, X), s, u, platform_mass(robot, M_TP, jnp.float64))
        seen.append(np.asarray(tau_j))
    t = np.arange(4) * dt
    np.testing.assert_allclose(np.array(seen), np.outer(1 - np.exp(-2 * np.pi * f * t), u), rtol=1e-12, atol=1e-12)
    tau_c = 1 / (2 * np.pi * f)
    np.testing.assert_allclose(np.asarray(s.tau_a), u * (1 - np.exp(-4 * dt / tau_c)), rtol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("d", [0, 1, 3, DELAY_MAX])
def test_torque_buffer_delays_exactly_d_samples(robot, d):
    """An impulse of the command at step 0 reaches the joints at step d exactly, nothing before."""
    P = plant(robot, delay_steps=d)
    X, Xd = jnp.array([0.0, 0.0, -0.8, 0.0]), jnp.zeros(4)
    s = PlantState(buf=jnp.zeros((DELAY_MAX, 4)))
    pulse = jnp.array([1.0, 2.0, 3.0, 4.0])
    seen = []
    for k in range(DELAY_MAX + 2):
        _, _, s, tau_j = plant_step(
            P,
            X,
            Xd,
            chain_state(P.ch, X),
            s,
            pulse if k == 0 else jnp.zeros(4),
            platform_mass(robot, M_TP, jnp.float64),
        )
        seen.append(np.asarray(tau_j))
    want = np.zeros((DELAY_MAX + 2, 4))
    want[d] = np.asarray(pulse)
    np.testing.assert_array_equal(np.array(seen), want)


@pytest.mark.slow
def test_plant_starts_holding_the_platform(robot):
    """At rest the buffer and the current loop hold the torque that holds the platform, and the
    springs are wound by it: theta - q = hold / k."""
    k = 5e4
    P = plant(robot, delay_steps=2, torque_bw_hz=1000.0, joint_stiffness=k, I_act_motor_side=1.0)
    X0 = jnp.array([0.0, 0.0, -0.8, 0.0])
    s, div = plant_init(P, X0, jnp.zeros(4), M_TP)
    hold = np.asarray(
        M_TP * dj.cartesian_regressor(robot, X0, jnp.zeros(4))
        + robot.g * robot.m_req * jnp.cos(dj.inverse_kinematics(robot, X0))
    )
    np.testing.assert_allclose(np.asarray(s.tau_a), hold, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(s.buf), np.broadcast_to(hold, (DELAY_MAX, 4)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(s.theta - dj.inverse_kinematics(robot, X0)), hold / k, rtol=1e-9)
    assert not bool(div) and HW_OFF["delay_steps"] == 0
