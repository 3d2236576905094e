"""The MuJoCo T3KR (dcaljax.mujoco) against dcaljax's own model: assembly, exact dynamics, a free
rollout, and planted errors in the MJCF that the equivalence checks must catch.

Every comparison is MuJoCo's numbers (its mass matrix, bias forces, constraint Jacobian, site
kinematics) against dcaljax's closed-form eq. (9), never against numbers derived from the MJCF.
"""

import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.model.dynamics import cartesian_forward_dynamics, cartesian_regressor
from dcaljax.mujoco import exact, mjcf, state
from dcaljax.sim.plant import rk4

A_9G = 9 * dj.model.robot.G0


@pytest.fixture(scope="module")
def paper(robot):
    return mjcf.model(robot, "paper")


@pytest.fixture(scope="module")
def task9():
    return dj.pick_and_throw(A_9G)


def _states(n, seed):
    """n random states in the workspace: (X, Xd, tau, payload), Xd ~ N(0, 1.5 m/s, 1.5 rad/s), tau ~ N(0, 100 N m)."""
    from conftest import sample_poses

    rng = np.random.default_rng(seed)
    X = np.asarray(sample_poses(n, seed))
    return [(x, rng.normal(0, 1.5, 4), rng.normal(0, 100, 4), rng.uniform(0, 0.2)) for x in X]


@jax.jit
def _eq9(robot, X, Xd, tau, m_tp):
    """dcaljax's eq. (9) on the platform state: (Xdd, qdd)."""
    Xdd = cartesian_forward_dynamics(robot, X, Xd, tau, m_tp)
    return Xdd, dj.ik_derivatives(robot, X, Xd, Xdd)[2]


def _equivalence(robot, m, states, dcal_robot=None):
    """(max relative error of MuJoCo's exact Xdd and qdd against dcaljax's eq. (9) of dcal_robot,
    max connect residual (m) of the assembled states)."""
    dcal_robot = dcal_robot or robot
    d, worst, res = mujoco.MjData(m), 0.0, 0.0
    for X, Xd, tau, pl in states:
        a = exact.forward(robot, m, X, Xd, tau, pl, d=d)
        res = max(res, state.connect_residual(m, d))
        Xdd, qdd = (np.asarray(v) for v in _eq9(dcal_robot, X, Xd, tau, dcal_robot.m_ip0 + pl))
        worst = max(
            worst, np.max(np.abs(a.Xdd - Xdd)) / np.max(np.abs(Xdd)), np.max(np.abs(a.qdd - qdd)) / np.max(np.abs(qdd))
        )
    return worst, res


# ------------------------------------------------------------------------------ the model


def test_topology_and_settings(robot, paper):
    m = paper
    assert (m.nq, m.nv, m.neq, m.nu, m.na) == (17, 17, 5, 4, 0)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_RK4 and m.opt.timestep == dj.model.trajectory.DT
    assert m.opt.solver == mujoco.mjtSolver.mjSOL_NEWTON and m.opt.tolerance == 1e-10
    assert m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_CONTACT
    np.testing.assert_allclose(m.eq_solref, [[2 * dj.model.trajectory.DT, 1.0]] * 5)
    # moving mass: four rear arms and forearms, the nacelle (payload 0), in both mass models
    for mm in (m, mjcf.model(robot, "full")):
        assert np.isclose(mm.body_subtreemass[0], 4 * (robot.m_r + robot.m_f) + robot.m_n, rtol=1e-14)


def test_assembly_reads_back(robot, paper):
    """The assembled state is consistent (connect residual, J v) and reads back as X, Xd, q, qd."""
    d = mujoco.MjData(paper)
    for X, Xd, _, _ in _states(20, 1):
        state.set_state(robot, paper, d, X, Xd)
        assert state.connect_residual(paper, d) <= 1e-12
        assert np.max(np.abs(state.equality_jacobian(paper, d) @ d.qvel)) <= 1e-12
        Xm, Xdm = state.platform(paper, d)
        np.testing.assert_allclose(Xm, X, atol=1e-12)
        np.testing.assert_allclose(Xdm, Xd, atol=1e-12)
        q, qd = state.joint_angles(paper, d)
        np.testing.assert_allclose(q, dj.inverse_kinematics(robot, X), atol=1e-13)
        np.testing.assert_allclose(qd, dj.ik_derivatives(robot, X, Xd)[1], atol=1e-12)


def test_forward_equivalence(robot, paper):
    """Eq. (9): MuJoCo's exact accelerations at 100 random states, torques and payloads, <= 1e-9 relative
    (with the paper rod's 1e-12 kg m^2 axial inertia, MuJoCo's only departure from eq. 9, in);
    the assembled states' connect residual <= 1e-12 m."""
    err, res = _equivalence(robot, paper, _states(100, 0))
    assert err <= 1e-9 and res <= 1e-12


