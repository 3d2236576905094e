"""Dynamics, eq. (7)-(11): energy conservation and power balance under RK4, an independent
Euler-Lagrange derivation from total_energy, forward/inverse and joint/Cartesian consistency,
and the payload regressor W_u."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj

DT, STEPS = 4e-4, 750  # 0.3 s at the paper's 0.4 ms step


def rk4_step(f, t, y, dt):
    """One classical RK4 step of y' = f(t, y); the four stages run as a scan (one f to compile)."""
    ab = jnp.array([[0.0, 1 / 6], [0.5, 1 / 3], [0.5, 1 / 3], [1.0, 1 / 6]])

    def stage(carry, c):
        k, acc = carry
        k = f(t + c[0] * dt, y + c[0] * dt * k)
        return (k, acc + c[1] * k), None

    (_, acc), _ = jax.lax.scan(stage, (jnp.zeros_like(y), jnp.zeros_like(y)), ab)
    return y + dt * acc


@pytest.fixture(scope="module")
def simulate(robot, m_tp):
    """Jitted 0.3 s RK4 rollout from pose X0 with velocity Xd0 under
    tau(t) = gcomp * G(q0) + amp sin(w t + phi), integrating W = int tau.qd dt and int |tau.qd| dt
    as two extra states (the same quadrature as q, qd). Returns the states (STEPS + 1, 10) =
    [q, qd, W, W_abs], the total energy E, the potential E(q, 0) and the poses along them."""
    z4 = jnp.zeros(4)

    def f(t, y, tau0, amp, w, phi):
        q, qd = y[:4], y[4:8]
        tau = tau0 + amp * jnp.sin(w * t + phi)
        p = tau @ qd
        return jnp.concatenate([qd, dj.forward_dynamics(robot, q, qd, tau, m_tp), jnp.stack([p, jnp.abs(p)])])

    @jax.jit
    def run(X0, Xd0, gcomp, amp, w, phi):
        q0, qd0, _ = dj.ik_derivatives(robot, X0, Xd0)
        tau0 = gcomp * dj.inverse_dynamics(robot, q0, z4, z4, m_tp)  # holds the robot at rest at q0
        rhs = lambda t, y: f(t, y, tau0, amp, w, phi)
        step = lambda y, k: (y := rk4_step(rhs, k * DT, y, DT), y)
        y0 = jnp.concatenate([q0, qd0, jnp.zeros(2)])
        ys = jnp.concatenate([y0[None], jax.lax.scan(step, y0, jnp.arange(STEPS))[1]])
        E, V = jax.vmap(
            lambda y: (dj.total_energy(robot, y[:4], y[4:8], m_tp), dj.total_energy(robot, y[:4], z4, m_tp))
        )(ys)
        return ys, E, V, jax.vmap(lambda y: dj.forward_kinematics(robot, y[:4]))(ys)

    return run


@pytest.mark.slow
def test_energy_conserved_without_torque(simulate, workspace):
    """tau = 0: total_energy is constant along a 0.3 s RK4 flight (relative drift < 1e-8).

    From rest the platform falls faster than g (the arms' weight drags it down; even 0.5 g t^2 =
    0.44 m exceeds the 0.35 m workspace height), so it is tossed upward from z = -0.8 instead."""
    z4 = jnp.zeros(4)
    ys, E, V, X = simulate(jnp.array([0.05, -0.04, -0.80, 0.0]), jnp.array([0.1, 0.05, 1.8, -0.2]), 0.0, z4, z4, z4)
    assert np.all(workspace(X))
    kinetic = np.max(E - V)
    assert np.ptp(X[:, 2]) > 0.1 and kinetic > 10.0  # it really moved
    drift = np.max(np.abs(E - E[0]))
    assert drift / abs(E[0]) < 1e-8 and drift / kinetic < 1e-8


