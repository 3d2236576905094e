"""T3KR kinematics: closed-form inverse geometric model, Newton forward model, Jacobians.

X = [x, y, z, psi] is the platform pose (m, rad), q = [q1..q4] the rear-arm angles
(rad, from the horizontal, positive upward). Chain i sits at alpha_i = alpha0 + i pi/2
on a base circle of radius R, its elbow is E_i = A_i + L (cos q_i rho_i + sin q_i e_z).
The nacelle (Quattro-like) is two lateral bars joined by a central link of length m
rotated by psi; chain i attaches at C_i = p + s_i (m/2)(cos psi, sin psi, 0) + v_i with
s = (+1, -1, -1, +1) and v_i chosen so that C_i = p + r rho_i at psi = 0 (docs/MODEL.md).

Conventions: J is the 4x4 Jacobian of Xdot = J qdot; K = dq/dX = J^-1 is the Jacobian of
the closed-form inverse model, which is what the simulator integrates with (no Newton
iteration inside the time loop).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .linalg import spd_solve
from .robot import T3KR

_S = np.array([1.0, -1.0, -1.0, 1.0])  # bar of each chain: +1 bar B, -1 bar A


def _is_concrete(x) -> bool:
    return not isinstance(x, jax.core.Tracer)


def _float(X):
    return X.dtype if jnp.issubdtype(X.dtype, jnp.floating) else jnp.result_type(float)


def _chain_frame(robot: T3KR, dtype):
    alpha = robot.alpha0 + jnp.arange(4, dtype=dtype) * (jnp.pi / 2)
    rho = jnp.stack([jnp.cos(alpha), jnp.sin(alpha), jnp.zeros_like(alpha)], -1)  # (4, 3)
    return rho, robot.R * rho


def _ik_coefficients(robot: T3KR, X):
    """Per-chain a cos q + b sin q = c of ||C_i - E_i|| = l; returns (a, b, c, n=hypot(a, b))."""
    X = jnp.asarray(X)
    dtype = X.dtype if jnp.issubdtype(X.dtype, jnp.floating) else jnp.result_type(float)
    rho, A = _chain_frame(robot, dtype)
    half_m = robot.r * jnp.cos(robot.alpha0)  # m/2
    v = robot.r * rho - half_m * jnp.asarray(_S, dtype)[:, None] * jnp.array([1.0, 0.0, 0.0], dtype)
    p, psi = X[..., None, :3], X[..., 3:4]
    bar = jnp.stack([jnp.cos(psi), jnp.sin(psi), jnp.zeros_like(psi)], -1)  # (..., 1, 3)
    C = p + jnp.asarray(_S, dtype)[:, None] * half_m * bar + v  # (..., 4, 3)
    d = C - A
    a = jnp.sum(d * rho, -1)
    b = d[..., 2]
    c = (jnp.sum(d * d, -1) + robot.L**2 - robot.l**2) / (2 * robot.L)
    return a, b, c, jnp.sqrt(a * a + b * b)


def inverse_kinematics(robot: T3KR, X):
    """Closed-form inverse geometric model q = IK(X), elbow-out branch.

    X: (..., 4) pose [x, y, z, psi] (m, rad) -> q: (..., 4) rad. A pose that a chain
    cannot reach raises ValueError outside jit; under jit its q is NaN.
    """
    a, b, c, n = _ik_coefficients(robot, X)
    ratio = c / n
    if _is_concrete(ratio):
        bad = np.argwhere(~(np.abs(np.asarray(ratio)) <= 1.0))
        if bad.size:
            idx = tuple(bad[0])
            pose = np.asarray(X)[idx[:-1]]
            raise ValueError(
                f"pose X={pose.tolist()} is outside the workspace: chain {idx[-1] + 1} cannot reach it "
                f"(|c/n| = {abs(float(np.asarray(ratio)[idx])):.4f} > 1)"
            )
    return jnp.arctan2(b, a) + jnp.arccos(ratio)


def reachable(robot: T3KR, X, margin=0.0):
    """True where every chain reaches X with |c/n| <= 1 - margin (jittable)."""
    a, b, c, n = _ik_coefficients(robot, X)
    return jnp.all(jnp.abs(c / n) <= 1.0 - margin, -1)


class Chains(NamedTuple):
    """Constants of the four chains (arrays (4,) over i unless scalar), hoisted out of time loops.

    ca, sa: cos, sin alpha_i; shm: s_i m/2; ox, oy: (r - R) cos, sin alpha_i; L; k = L^2 - l^2.
    """

    ca: jax.Array
    sa: jax.Array
    shm: jax.Array
    ox: jax.Array
    oy: jax.Array
    L: jax.Array
    k: jax.Array


def chain_constants(robot: T3KR, dtype=None) -> Chains:
    dtype = dtype or jnp.result_type(robot.L, float)
    alpha = robot.alpha0 + jnp.arange(4, dtype=dtype) * (jnp.pi / 2)
    ca, sa = jnp.cos(alpha), jnp.sin(alpha)
    shm = jnp.asarray(_S, dtype) * (robot.r * jnp.cos(robot.alpha0))
    c = lambda v: jnp.asarray(v, dtype)
    return Chains(
        ca, sa, shm, (robot.r - robot.R) * ca, (robot.r - robot.R) * sa, c(robot.L), c(robot.L**2 - robot.l**2)
    )


class ChainState(NamedTuple):
    """Per-chain closed-form IK terms at a pose (each (..., 4)): d = C_i - A_i (dx, dy; d_z = z),
    a cos q + b sin q = c, s = sqrt(a^2 + b^2 - c^2) (= -dG/dq of G = a cos q + b sin q - c),
    and cos q, sin q of the elbow-out root (no trigonometric call)."""

    dx: jax.Array
    dy: jax.Array
    z: jax.Array
    a: jax.Array
    b: jax.Array
    c: jax.Array
    s: jax.Array
    cq: jax.Array
    sq: jax.Array
    cp: jax.Array
    sp: jax.Array


def chain_state(ch: Chains, X) -> ChainState:
    """Closed-form IK terms of pose X (..., 4); NaN (in s) where a chain cannot reach X."""
    x, y, z, psi = (X[..., i, None] for i in range(4))
    cp, sp = jnp.cos(psi), jnp.sin(psi)
    dx = x + ch.shm * (cp - 1) + ch.ox
    dy = y + ch.shm * sp + ch.oy
    a = dx * ch.ca + dy * ch.sa
    b = jnp.broadcast_to(z, a.shape)
    c = (dx * dx + dy * dy + z * z + ch.k) / (2 * ch.L)
    n2 = a * a + b * b
    s = jnp.sqrt(n2 - c * c)
    # q = atan2(b, a) + acos(c / n): cos q, sin q by the angle-sum formulas.
    return ChainState(dx, dy, b, a, b, c, s, (a * c - b * s) / n2, (b * c + a * s) / n2, cp, sp)


def chain_angles(cs: ChainState):
    """q of the elbow-out branch, as `inverse_kinematics`."""
    return jnp.arctan2(cs.b, cs.a) + jnp.arccos(cs.c / jnp.sqrt(cs.a * cs.a + cs.b * cs.b))


def chain_jacobian(ch: Chains, cs: ChainState):
    """K = dq/dX (..., 4, 4) by the implicit function theorem on G_i(q_i, X) = 0: K_i = G_X / s."""
    a_psi = ch.shm * (cs.cp * ch.sa - cs.sp * ch.ca)
    c_psi = ch.shm * (cs.cp * cs.dy - cs.sp * cs.dx) / ch.L
    rows = [ch.ca * cs.cq - cs.dx / ch.L, ch.sa * cs.cq - cs.dy / ch.L, cs.sq - cs.z / ch.L, a_psi * cs.cq - c_psi]
    return jnp.stack(rows, -1) / cs.s[..., None]


def chain_rates(ch: Chains, cs: ChainState, Xd):
    """(qd, Kdot Xd) for platform velocity Xd (..., 4): first and second time derivatives of
    G_i(q_i(t), X(t)) = 0 with Xdd = 0 (G_qq = -c, b linear in X, a and c quadratic in psi only)."""
    xd, yd, zd, wd = (Xd[..., i, None] for i in range(4))
    ddx = xd - ch.shm * cs.sp * wd
    ddy = yd + ch.shm * cs.cp * wd
    a_t = ddx * ch.ca + ddy * ch.sa
    c_t = (cs.dx * ddx + cs.dy * ddy + cs.z * zd) / ch.L
    qd = (a_t * cs.cq + zd * cs.sq - c_t) / cs.s
    w2 = ch.shm * wd * wd
    a_tt = -w2 * (cs.cp * ch.ca + cs.sp * ch.sa)
    c_tt = (ddx * ddx + ddy * ddy + zd * zd - w2 * (cs.cp * cs.dx + cs.sp * cs.dy)) / ch.L
    kdx = (-cs.c * qd * qd + 2 * qd * (zd * cs.cq - a_t * cs.sq) + cs.cq * a_tt - c_tt) / cs.s
    return qd, kdx


def pose_of_reading(ch: Chains, X, cs: ChainState, q_m, iters: int = 2):
    """The platform pose whose closed-form IK gives the joint reading q_m (the forward model of what
    the encoders read), by `iters` Newton steps K dX = q_m - IK(X) from the nearby pose X (cs: its
    chain state): quadratic convergence from the true pose, whose reading differs by noise, counts
    and the joints' deflection (two steps: below 1e-9 m for a 6e-3 rad deflection). The normal
    equations K^T K dX = K^T dq are solved without pivoting (K is well conditioned over the
    workspace, cond <= 39): element-wise operations only, few kernels in the closed loop's step."""
    for _ in range(iters):
        K = chain_jacobian(ch, cs)
        Kt = jnp.swapaxes(K, -1, -2)
        X = X + spd_solve(Kt @ K, jnp.einsum("...ij,...j->...i", Kt, q_m - chain_angles(cs)))
        cs = chain_state(ch, X)
    return X