def test_jdotv_differences_against_mujoco_reference(robot, paper):
    """J'v by central differences against MuJoCo's reference acceleration of the equality rows at
    assembled states: mujoco 4.1 puts -J'v in efc_aref (3.2.7 left it out), 1e-8 relative."""
    d = mujoco.MjData(paper)
    for X, Xd, _, _ in _states(10, 2):
        state.set_state(robot, paper, d, X, Xd)
        fd = exact.jdot_v(paper, d)
        ref = -d.efc_aref[d.efc_type == state.EQUALITY]
        assert np.max(np.abs(fd - ref)) <= 1e-8 * np.max(np.abs(fd))


def _reference_torques(robot, task, idx):
    """dcaljax's inverse dynamics on the task's samples idx: W_u m_tp + I_arm qdd + g M_r cos q (eq. 10-11)."""
    m_tp = robot.m_ip0 + task.payload[idx]
    W = jax.jit(jax.vmap(lambda X, Xdd: cartesian_regressor(robot, X, Xdd)))(task.X[idx], task.Xdd[idx])
    return np.asarray(m_tp[:, None] * W + robot.I_arm * task.qdd[idx] + robot.g * robot.m_req * jnp.cos(task.q[idx]))


@pytest.mark.slow  # the first user of the 9 G task (about 5 s to build cold)
def test_inverse_along_9g_task(robot, paper, task9):
    """Inverse torques every 4 ms of the 9 G task, with its payloads, <= 1e-7 N m against dcaljax."""
    idx = np.flatnonzero(np.asarray(task9.mask))[::10]
    tau = _reference_torques(robot, task9, idx)
    d = mujoco.MjData(paper)
    X, Xd, Xdd, pl = (np.asarray(a) for a in (task9.X, task9.Xd, task9.Xdd, task9.payload))
    mj = np.array([exact.inverse(robot, paper, X[k], Xd[k], Xdd[k], pl[k], d=d) for k in idx])
    assert np.max(np.abs(mj - tau)) <= 1e-7
    assert np.max(np.abs(tau)) > 300  # the loaded 9 G task, not a trivial one


def test_full_model_has_the_same_statics(robot, paper):
    """The full model moves the same masses' centres: its static holding torques are the paper's."""
    full = mjcf.model(robot, "full")
    for X, _, _, pl in _states(5, 3):
        a = exact.inverse(robot, paper, X, np.zeros(4), np.zeros(4), pl)
        b = exact.inverse(robot, full, X, np.zeros(4), np.zeros(4), pl)
        np.testing.assert_allclose(b, a, atol=1e-9)


# --------------------------------------------------------------------------- planted errors


def _planted(robot, edit):
    root = ET.fromstring(mjcf.mjcf(robot))
    edit(root)
    return mujoco.MjModel.from_xml_string(ET.tostring(root, encoding="unicode"))


def _scale(root, path, attr, f):
    el = root.find(path)
    el.set(attr, " ".join(str(f(float(v), i)) for i, v in enumerate(el.get(attr).split())))


def _lengthen_rod(root):  # the rod's far end 1 mm further along the rod
    el = root.find(".//body[@name='rod1']/site")
    p = np.array(el.get("pos").split(), float)
    el.set("pos", " ".join(map(str, p * (1 + 1e-3 / np.linalg.norm(p)))))


PLANTED = {
    "rear-arm mass +1 %": lambda r: _scale(r, ".//body[@name='arm1']/inertial", "mass", lambda v, i: 1.01 * v),
    "forearm mass +1 %": lambda r: _scale(r, ".//body[@name='rod2']/inertial", "mass", lambda v, i: 1.01 * v),
    "link mass +1 %": lambda r: _scale(r, ".//body[@name='link']/inertial", "mass", lambda v, i: 1.01 * v),
    "forearm length +1 mm": _lengthen_rod,
    "anchor moved 1 mm": lambda r: _scale(r, ".//site[@name='att3']", "pos", lambda v, i: v + 1e-3 * (i == 0)),
    "elbow moved 1 mm": lambda r: _scale(r, ".//body[@name='rod4']", "pos", lambda v, i: v + 1e-3 * (i == 2)),
}


