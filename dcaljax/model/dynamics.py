"""T3KR dynamics, eq. (7)-(11): M(q) qdd + C(q, qd) qd + G(q) = tau.

M(q) = I_arm + J^T M_ip J, C qd = J^T M_ip Jdot qd, G(q) = g M_r cos q + J^T M_ip G with
M_ip = diag(m_tp, m_tp, m_tp, i_ip) and G = [0, 0, g, 0]. m_tp is the platform mass
including the payload (kg). The joint-space functions take q and solve the forward
model by Newton; the `cartesian_*` twins take the pose X and use the closed-form IK only
(the simulator integrates the platform pose, see docs/MODEL.md).
"""

from __future__ import annotations

import jax.numpy as jnp

from .kinematics import (
    Chains,
    ChainState,
    chain_angles,
    chain_constants,
    chain_jacobian,
    chain_rates,
    chain_state,
    forward_kinematics,
    ik_derivatives,
    ik_jacobian,
    inverse_kinematics,
    jacobian,
    jdot_qdot,
)
from .linalg import small_solve, spd_solve
from .robot import T3KR


def platform_mass(robot: T3KR, m_tp, dtype):
    """The platform's Cartesian mass diagonal M_ip (4,): m_tp for x, y, z and i_ip for psi."""
    m = jnp.asarray(m_tp, dtype)
    return jnp.stack([m, m, m, jnp.asarray(robot.i_ip, dtype) + 0 * m])


def _gravity_vec(robot: T3KR, dtype):
    return jnp.zeros(4, dtype).at[2].set(robot.g)


def _I_arm(robot: T3KR, I_arm, dtype):
    return jnp.broadcast_to(jnp.asarray(robot.I_arm if I_arm is None else I_arm, dtype), (4,))


def _dtype(x):
    x = jnp.asarray(x)
    return x.dtype if jnp.issubdtype(x.dtype, jnp.floating) else jnp.result_type(float)


# ----------------------------------------------------------------------------- joint space


def mass_matrix(robot: T3KR, q, m_tp, I_arm=None):
    """M(q) = I_arm + J^T M_ip J (4x4, kg m^2)."""
    dt = _dtype(q)
    J = jacobian(robot, q)
    return jnp.diag(_I_arm(robot, I_arm, dt)) + J.T @ (platform_mass(robot, m_tp, dt)[:, None] * J)


def coriolis_term(robot: T3KR, q, qd, m_tp):
    """C(q, qd) qd = J^T M_ip Jdot qd (4,)."""
    dt = _dtype(q)
    return jacobian(robot, q).T @ (platform_mass(robot, m_tp, dt) * jdot_qdot(robot, q, qd))


def gravity_term(robot: T3KR, q, m_tp):
    """G(q) = g M_r cos q + J^T M_ip G (4,)."""
    dt = _dtype(q)
    return robot.g * robot.m_req * jnp.cos(q) + jacobian(robot, q).T @ (
        platform_mass(robot, m_tp, dt) * _gravity_vec(robot, dt)
    )


def forward_dynamics(robot: T3KR, q, qd, tau, m_tp, I_arm=None):
    """qdd = M(q)^-1 (tau - C qd - G), eq. (9). Shapes (4,); m_tp scalar (kg)."""
    rhs = tau - coriolis_term(robot, q, qd, m_tp) - gravity_term(robot, q, m_tp)
    return jnp.linalg.solve(mass_matrix(robot, q, m_tp, I_arm), rhs)


def inverse_dynamics(robot: T3KR, q, qd, qdd, m_tp, I_arm=None):
    """tau = M(q) qdd + C qd + G, eq. (9)."""
    return mass_matrix(robot, q, m_tp, I_arm) @ qdd + coriolis_term(robot, q, qd, m_tp) + gravity_term(robot, q, m_tp)


def regressor(robot: T3KR, q, qd, qdd):
    """Partial regressor W_u = J^T (Xdd + G) of eq. (11) for Phi_u = m_tp (4,).

    Only the translational rows of Xdd + G carry m_tp; the psi row belongs to the known
    inertia i_ip (it vanishes in the paper's task, where psi = 0).
    """
    dt = _dtype(q)
    J = jacobian(robot, q)
    Xdd = J @ qdd + jdot_qdot(robot, q, qd)
    return J.T @ ((Xdd + _gravity_vec(robot, dt)).at[3].set(0.0))


def total_energy(robot: T3KR, q, qd, m_tp, I_arm=None):
    """Kinetic + potential energy (J): 1/2 qd^T I_arm qd + 1/2 Xd^T M_ip Xd + g m_req sum sin q + m_tp g z."""
    dt = _dtype(q)
    X = forward_kinematics(robot, q)
    Xd = jacobian(robot, q) @ qd
    T = 0.5 * jnp.sum(_I_arm(robot, I_arm, dt) * qd**2) + 0.5 * jnp.sum(platform_mass(robot, m_tp, dt) * Xd**2)
    return T + robot.g * (robot.m_req * jnp.sum(jnp.sin(q)) + m_tp * X[2])


# ------------------------------------------------------------------------- Cartesian state


def friction(qd, viscous, coulomb, v_c=1e-2):
    """Unmodelled joint friction Gamma_d = f_v qd + f_c tanh(qd / v_c) of eq. (1) (N m)."""
    return viscous * qd + coulomb * jnp.tanh(qd / v_c)