def ik_jacobian(robot: T3KR, X):
    """K = dq/dX (4x4) at pose X (4,): the inverse of J (closed-form derivative of the IK)."""
    X = jnp.asarray(X)
    ch = chain_constants(robot, _float(X))
    return chain_jacobian(ch, chain_state(ch, X))


def ik_derivatives(robot: T3KR, X, Xd, Xdd=None):
    """Joint motion from Cartesian motion, by the closed-form derivatives of the IK.

    Returns (q, qd, qdd) with qd = K Xd and qdd = K Xdd + Kdot Xd (Xdd = 0 if omitted,
    which gives the velocity-product term Kdot Xd alone).
    """
    X = jnp.asarray(X)
    ch = chain_constants(robot, _float(X))
    cs = chain_state(ch, X)
    qd, qdd = chain_rates(ch, cs, jnp.asarray(Xd))
    if Xdd is not None:
        qdd = qdd + jnp.einsum("...ij,...j->...i", chain_jacobian(ch, cs), Xdd)
    return inverse_kinematics(robot, X), qd, qdd


def home_pose(robot: T3KR, dtype=None):
    """Initial guess of the forward model: platform centred, arms horizontal (q = 0)."""
    dtype = dtype or jnp.result_type(float)
    z = -jnp.sqrt(robot.l**2 - (robot.R + robot.L - robot.r) ** 2)
    return jnp.array([0.0, 0.0, 0.0, 0.0], dtype).at[2].set(z)


