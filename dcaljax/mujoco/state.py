"""The MuJoCo state of the T3KR: its analytic assembly from the platform pose and velocity, and the
read-back of the quantities dcaljax works with (docs/MODEL.md, *MuJoCo plant*).

Assembly: q = IK(X) and qd by dcaljax's closed form, the elbows' Cardan angles from the geometry
of the rods, the nacelle's slides (the bar point b_A = p - (m/2) e(psi)), psi and bar B at -psi,
rotors at theta (default q); the elbow rates by least squares on the equality constraints'
Jacobian, so that the velocity satisfies J v = 0 to round-off.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import mujoco
import numpy as np

from ..model.robot import T3KR
from . import geometry as geo

EQUALITY = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)


class Layout(NamedTuple):
    """Addresses in qpos / qvel (every joint has one of each): q (4,) rear arms, rotor (4,) or None
    (rigid joints), elbow_u, elbow_w (4,) Cardan hinges, slides (3,) bar A, psi, barB; site ids of
    the TCP, the rod ends and their attachments (4,); the link's body id; X_ref (4,) the build pose."""

    q: np.ndarray
    rotor: np.ndarray | None
    elbow_u: np.ndarray
    elbow_w: np.ndarray
    slides: np.ndarray
    psi: int
    barB: int
    tcp: int
    rod: np.ndarray
    att: np.ndarray
    link: int
    X_ref: np.ndarray


def layout(m: mujoco.MjModel) -> Layout:
    """The Layout of a model from `mjcf.model` (ValueError for another model)."""
    try:
        adr = lambda name: int(m.jnt_qposadr[m.joint(name).id])
        many = lambda fmt: np.array([adr(fmt.format(k)) for k in range(1, 5)])
        rigid = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, "rotor1") < 0
        return Layout(
            many("q{}"),
            None if rigid else many("rotor{}"),
            many("elbow{}_u"),
            many("elbow{}_w"),
            np.array([adr(c) for c in "xyz"]),
            adr("psi"),
            adr("barB"),
            m.site("tcp").id,
            np.array([m.site(f"rod{k}").id for k in range(1, 5)]),
            np.array([m.site(f"att{k}").id for k in range(1, 5)]),
            m.body("link").id,
            np.array(m.numeric("X_ref").data, float),
        )
    except KeyError as e:
        raise ValueError(f"not a T3KR model of dcaljax.mujoco.mjcf: {e}") from None


def equality_jacobian(m: mujoco.MjModel, d: mujoco.MjData) -> np.ndarray:
    """The equality constraints' Jacobian (13, nv) at d's positions (after mj_forward / mj_fwdPosition)."""
    return d.efc_J.reshape(d.nefc, m.nv)[d.efc_type == EQUALITY]


def _nacelle_rates(fr: geo.Frames, X, Xd):
    """(b_A rate (3,), psi rate) of the nacelle at platform velocity Xd."""
    e_perp = np.array([-np.sin(X[3]), np.cos(X[3]), 0.0])
    return Xd[:3] - fr.half_m * Xd[3] * e_perp, Xd[3]


@functools.cache
def _ik_rates():
    import jax

    from ..model.kinematics import ik_derivatives

    return jax.jit(lambda robot, X, Xd: ik_derivatives(robot, X, Xd)[:2])


def joint_motion(robot: T3KR, X, Xd):
    """(q, qd) (4,) each = dcaljax's closed-form IK of (X, Xd) in float64; ValueError out of reach."""
    from ..precision import x64

    if not x64():
        raise ValueError("the MuJoCo model is built in float64: call dcaljax.use_x64() first")
    X, Xd = np.asarray(X, float), np.asarray(Xd, float)
    if X.shape != (4,) or Xd.shape != (4,) or not (np.all(np.isfinite(X)) and np.all(np.isfinite(Xd))):
        raise ValueError(f"X and Xd must be 4 finite numbers each, got {X.tolist()}, {Xd.tolist()}")
    q, qd = (np.asarray(a, float) for a in _ik_rates()(robot, X, Xd))
    if not np.all(np.isfinite(q)):
        raise ValueError(f"pose X={X.tolist()} is outside the workspace")
    return q, qd