def platform_acceleration(ch: Chains, cs: ChainState, Xd, tau, I, g_m_req, M_ip, G, viscous=0.0, coulomb=0.0):
    """The body of `cartesian_forward_dynamics` on precomputed chain constants and IK terms
    (I, g_m_req, M_ip, G (4,) each), for time loops that hoist the constant work."""
    K = chain_jacobian(ch, cs)
    qd, kdx = chain_rates(ch, cs, Xd)
    r = tau - friction(qd, viscous, coulomb) - I * kdx - g_m_req * cs.cq
    Lam = jnp.sum((I[..., :, None, None] * K[..., :, :, None]) * K[..., :, None, :], -3)
    Lam = Lam + M_ip[..., :, None] * jnp.eye(4, dtype=Lam.dtype)
    f = jnp.sum(K * r[..., :, None], -2) - M_ip * G
    return spd_solve(Lam, f)


def two_mass_acceleration(
    ch: Chains, cs: ChainState, Xd, theta, thetad, u, I_l, J_m, k, c, g_m_req, M_ip, G, viscous=0.0, coulomb=0.0
):
    """(Xdd, thetadd) of the platform and the rotors of two-mass joints (docs/MODEL.md, *Hardware plant*).

    theta, thetad (4,): rotor angles and rates, joint side (motor angle / N); u (4,) drive torque;
    I_l (4,) link-side inertia (I_arm without the rotor); J_m (4,) rotor inertia, joint side;
    k, c: joint stiffness (N m/rad) and damping (N m s/rad), inf stiffness = rigid. The spring
    torque tau_s = k (theta - q) + c (thetad - qd) drives the rear arm (eq. 9 with I_arm -> I_l);
    the rotor obeys J_m thetadd = u - Gamma_d(thetad) - tau_s (friction on the motor side). Where
    k = inf the joint is rigid: eq. (9) with I_arm = I_l + J_m, Gamma_d on qd, thetadd = 0 (the
    rotor state is unused; the rotor angle is q).
    """
    q = chain_angles(cs)
    qd, _ = chain_rates(ch, cs, Xd)
    rigid = jnp.isinf(k)
    k0, c0 = jnp.where(rigid, 0.0, k), jnp.where(rigid, 0.0, c)
    tau_s = k0 * (theta - q) + c0 * (thetad - qd)
    f_m = friction(thetad, viscous, coulomb)
    tau_l = jnp.where(rigid, u - friction(qd, viscous, coulomb), tau_s)
    Xdd = platform_acceleration(ch, cs, Xd, tau_l, jnp.where(rigid, I_l + J_m, I_l), g_m_req, M_ip, G)
    return Xdd, jnp.where(rigid, 0.0, (u - f_m - tau_s) / J_m)


def two_mass_energy(robot: T3KR, X, Xd, theta, thetad, m_tp, k, J_m, I_l=None):
    """Total energy (J) of the two-mass plant: `cartesian_energy` with I_arm = I_l (default
    I_arm - I_act) plus the rotors' 1/2 J_m thetad^2 and the springs' 1/2 k (theta - q)^2."""
    dt = _dtype(X)
    I_l = jnp.asarray(robot.I_arm - robot.I_act if I_l is None else I_l, dt)
    q = inverse_kinematics(robot, X)
    return (
        cartesian_energy(robot, X, Xd, m_tp, I_l) + 0.5 * jnp.sum(J_m * thetad**2) + 0.5 * jnp.sum(k * (theta - q) ** 2)
    )


def cartesian_forward_dynamics(robot: T3KR, X, Xd, tau, m_tp, I_arm=None, viscous=0.0, coulomb=0.0):
    """Platform acceleration Xdd under joint torques tau, from the pose and its velocity.

    Eq. (1)/(9) multiplied by K^T = J^-T with qd = K Xd, qdd = K Xdd + Kdot Xd:
    (K^T I_arm K + M_ip) Xdd = K^T (tau - Gamma_d - I_arm Kdot Xd - g M_r cos q) - M_ip G,
    Gamma_d = `friction(qd, viscous, coulomb)` (zero by default, as in the paper). The
    symmetric positive definite 4x4 system is solved by `spd_solve`.
    """
    dt = _dtype(X)
    X = jnp.asarray(X, dt)
    ch = chain_constants(robot, dt)
    I = _I_arm(robot, I_arm, dt)
    return platform_acceleration(
        ch,
        chain_state(ch, X),
        jnp.asarray(Xd, dt),
        tau,
        I,
        robot.g * robot.m_req * jnp.ones(4, dt),
        platform_mass(robot, m_tp, dt),
        _gravity_vec(robot, dt),
        viscous,
        coulomb,
    )


def cartesian_energy(robot: T3KR, X, Xd, m_tp, I_arm=None):
    """total_energy expressed on the platform state (X, Xd)."""
    dt = _dtype(X)
    q, qd, _ = ik_derivatives(robot, X, Xd)
    T = 0.5 * jnp.sum(_I_arm(robot, I_arm, dt) * qd**2) + 0.5 * jnp.sum(platform_mass(robot, m_tp, dt) * Xd**2)
    return T + robot.g * (robot.m_req * jnp.sum(jnp.sin(q)) + m_tp * X[2])


def cartesian_regressor(robot: T3KR, X, Xdd):
    """W_u = J^T (Xdd + G) from the pose (J^T = K^-T); psi row excluded as in `regressor`."""
    dt = _dtype(X)
    X = jnp.asarray(X, dt)
    return small_solve(jnp.swapaxes(ik_jacobian(robot, X), -1, -2), (Xdd + _gravity_vec(robot, dt)).at[..., 3].set(0.0))