def _newton_fk(robot: T3KR, q):
    tol = 50 * jnp.finfo(q.dtype).eps

    def body(state):
        X, _, k = state
        res = inverse_kinematics(robot, X) - q
        dX = jnp.linalg.solve(ik_jacobian(robot, X), res)
        return X - dX, jnp.max(jnp.abs(res)), k + 1

    def cond(state):
        _, err, k = state
        return (err > tol) & (k < 60)  # NaN err (unreachable q) stops the loop too

    X0 = home_pose(robot, q.dtype)
    X, _, _ = jax.lax.while_loop(cond, body, (X0, jnp.asarray(jnp.inf, q.dtype), 0))
    # One more Newton step from the converged point (quadratic convergence -> machine precision).
    return X - jnp.linalg.solve(ik_jacobian(robot, X), inverse_kinematics(robot, X) - q)


@jax.custom_jvp
def _fk(robot: T3KR, q):
    return _newton_fk(robot, q)


@_fk.defjvp
def _fk_jvp(primals, tangents):
    # Implicit function theorem on IK(X, robot) = q: dX = K^-1 (dq - dIK/drobot . drobot).
    robot, q = primals
    drobot, dq = tangents
    X = _fk(robot, q)
    _, dh = jax.jvp(lambda rb: inverse_kinematics(rb, X), (robot,), (drobot,))
    return X, jnp.linalg.solve(ik_jacobian(robot, X), dq - dh)


def forward_kinematics(robot: T3KR, q):
    """Forward geometric model X = FK(q) for q (4,), by Newton iterations on the closed-form IK.

    Differentiable by the implicit function theorem (custom_jvp), not through the
    iterations. Joint angles with no assembly give NaN under jit, ValueError outside.
    """
    q = jnp.asarray(q, jnp.result_type(q, float))
    X = _fk(robot, q)
    if _is_concrete(X):
        Xn = np.asarray(X)
        if not (
            np.all(np.isfinite(Xn)) and np.allclose(np.asarray(inverse_kinematics(robot, X)), np.asarray(q), atol=1e-6)
        ):
            raise ValueError(f"joint angles q={np.asarray(q).tolist()} have no assembly (forward model failed)")
    return X


def jacobian(robot: T3KR, q):
    """J(q) (4x4) with Xdot = J qdot, for q (4,)."""
    return jnp.linalg.inv(ik_jacobian(robot, forward_kinematics(robot, q)))


def jdot_qdot(robot: T3KR, q, qd):
    """The velocity-product term Jdot qdot (4,), so that Xddot = J qddot + Jdot qdot."""
    X = forward_kinematics(robot, q)
    K = ik_jacobian(robot, X)
    Xd = jnp.linalg.solve(K, qd)
    _, _, Kdot_Xd = ik_derivatives(robot, X, Xd)
    return -jnp.linalg.solve(K, Kdot_Xd)