def _four(v, name):
    a = np.asarray(v, float)
    if a.shape != (4,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be 4 finite numbers, got {v!r}")
    return a


def assemble(robot: T3KR, m: mujoco.MjModel, X, Xd, theta=None, thetad=None, d: mujoco.MjData | None = None):
    """(qpos, qvel) of the robot at platform pose X and velocity Xd (4,) each; theta, thetad (4,) rotor
    angles and rates of elastic joints (default q, qd: the springs unloaded). d (optional) is used
    as scratch and left at the assembled state, forwarded. ValueError for a pose out of reach."""
    X, Xd = np.asarray(X, float), np.asarray(Xd, float)
    q, qd = joint_motion(robot, X, Xd)
    L = layout(m)
    p = geo.params(robot)
    fr = geo.frames(p)
    q_ref, _ = joint_motion(robot, L.X_ref, np.zeros(4))
    P, P_ref = geo.pose(p, fr, X, q), geo.pose(p, fr, L.X_ref, q_ref)
    beta, alpha2 = geo.cardan_angles(fr.u, P_ref.d, P.d)
    qpos, qvel = np.zeros(m.nq), np.zeros(m.nv)
    qpos[L.q], qvel[L.q] = q, qd
    qpos[L.elbow_u], qpos[L.elbow_w] = beta - (q - q_ref), alpha2
    qpos[L.slides], qpos[L.psi], qpos[L.barB] = P.b_A, X[3], -X[3]
    qvel[L.slides], qvel[L.psi] = _nacelle_rates(fr, X, Xd)
    qvel[L.barB] = -Xd[3]
    if L.rotor is not None:
        qpos[L.rotor] = q if theta is None else _four(theta, "theta")
        qvel[L.rotor] = qd if thetad is None else _four(thetad, "thetad")
    d = mujoco.MjData(m) if d is None else d
    d.qpos[:], d.qvel[:] = qpos, 0.0
    mujoco.mj_fwdPosition(m, d)
    J = equality_jacobian(m, d)
    elbows = np.r_[L.elbow_u, L.elbow_w]
    qvel[elbows] = np.linalg.lstsq(J[:, elbows], -J @ qvel, rcond=None)[0]
    d.qvel[:] = qvel
    mujoco.mj_forward(m, d)
    return qpos, qvel


def set_state(robot: T3KR, m, d, X, Xd, theta=None, thetad=None) -> None:
    """Write the assembly of (X, Xd) (and rotor theta, thetad) into d, forwarded, time unchanged."""
    assemble(robot, m, X, Xd, theta, thetad, d)


def joint_angles(m, d, L: Layout | None = None):
    """(q, qd) (4,) each: the rear arms' angles and rates (dcaljax's q, thanks to the hinges' ref)."""
    L = layout(m) if L is None else L
    return d.qpos[L.q].copy(), d.qvel[L.q].copy()


def rotor_angles(m, d, L: Layout | None = None):
    """(theta, thetad) (4,) each: the rotors' angles and rates, joint side (q, qd for rigid joints)."""
    L = layout(m) if L is None else L
    idx = L.q if L.rotor is None else L.rotor
    return d.qpos[idx].copy(), d.qvel[idx].copy()


def platform(m, d, L: Layout | None = None):
    """(X, Xd) (4,) each of d's qpos, qvel: the TCP site's position and velocity, the central link's
    rotation psi about z and its rate (recomputed from qpos and qvel, so valid after mj_step too)."""
    L = layout(m) if L is None else L
    mujoco.mj_kinematics(m, d)
    mujoco.mj_comPos(m, d)
    mujoco.mj_comVel(m, d)
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_SITE, L.tcp, vel, 0)
    R = d.xmat[L.link].reshape(3, 3)
    return np.r_[d.site_xpos[L.tcp], np.arctan2(R[1, 0], R[0, 0])], np.r_[vel[3:], vel[2]]


def connect_residual(m, d, L: Layout | None = None, refresh: bool = True) -> float:
    """Max distance (m) between each rod's end and its attachment point (refresh: recompute the site
    positions from qpos first, as after mj_step)."""
    L = layout(m) if L is None else L
    if refresh:
        mujoco.mj_kinematics(m, d)
    return float(np.max(np.linalg.norm(d.site_xpos[L.rod] - d.site_xpos[L.att], axis=1)))
