"""Hardware options of the MuJoCo T3KR (dcaljax.mujoco.mjcf `hardware=`): two-mass elastic joints,
the rotor inertia N^2 I_act, the current loop as a filter actuator, friction and the constant
torque, each against dcaljax's formulas (docs/MODEL.md, *Hardware plant*)."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.model.dynamics import cartesian_forward_dynamics, platform_mass, two_mass_acceleration
from dcaljax.model.kinematics import chain_constants, chain_state
from dcaljax.mujoco import exact, mjcf, state
from dcaljax.sim.plant import hold_torque

K, C = 5e4, 6.0  # S1-hw's joint stiffness (N m/rad) and damping (N m s/rad)
ELASTIC = dict(joint_stiffness=K, joint_damping=C, I_act_motor_side=1.0)
X0 = np.array([0.05, -0.1, -0.8, 0.0])


def _rotor_inertia(robot):
    return robot.gear_ratio**2 * robot.I_act


@jax.jit
def _two_mass(robot, X, Xd, theta, thetad, u, m_tp, viscous):
    """dcaljax's two-mass plant: (Xdd, thetadd)."""
    ch = chain_constants(robot)
    one = jnp.ones(4)
    return two_mass_acceleration(
        ch, chain_state(ch, X), Xd, theta, thetad, u, (robot.I_arm - robot.I_act) * one,
        _rotor_inertia(robot) * one, K, C, robot.g * robot.m_req * one, platform_mass(robot, m_tp, X.dtype),
        jnp.zeros(4).at[2].set(robot.g), viscous,
    )  # fmt: skip


def test_elastic_joints_match_two_mass_plant(robot):
    """Exact accelerations of the elastic model (rotor bodies, tendon springs) against
    dynamics.two_mass_acceleration at 20 random states, deflections and drive torques: 1e-9 relative."""
    from conftest import sample_poses

    m = mjcf.model(robot, hardware={**ELASTIC, "viscous": 0.3})
    assert (m.nv, m.ntendon, m.neq) == (21, 4, 5)
    d, rng = mujoco.MjData(m), np.random.default_rng(7)
    for X in np.asarray(sample_poses(20, 7)):
        Xd, u, pl = rng.normal(0, 1.5, 4), rng.normal(0, 50, 4), rng.uniform(0, 0.2)
        q, qd = state.joint_motion(robot, X, Xd)
        theta, thetad = q + rng.normal(0, 1e-3, 4), qd + rng.normal(0, 0.5, 4)
        a = exact.forward(robot, m, X, Xd, u, pl, theta, thetad, d=d)
        Xdd, thdd = (np.asarray(v) for v in _two_mass(robot, X, Xd, theta, thetad, u, robot.m_ip0 + pl, 0.3))
        assert np.max(np.abs(a.Xdd - Xdd)) <= 1e-9 * np.max(np.abs(Xdd))
        assert np.max(np.abs(a.thetadd - thdd)) <= 1e-9 * np.max(np.abs(thdd))


def test_static_deflection_under_holding_torque(robot):
    """At rest under the holding torque G(q), the springs deflected by G / k hold the robot (accelerations
    <= 1e-9 of g); undeflected, the arms fall and the rotors accelerate at G / J_m."""
    m = mjcf.model(robot, hardware=ELASTIC)
    hold = np.asarray(hold_torque(robot, X0, robot.m_ip0, jnp.float64))
    q0 = state.joint_motion(robot, X0, np.zeros(4))[0]
    a = exact.forward(robot, m, X0, np.zeros(4), hold, 0.0, theta=q0 + hold / K, thetad=np.zeros(4))
    assert np.max(np.abs(a.Xdd)) <= 1e-9 * robot.g and np.max(np.abs(a.thetadd)) <= 1e-9 * robot.g
    b = exact.forward(robot, m, X0, np.zeros(4), hold, 0.0, theta=q0, thetad=np.zeros(4))
    np.testing.assert_allclose(b.thetadd, hold / _rotor_inertia(robot), rtol=1e-9)
    assert abs(b.Xdd[2]) > 1.0


@pytest.mark.parametrize("k", [2e4, K])
def test_elastic_natural_frequencies(robot, k):
    """The four elastic modes of MuJoCo's linearised model (central differences of its exact accelerations,
    no gravity) against the two-mass modes of diag(M_l(q), J_m) and k [[I, -I], [-I, I]]: 1e-8 relative."""
    m = mjcf.model(robot, hardware={**ELASTIC, "joint_stiffness": k})
    m.opt.gravity[:] = 0.0
    d = mujoco.MjData(m)
    fk = jax.jit(lambda q: dj.forward_kinematics(robot, q))
    q0 = state.joint_motion(robot, X0, np.zeros(4))[0]

    def acc(dq, dth):
        a = exact.forward(robot, m, np.asarray(fk(q0 + dq)), np.zeros(4), np.zeros(4), 0.0, q0 + dth, np.zeros(4), d=d)
        return np.r_[a.qdd, a.thetadd]

    eps, I8 = 1e-6, np.eye(8)
    A = np.column_stack([(acc(*np.split(eps * e, 2)) - acc(*np.split(-eps * e, 2))) / (2 * eps) for e in I8])
    J_m, I_l = _rotor_inertia(robot), robot.I_arm - robot.I_act
    M = np.zeros((8, 8))
    M[:4, :4], M[4:, 4:] = np.asarray(dj.mass_matrix(robot, q0, robot.m_ip0, I_arm=I_l)), J_m * np.eye(4)
    S = np.block([[np.eye(4), -np.eye(4)], [-np.eye(4), np.eye(4)]])
    w2 = np.sort(np.linalg.eigvals(-A).real)[4:]  # four rigid-body modes (w = 0) dropped
    w2_ref = np.sort(np.linalg.eigvals(np.linalg.solve(M, k * S)).real)[4:]
    np.testing.assert_allclose(w2, w2_ref, rtol=1e-8)
    assert 20 < np.sqrt(w2_ref[0]) / (2 * np.pi) < 100  # tens of hertz, as docs/MODEL.md says


