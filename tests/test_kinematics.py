"""Kinematics: IK/FK round trips, loop closure from an independent (numpy) geometry,
J and Jdot qd against finite differences, and derivatives of the Newton FK."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj

H = 1e-6  # central-difference step


@pytest.mark.slow
def test_fk_of_ik_is_identity(robot, random_poses, fk_batch):
    """FK(IK(X)) = X to 1e-10 (m, rad) over 1000 random workspace poses, float64."""
    X = random_poses(1000, seed=0)
    q = jax.jit(jax.vmap(lambda x: dj.inverse_kinematics(robot, x)))(X)
    X2 = fk_batch(q)
    assert q.dtype == X2.dtype == jnp.float64
    assert np.all(np.isfinite(q))
    assert np.max(np.abs(X2 - X)) < 1e-10


@pytest.mark.slow
def test_ik_of_fk_is_identity(robot, random_poses, fk_batch):
    """IK(FK(q)) = q to 1e-10 rad for 1000 joint vectors drawn independently around the workspace."""
    q0 = dj.inverse_kinematics(robot, random_poses(1000, seed=1))
    q = q0 + jax.random.uniform(jax.random.key(2), q0.shape, minval=-0.05, maxval=0.05)
    X = fk_batch(q)
    assert np.all(np.isfinite(X))
    assert np.max(np.abs(dj.inverse_kinematics(robot, X) - q)) < 1e-10


def test_ik_closes_every_chain_elbow_out(robot, random_poses):
    """||C_i - E_i|| = l for each chain with the nacelle geometry of DESIGN §4 rebuilt in numpy,
    and the elbow-out root: the elbow lies farther from the axis than with the other acos root."""
    X = np.asarray(random_poses(1000, seed=3))
    q = np.asarray(dj.inverse_kinematics(robot, X))
    al = robot.alpha0 + np.arange(4) * np.pi / 2
    rho = np.stack([np.cos(al), np.sin(al), np.zeros(4)], -1)
    ez, ex = np.eye(3)[2], np.eye(3)[0]
    s, half_m = np.array([1.0, -1.0, -1.0, 1.0])[:, None], np.sqrt(2) * robot.r / 2
    bar = np.stack([np.cos(X[:, 3]), np.sin(X[:, 3]), 0 * X[:, 3]], -1)[:, None]  # central link direction
    C = X[:, None, :3] + s * half_m * (bar - ex) + robot.r * rho  # C_i = p + r rho_i at psi = 0

    def elbow(q):
        return robot.R * rho + robot.L * (np.cos(q)[..., None] * rho + np.sin(q)[..., None] * ez)

    np.testing.assert_allclose(np.linalg.norm(C - elbow(q), axis=-1), robot.l, rtol=0, atol=1e-12)
    # The other root of a cos q + b sin q = c is q' = 2 atan2(b, a) - q.
    d = C - robot.R * rho
    q_other = 2 * np.arctan2(d[..., 2], np.sum(d * rho, -1)) - q
    np.testing.assert_allclose(np.linalg.norm(C - elbow(q_other), axis=-1), robot.l, atol=1e-12)
    assert np.all(np.cos(q) > np.cos(q_other) + 0.1)


@pytest.fixture(scope="module")
def jac_data(robot, random_states):
    """125 states (q, qd); J at q and q +- h qd, Jdot qd, and d^2/dt^2 FK(q + t qd) at t = 0."""
    q, qd, _ = random_states(robot, 125, seed=4)
    J3 = jax.jit(jax.vmap(lambda q: dj.jacobian(robot, q)))(jnp.concatenate([q, q + H * qd, q - H * qd]))

    @jax.jit
    @jax.vmap
    def jd(q, qd):
        fk = lambda t: dj.forward_kinematics(robot, q + t * qd)
        return dj.jdot_qdot(robot, q, qd), jax.jvp(lambda t: jax.jvp(fk, (t,), (1.0,))[1], (0.0,), (1.0,))[1]

    return q, qd, *jnp.split(J3, 3), *jd(q, qd)


@pytest.mark.slow
def test_jacobian_matches_finite_differences(jac_data, fk_batch):
    """J = dFK/dq against central differences of forward_kinematics (h = 1e-6, rtol 1e-6)."""
    q, _, J, *_ = jac_data
    E = H * jnp.eye(4)
    dX = fk_batch((q[:, None] + E).reshape(-1, 4)) - fk_batch((q[:, None] - E).reshape(-1, 4))  # 125 x 8 = 1000 FK
    J_fd = jnp.swapaxes(dX.reshape(-1, 4, 4), 1, 2) / (2 * H)  # [pose, X row, q column]
    np.testing.assert_allclose(J, J_fd, rtol=1e-6, atol=1e-6 * np.max(np.abs(J)))


@pytest.mark.slow
def test_jdot_qdot_matches_finite_differences(jac_data):
    """Jdot qd = (J(q + h qd) - J(q - h qd)) / 2h @ qd, and = d^2/dt^2 FK(q + t qd) at t = 0 (Taylor mode)."""
    q, qd, J, Jp, Jm, jd, xdd = jac_data
    jd_fd = jnp.einsum("nij,nj->ni", Jp - Jm, qd) / (2 * H)
    scale = np.max(np.abs(jd))
    np.testing.assert_allclose(jd, jd_fd, rtol=1e-6, atol=1e-6 * scale)
    np.testing.assert_allclose(jd, xdd, rtol=1e-9, atol=1e-10 * scale)


@pytest.mark.slow
def test_fk_gradient_wrt_q_and_robot_matches_finite_differences(robot, random_states):
    """grad through the custom_jvp (implicit function theorem) FK, w.r.t. q and the robot pytree
    (checked on L and r) against central differences of forward_kinematics."""
    q = random_states(robot, 1, seed=6)[0][0]
    w = jnp.array([0.3, -1.1, 2.0, 0.7])
    f = jax.jit(lambda rb, q: w @ dj.forward_kinematics(rb, q))
    g_rb, g_q = jax.jit(jax.grad(f, argnums=(0, 1)))(robot, q)
    fd = lambda dq=0.0, **d: (
        (
            f(robot.replace(**{k: getattr(robot, k) + v for k, v in d.items()}), q + dq)
            - f(robot.replace(**{k: getattr(robot, k) - v for k, v in d.items()}), q - dq)
        )
        / (2 * H)
    )
    np.testing.assert_allclose(g_q, [float(fd(dq=e)) for e in H * np.eye(4)], rtol=1e-6, atol=1e-8)
    assert float(g_rb.L) == pytest.approx(float(fd(L=H)), rel=1e-6)
    assert float(g_rb.r) == pytest.approx(float(fd(r=H)), rel=1e-6)
    assert abs(g_rb.L) > 1e-3 and abs(g_rb.r) > 1e-3


@pytest.mark.slow
def test_closed_form_derivatives_match_autodiff_of_ik(robot, random_poses):
    """ik_jacobian and ik_derivatives (implicit-function formulas) = jacfwd / nested jvp of the closed-form IK."""
    X = random_poses(200, seed=7)
    Xd, Xdd = (jax.random.normal(jax.random.key(s), X.shape) for s in (8, 9))
    f = lambda x: dj.inverse_kinematics(robot, x)

    def autodiff(x, xd, xdd):
        (q, qd), (_, kdx) = jax.jvp(lambda y: jax.jvp(f, (y,), (xd,)), (x,), (xd,))
        return jax.jacfwd(f)(x), q, qd, kdx + jax.jvp(f, (x,), (xdd,))[1]

    ref = jax.jit(jax.vmap(autodiff))(X, Xd, Xdd)
    got = (jax.vmap(lambda x: dj.ik_jacobian(robot, x))(X), *dj.ik_derivatives(robot, X, Xd, Xdd))
    for a, b in zip(got, ref):
        np.testing.assert_allclose(a, b, rtol=1e-11, atol=1e-12 * np.max(np.abs(b)))