@pytest.mark.slow
def test_power_balance_under_torque(simulate, workspace):
    """E(T) - E(0) = int_0^T tau.qd dt (to 1e-6 of int |tau.qd| dt), starting from rest under
    gravity compensation at the start pose plus sinusoids of 8 N m."""
    ys, E, V, X = simulate(
        jnp.array([0.05, -0.04, -0.80, 0.0]),
        jnp.zeros(4),
        1.0,
        jnp.array([8.0, -8.0, 8.0, -8.0]),
        2 * jnp.pi * jnp.array([4.0, 5.0, 6.0, 4.5]),
        jnp.array([0.0, 1.0, 2.0, 3.0]),
    )
    assert np.all(workspace(X))
    W, W_abs = ys[-1, 8], ys[-1, 9]
    assert W_abs > 1.0 and abs(W) < 0.9 * W_abs  # the power changes sign: a non-trivial balance
    assert abs(E[-1] - E[0] - W) < 1e-6 * W_abs


def _euler_lagrange_qdd(robot, q, qd, tau, m_tp):
    """qdd from d/dt dL/dqd - dL/dq = tau with L = T - V built from total_energy alone:
    T = 1/2 qd^T (d^2E/dqd^2) qd, V = E(q, 0); M = d^2L/dqd^2. Returns (qdd, M)."""
    z = jnp.zeros_like(qd)
    E = lambda q, qd: dj.total_energy(robot, q, qd, m_tp)
    lag = lambda q, qd: 0.5 * qd @ jax.hessian(E, argnums=1)(q, z) @ qd - E(q, z)
    M = jax.hessian(lag, argnums=1)(q, qd)
    mixed = jax.jacfwd(jax.grad(lag, argnums=1), argnums=0)(q, qd)  # d^2L / dqd dq
    return jnp.linalg.solve(M, tau + jax.grad(lag, argnums=0)(q, qd) - mixed @ qd), M


