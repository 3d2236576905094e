"""Exact constrained dynamics of the MuJoCo T3KR, from MuJoCo's own terms (docs/MODEL.md, *MuJoCo plant*).

mj_forward's accelerations come from soft constraints and leave out the velocity-product term J'v
of the constraints: for an equivalence test the constrained equations are solved here instead,
    M vdot - J^T lambda = qfrc_smooth,    J vdot = -J'v,
with M = mj_fullM, qfrc_smooth = passive + actuator + applied - bias (qfrc_bias: Coriolis and
gravity), J the equality rows of efc_J and J'v by central differences of J v along v. The platform's
acceleration is then MuJoCo's own (mj_rnePostConstraint, mj_objectAcceleration of the TCP site).
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

from ..model.robot import T3KR
from .mjcf import set_payload
from .state import Layout, assemble, equality_jacobian, layout

DELTA = 1e-5  # m (rad): the largest joint displacement of the central differences for J'v (truncation and round-off balance there)


def jdot_v(m: mujoco.MjModel, d: mujoco.MjData, delta: float = DELTA) -> np.ndarray:
    """J'v (13,) of the equality constraints at d's state, by central differences of J(qpos + s v) v
    with |s v| <= delta (the joints are hinges and slides: qpos moves linearly). d is restored."""
    v = d.qvel.copy()
    scale = np.max(np.abs(v))
    if scale == 0:
        return np.zeros(equality_jacobian(m, d).shape[0])
    h, qpos = delta / scale, d.qpos.copy()
    Jv = []
    for s in (h, -h):
        d.qpos[:] = qpos + s * v
        mujoco.mj_fwdPosition(m, d)
        Jv.append(equality_jacobian(m, d) @ v)
    d.qpos[:] = qpos
    mujoco.mj_forward(m, d)
    return (Jv[0] - Jv[1]) / (2 * h)


def mass_matrix(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """MuJoCo's joint-space inertia M (nv, nv) at d's positions (after mj_forward / mj_fwdPosition)."""
    M = np.zeros((m.nv, m.nv))
    mujoco.mj_fullM(m, d, M)
    return M


def _check(m):
    if np.any(m.dof_frictionloss > 0):
        raise ValueError("the exact solve takes no dry friction (frictionloss): build the model without coulomb")


def qacc(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """The exact constrained joint accelerations vdot (nv,) at d's state, controls and actuator states."""
    _check(m)
    mujoco.mj_forward(m, d)
    M = mass_matrix(m, d)
    J = equality_jacobian(m, d)
    n = J.shape[0]
    A = np.block([[M, -J.T], [J, np.zeros((n, n))]])
    rhs = np.r_[d.qfrc_smooth, -jdot_v(m, d)]
    return np.linalg.solve(A, rhs)[: m.nv]


def platform_acceleration(m, d, vdot, L: Layout | None = None) -> np.ndarray:
    """Xdd (4,) of joint accelerations vdot at d's state: the TCP site's linear acceleration (gravity's
    offset in MuJoCo's cacc removed) and the central link's angular acceleration about z."""
    L = layout(m) if L is None else L
    d.qacc[:] = vdot
    mujoco.mj_rnePostConstraint(m, d)
    acc = np.zeros(6)
    mujoco.mj_objectAcceleration(m, d, mujoco.mjtObj.mjOBJ_SITE, L.tcp, acc, 0)
    return np.r_[acc[3:] + m.opt.gravity, acc[2]]


def set_torque(m, d, tau) -> None:
    """Drive torques tau (4,) at the motors, with any current loop at steady state (act = tau)."""
    d.ctrl[:] = tau
    if m.na:
        d.act[:] = tau


class Accelerations(NamedTuple):
    """Xdd (4,) platform, qdd (4,) rear arms, thetadd (4,) rotors (qdd for rigid joints), vdot (nv,)."""

    Xdd: np.ndarray
    qdd: np.ndarray
    thetadd: np.ndarray
    vdot: np.ndarray


def forward(robot: T3KR, m, X, Xd, tau, payload=0.0, theta=None, thetad=None, d=None) -> Accelerations:
    """The exact accelerations of the MuJoCo robot at platform state (X, Xd), rotors (theta, thetad)
    for elastic joints, drive torques tau (4,) and the payload (kg; sets the model's payload mass)."""
    set_payload(m, payload)
    d = mujoco.MjData(m) if d is None else d
    L = layout(m)
    assemble(robot, m, X, Xd, theta, thetad, d)
    set_torque(m, d, np.asarray(tau, float))
    vdot = qacc(m, d)
    rot = L.q if L.rotor is None else L.rotor
    return Accelerations(platform_acceleration(m, d, vdot, L), vdot[L.q], vdot[rot], vdot)


def inverse(robot: T3KR, m, X, Xd, Xdd, payload=0.0, d=None) -> np.ndarray:
    """The drive torques tau (4,) that give the platform acceleration Xdd at (X, Xd) with the payload
    (kg), by the exact constrained equations (rigid joints: ValueError for a model with rotors)."""
    L = layout(m)
    if L.rotor is not None:
        raise ValueError("the inverse needs rigid joints: with elastic ones the torque depends on higher derivatives")
    _check(m)
    set_payload(m, payload)
    d = mujoco.MjData(m) if d is None else d
    assemble(robot, m, X, Xd, d=d)
    set_torque(m, d, np.zeros(m.nu))
    J = equality_jacobian(m, d)
    Jp, Jr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jacSite(m, d, Jp, Jr, L.tcp)
    bias_X = platform_acceleration(m, d, np.zeros(m.nv), L)  # J_X' v: the platform's velocity-product term
    rows = np.r_[J, Jp, Jr[2:]]
    vdot = np.linalg.solve(rows, np.r_[-jdot_v(m, d), np.asarray(Xdd, float) - bias_X])
    M = mass_matrix(m, d)
    B = np.zeros((m.nv, m.nu))
    B[m.jnt_dofadr[m.actuator_trnid[:, 0]], np.arange(m.nu)] = m.actuator_gear[:, 0]  # drives on their hinges
    sol = np.linalg.solve(np.column_stack([B, J.T]), M @ vdot - d.qfrc_smooth)
    return sol[: m.nu]