def test_damper_and_rotor_inertia(robot):
    """A rotor spinning alone (no deflection) is braked by the damper: thetadd = -c thetad / (N^2 I_act)."""
    m = mjcf.model(robot, hardware=ELASTIC)
    m.opt.gravity[:] = 0.0
    q0 = state.joint_motion(robot, X0, np.zeros(4))[0]
    w = np.array([1e-2, 0.0, 0.0, 0.0])
    a = exact.forward(robot, m, X0, np.zeros(4), np.zeros(4), 0.0, theta=q0, thetad=w)
    np.testing.assert_allclose(a.thetadd, -C * w / _rotor_inertia(robot), rtol=1e-9, atol=1e-12)


def test_rigid_rotor_friction_and_disturbance(robot):
    """Rigid joints with the rotor behind the reducer (armature N^2 I_act), viscous friction (joint
    damping) and a constant torque (the drive's bias) against eq. (9) with I_arm = I_l + N^2 I_act,
    Gamma_d = f_v qd, tau - tau_d: 1e-9 relative."""
    from conftest import sample_poses

    f_v, tau_d = np.array([0.5, 1.0, 1.5, 2.0]), np.array([3.0, -2.0, 1.0, 4.0])
    m = mjcf.model(robot, "paper", hardware=dict(I_act_motor_side=1.0, viscous=f_v, tau_dist=tau_d))
    assert m.nv == 17
    I_eff = robot.I_arm - robot.I_act + _rotor_inertia(robot)
    rng = np.random.default_rng(8)
    for X in np.asarray(sample_poses(10, 8)):
        Xd, tau = rng.normal(0, 1.5, 4), rng.normal(0, 100, 4)
        a = exact.forward(robot, m, X, Xd, tau, 0.1)
        ref = np.asarray(cartesian_forward_dynamics(robot, X, Xd, tau - tau_d, robot.m_ip0 + 0.1, I_eff, f_v))
        assert np.max(np.abs(a.Xdd - ref)) <= 1e-9 * np.max(np.abs(ref))


def test_scenario_as_hardware(robot):
    """S1-hw's fields build the elastic, lagged, rotor-behind-the-reducer model (delay, counts and noise
    are the closed loop's, not the plant's); S1 (no hardware fields) the rigid, ideal one."""
    m = mjcf.model(robot, "full", hardware=dj.scenario("S1-hw"))
    assert (m.nv, m.na, m.ntendon) == (21, 4, 4)
    np.testing.assert_allclose(m.tendon_stiffness, K)
    np.testing.assert_allclose(m.actuator_dynprm[:, 0], 1 / (2 * np.pi * 1000.0))
    np.testing.assert_allclose(m.body_inertia[m.body("rotor1").id], _rotor_inertia(robot))
    rigid = mjcf.model(robot, "full", hardware=dj.scenario("S1"))
    assert (rigid.nv, rigid.na) == (17, 0)
    with pytest.raises(ValueError, match="theta"):
        state.assemble(robot, m, X0, np.zeros(4), theta=np.zeros(3))


def test_coulomb_friction_is_frictionloss(robot):
    m = mjcf.model(robot, hardware=dict(coulomb=0.4))
    np.testing.assert_array_equal(m.dof_frictionloss[state.layout(m).q], 0.4)
    with pytest.raises(ValueError, match="dry friction"):
        exact.forward(robot, m, X0, np.zeros(4), np.zeros(4))
    e = mjcf.model(robot, hardware=dict(coulomb=0.4, **ELASTIC))  # on the motor side, as dcaljax's
    L = state.layout(e)
    assert np.all(e.dof_frictionloss[L.rotor] == 0.4) and np.all(e.dof_frictionloss[L.q] == 0)


@pytest.mark.parametrize("dt, tol", [(0.4e-3, 0.6), (25e-6, 3e-6)])
def test_current_loop_step_response(robot, dt, tol):
    """The drive as a filter actuator (time constant 1 / (2 pi f), f = 1 kHz): RK4 integrates its act
    (after n steps act = 1 - R(z)^n, R RK4's polynomial, z = 2 pi f dt, to 1e-14; Euler's (1 - z)^n
    would diverge at 0.4 ms), which follows 1 - exp(-2 pi f t) to 3e-6 at 25 us, not at 0.4 ms (0.58)."""
    f = 1000.0
    m = mjcf.model(robot, dt=dt, hardware=dict(torque_bw_hz=f))
    assert m.na == 4 and m.actuator_dyntype[0] == mujoco.mjtDyn.mjDYN_FILTER
    d = mujoco.MjData(m)
    state.set_state(robot, m, d, X0, np.zeros(4))
    d.ctrl[:] = 1.0
    n = int(round(2e-3 / dt))
    act = np.array([(mujoco.mj_step(m, d), d.act[0])[1] for _ in range(n)])
    z, steps = 2 * np.pi * f * dt, np.arange(1, n + 1)
    np.testing.assert_allclose(act, 1 - (1 - z + z**2 / 2 - z**3 / 6 + z**4 / 24) ** steps, atol=1e-14)
    err = np.max(np.abs(act - (1 - np.exp(-z * steps))))
    assert err <= tol and (dt < 1e-4 or err > 0.5)