@pytest.mark.slow
def test_forward_dynamics_matches_euler_lagrange(robot, m_tp, random_states):
    """forward_dynamics (eq. 9, built from J, Jdot qd) = Euler-Lagrange of total_energy (rtol 1e-8);
    mass_matrix = d^2L/dqd^2; and E is exactly quadratic in qd (T(2 qd) = 4 T(qd))."""
    q, qd, a = random_states(robot, 8, seed=10)
    tau = 20.0 * a

    @jax.jit
    @jax.vmap
    def both(q, qd, tau):
        qdd_el, M_el = _euler_lagrange_qdd(robot, q, qd, tau, m_tp)
        T = lambda s: dj.total_energy(robot, q, s * qd, m_tp) - dj.total_energy(robot, q, 0 * qd, m_tp)
        return (
            dj.forward_dynamics(robot, q, qd, tau, m_tp),
            qdd_el,
            dj.mass_matrix(robot, q, m_tp),
            M_el,
            T(2.0),
            4 * T(1.0),
            0.5 * qd @ M_el @ qd,
            T(1.0),
        )

    qdd, qdd_el, M, M_el, T2, T4, T_m, T1 = both(q, qd, tau)
    np.testing.assert_allclose(qdd, qdd_el, rtol=1e-8, atol=1e-8 * np.max(np.abs(qdd)))
    np.testing.assert_allclose(M, M_el, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(T2, T4, rtol=1e-12)
    np.testing.assert_allclose(T_m, T1, rtol=1e-12)


@pytest.fixture(scope="module")
def identities(robot, m_tp, random_states):
    """Joint- and Cartesian-space quantities at 16 random states, in one compiled function."""
    q, qd, a = random_states(robot, 16, seed=11)
    tau, qdd_any = 20.0 * a, 10.0 * jax.random.normal(jax.random.key(12), q.shape)
    rb0 = robot.replace(i_ip=0.0)

    @jax.jit
    @jax.vmap
    def f(q, qd, tau, qdd_any):
        qdd = dj.forward_dynamics(robot, q, qd, tau, m_tp)
        X, J = dj.forward_kinematics(robot, q), dj.jacobian(robot, q)
        Xd, Xdd = J @ qd, J @ qdd + dj.jdot_qdot(robot, q, qd)
        # Xdd of the joint motion q + t qd + t^2/2 qdd_any, by Taylor-mode autodiff of FK alone
        fk_t = lambda t: dj.forward_kinematics(robot, q + t * qd + 0.5 * t**2 * qdd_any)
        Xdd_any = jax.jvp(lambda t: jax.jvp(fk_t, (t,), (1.0,))[1], (0.0,), (1.0,))[1]
        W = dj.regressor(robot, q, qd, qdd_any)
        return dict(
            tau=tau,
            tau_back=dj.inverse_dynamics(robot, q, qd, qdd, m_tp),
            Xdd=Xdd,
            Xdd_cart=dj.cartesian_forward_dynamics(robot, X, Xd, tau, m_tp),
            E=dj.total_energy(robot, q, qd, m_tp),
            E_cart=dj.cartesian_energy(robot, X, Xd, m_tp),
            qdd_any=qdd_any,
            J=J,
            Xdd_any=Xdd_any,
            W=W,
            W0=dj.regressor(rb0, q, qd, qdd_any),
            W_cart=dj.cartesian_regressor(robot, X, Xdd_any),
            tau_id=dj.inverse_dynamics(robot, q, qd, qdd_any, m_tp),
            tau_id0=dj.inverse_dynamics(rb0, q, qd, qdd_any, m_tp),
            dtau_dm=jax.jacfwd(lambda m: dj.inverse_dynamics(robot, q, qd, qdd_any, m))(m_tp),
            q=q,
        )

    return f(q, qd, tau, qdd_any)


@pytest.mark.slow
def test_inverse_dynamics_inverts_forward_dynamics(identities):
    """inverse_dynamics(q, qd, forward_dynamics(q, qd, tau)) = tau."""
    d = identities
    np.testing.assert_allclose(d["tau_back"], d["tau"], rtol=1e-10, atol=1e-10)


@pytest.mark.slow
def test_cartesian_twins_match_joint_space(identities):
    """cartesian_forward_dynamics(X, Xd, tau) = J qdd + Jdot qd of forward_dynamics; cartesian_energy = total_energy."""
    d = identities
    np.testing.assert_allclose(d["Xdd_cart"], d["Xdd"], rtol=1e-9, atol=1e-9 * np.max(np.abs(d["Xdd"])))
    np.testing.assert_allclose(d["E_cart"], d["E"], rtol=1e-12)


@pytest.mark.slow
def test_regressor_eq_10_11(robot, m_tp, identities):
    """Eq. (10)-(11): with i_ip = 0, W_u m_tp + I_arm qdd + g m_req cos q = inverse_dynamics;
    W_u = J^T (Xdd + G) (psi row excluded) with Xdd from FK alone; W_u = d tau / d m_tp;
    cartesian_regressor = regressor; with i_ip > 0 the remainder is J^T [0, 0, 0, i_ip psi_dd]."""
    d = identities
    known = robot.I_arm * d["qdd_any"] + robot.g * robot.m_req * np.cos(d["q"])
    scale = np.max(np.abs(d["tau_id0"]))
    np.testing.assert_allclose(d["W0"] * m_tp + known, d["tau_id0"], rtol=1e-10, atol=1e-10 * scale)
    np.testing.assert_allclose(d["W0"], d["W"], rtol=1e-12)  # i_ip does not enter W_u
    acc = np.asarray(d["Xdd_any"]) + np.array([0, 0, robot.g, 0])
    W_ref = np.einsum("nij,ni->nj", d["J"], acc * np.array([1, 1, 1, 0]))
    np.testing.assert_allclose(d["W"], W_ref, rtol=1e-9, atol=1e-9 * np.max(np.abs(W_ref)))
    np.testing.assert_allclose(d["dtau_dm"], d["W"], rtol=1e-10, atol=1e-10 * np.max(np.abs(W_ref)))
    np.testing.assert_allclose(d["W_cart"], d["W"], rtol=1e-9, atol=1e-9 * np.max(np.abs(W_ref)))
    rest = np.einsum("nij,ni->nj", d["J"], np.outer(robot.i_ip * acc[:, 3], [0, 0, 0, 1]))
    np.testing.assert_allclose(d["tau_id"] - d["W"] * m_tp - known, rest, atol=1e-10 * scale)