@pytest.mark.parametrize("name", sorted(PLANTED))
def test_planted_error_in_mjcf_is_caught(robot, name):
    """A bug in the generated MJCF makes the equivalence check fail by far: accelerations >= 1e-5 off
    (against <= 1e-9) or the assembly >= 0.1 mm apart (against 1e-12 m). An anchor moved on a bar, which
    only translates, leaves the velocity-level equations as they were: the assembly catches it."""
    err, res = _equivalence(robot, _planted(robot, PLANTED[name]), _states(5, 4))
    assert err >= 1e-5 or res >= 1e-4


@pytest.mark.parametrize("field", ["m_f", "m_n", "L", "l", "I_r", "i_ip"])
def test_generator_reading_a_wrong_parameter_is_caught(robot, field):
    """A generator that read a parameter 1 % off fails the check against the true robot's eq. (9)."""
    wrong = robot.replace(**{field: 1.01 * getattr(robot, field)})
    err, res = _equivalence(wrong, mjcf.model(wrong), _states(5, 5), dcal_robot=robot)
    assert err >= 1e-5


# ------------------------------------------------------------------------------- bad input


def test_bad_input(robot):
    with pytest.raises(ValueError, match="unknown mass model"):
        mjcf.mjcf(robot, "exact")
    with pytest.raises(ValueError, match="one finite number"):
        mjcf.mjcf(robot.replace(L=jnp.array([0.4, 0.5])))
    with pytest.raises(ValueError, match="dt must be"):
        mjcf.mjcf(robot, dt=float("nan"))
    with pytest.raises(ValueError, match="unknown hardware"):
        mjcf.mjcf(robot, hardware={"stiffness": 1.0})
    for bad in (dict(joint_stiffness=-1.0), dict(torque_bw_hz=0.0), dict(viscous=[1.0, 2.0]), dict(tau_dist=np.inf)):
        with pytest.raises(ValueError, match="hardware field"):
            mjcf.mjcf(robot, hardware=bad)
    with pytest.raises(ValueError, match="I_r"):
        mjcf.mjcf(robot.replace(I_r=0.1))
    m = mjcf.model(robot)
    with pytest.raises(ValueError, match="payload"):
        mjcf.set_payload(m, -0.1)
    with pytest.raises(ValueError, match="outside the workspace"):
        state.assemble(robot, m, np.array([0.0, 0.0, -2.0, 0.0]), np.zeros(4))
    with pytest.raises(ValueError, match="not a T3KR model"):
        state.layout(mujoco.MjModel.from_xml_string("<mujoco/>"))


# ----------------------------------------------------------------------------- the rollout


def _rollout_dcaljax(robot, task, tau_ff, n, Kp, Kd):
    m_tp = robot.m_ip0 + task.payload

    def step(c, k):
        X, Xd = c
        q, qd, _ = dj.ik_derivatives(robot, X, Xd)
        tau = tau_ff[k] + Kp * (task.q[k] - q) + Kd * (task.qd[k] - qd)
        return rk4(lambda x, v: cartesian_forward_dynamics(robot, x, v, tau, m_tp[k]), X, Xd, task.dt), q

    return np.asarray(jax.jit(lambda: jax.lax.scan(step, (task.X[0], task.Xd[0]), jnp.arange(n))[1])())


@pytest.mark.slow
def test_rollout_agrees_with_dcaljax_plant(robot, paper, task9):
    """mj_step (RK4, soft constraints) under dcaljax's inverse-dynamics torques + PD along the whole
    9 G task, payloads switched at pick and release: connect residual <= 2 um, |q - q_dcaljax| <= 2e-6 rad."""
    n = int(np.sum(task9.mask))
    idx = np.arange(n)
    tau_ff = jnp.asarray(_reference_torques(robot, task9, idx))
    Kp, Kd = 2e4, 300.0
    q_dj = _rollout_dcaljax(robot, task9, tau_ff, n, Kp, Kd)
    m, d = paper, mujoco.MjData(paper)
    L = state.layout(m)
    state.set_state(robot, m, d, np.asarray(task9.X[0]), np.asarray(task9.Xd[0]))
    ff, qr, qdr, pl = (np.asarray(a) for a in (tau_ff, task9.q, task9.qd, task9.payload))
    q_mj, res = np.zeros((n, 4)), 0.0
    for k in range(n):
        q_mj[k] = d.qpos[L.q]
        d.ctrl[:] = ff[k] + Kp * (qr[k] - d.qpos[L.q]) + Kd * (qdr[k] - d.qvel[L.q])
        mjcf.set_payload(m, pl[k])
        mujoco.mj_step(m, d)
        res = max(res, state.connect_residual(m, d, L))
    mjcf.set_payload(m, 0.0)
    assert res <= 2e-6
    assert np.max(np.abs(q_mj - q_dj)) <= 2e-6
    assert np.max(np.abs(q_mj - qr[:n])) <= 1e-3  # and both track the task
