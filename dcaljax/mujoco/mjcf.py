"""MJCF of the T3KR generated from its parameters (docs/MODEL.md, *MuJoCo plant*).

17 DOF (21 with elastic joints): per chain a rear arm on a hinge about u_i = rho_i x e_z whose `ref`
makes MuJoCo's joint value dcaljax's q_i, a forearm rod on a two-hinge (Cardan) elbow, its far end
tied to its attachment point on a nacelle bar by a site-to-site `connect`; the nacelle's bar A on three
slides (joint values: the bar point b_A in world coordinates), the central link on a hinge about z
(psi) and bar B on a hinge about z held at -psi by a joint equality, so both bars only translate.
Every body frame is world-aligned at the reference pose X_ref, where the tree is built assembled.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping

import mujoco
import numpy as np

from ..model.robot import T3KR
from ..model.trajectory import DT, default_geometry
from . import geometry as geo
from .state import joint_motion

MASS_MODELS = ("paper", "full")
EPS_M, EPS_I = 1e-6, 1e-12  # kg (a rotor's mass, on its fixed axis), kg m^2 (the paper rod's axial inertia)
FOREARM_RADIUS = 0.01  # m, the full model's rod (axial inertia m_f rho^2 / 2)
BAR_FRACTION = 0.15  # full model: each nacelle bar's share of m_n (the central link carries the rest)
HW_KEYS = ("joint_stiffness", "joint_damping", "I_act_motor_side", "torque_bw_hz", "viscous", "coulomb", "tau_dist")
HW_OFF = dict(joint_stiffness=np.inf, joint_damping=0.0, I_act_motor_side=0.0, torque_bw_hz=np.inf)  # absent: 0
_INF_OK = ("joint_stiffness", "torque_bw_hz")  # positive, inf = the effect off
_VECTOR = ("viscous", "coulomb", "tau_dist")  # per joint (4,)


def default_reference():
    """The pose the tree is built at: the task's home P0, psi = 0."""
    return np.append(default_geometry().P0, 0.0)


def hardware_options(hardware) -> dict:
    """The hardware fields the model takes (`HW_KEYS`) from a Scenario, a mapping or None, their off
    values (`HW_OFF`, else 0) where absent or None; ValueError naming a field out of its domain."""
    if hardware is None:
        hardware = {}
    elif not isinstance(hardware, Mapping):
        hardware = {k: getattr(hardware, k) for k in HW_KEYS}
    bad = set(hardware) - set(HW_KEYS)
    if bad:
        raise ValueError(f"unknown hardware field(s) {', '.join(sorted(bad))}; the model takes {', '.join(HW_KEYS)}")
    out = {}
    for key in HW_KEYS:
        v = hardware.get(key)
        a = np.asarray(HW_OFF.get(key, 0.0) if v is None else v, float)
        shape = (4,) if key in _VECTOR else ()
        if a.shape not in ((), shape):
            raise ValueError(f"hardware field {key} must be a number{' or 4 numbers' if shape else ''}, got {v!r}")
        if key in _INF_OK:
            ok = a > 0
        else:
            ok = np.all(np.isfinite(a)) and (key == "tau_dist" or np.all(a >= 0))
        if not ok:
            raise ValueError(f"hardware field {key} is out of its domain, got {v!r}")
        out[key] = np.broadcast_to(a, shape).copy() if shape else float(a)
    return out


def _f(*xs) -> str:
    return " ".join(f"{float(x):.17g}" for x in np.ravel(xs))


def _quat(cols) -> str:
    """MJCF quat of the rotation whose columns are the given orthonormal axes."""
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack(cols).ravel())
    return _f(q)


def _el(parent, tag, **attrs):
    return ET.SubElement(parent, tag, {k.rstrip("_"): v if isinstance(v, str) else _f(v) for k, v in attrs.items()})


def _inertial(body, pos, mass, diag, quat=None):
    kw = {} if quat is None else {"quat": quat}
    _el(body, "inertial", pos=pos, mass=mass, diaginertia=diag, **kw)


def _masses(p: dict, fr: geo.Frames, masses: str) -> dict:
    """Masses and inertias of each body of the mass model (docs/MODEL.md, *MuJoCo plant*)."""
    if masses not in MASS_MODELS:
        raise ValueError(f"unknown mass model {masses!r}; choose one of {', '.join(MASS_MODELS)}")
    I_c = p["I_r"] - p["m_r"] * p["L_rG"] ** 2  # rear arm about its centre of gravity
    if I_c <= 0:
        raise ValueError(f"I_r = {p['I_r']} is below m_r L_rG^2 = {p['m_r'] * p['L_rG'] ** 2}: no rear arm has it")
    m_f, l, h2 = p["m_f"], p["l"], fr.half_m**2
    # Both models: bars of BAR_FRACTION m_n each, uniform bars' inertia (they only translate, so their own
    # inertia never enters; real values keep MuJoCo's constraint regularisation, scaled by the lightest body, stiff).
    m_bar = BAR_FRACTION * p["m_n"]
    I_bar = m_bar * (2 * p["r"] * math.sin(p["alpha0"])) ** 2 / 12
    if masses == "paper":  # point masses m_f/2 at the rod's ends; the link's izz cancels what bars and ends add
        rod = (m_f * l**2 / 4, EPS_I)
        izz = p["i_ip"] - 4 * (m_f / 2) * h2 - 2 * m_bar * h2
    else:  # uniform rods; i_ip is the nacelle's own (bars and link), the rods add theirs
        rod = (m_f * l**2 / 12, m_f * FOREARM_RADIUS**2 / 2)
        izz = p["i_ip"] - 2 * m_bar * h2
    if izz <= 0:
        raise ValueError(f"i_ip = {p['i_ip']} is below what the {masses} model's bars and rods add about psi")
    return dict(I_c=I_c, m_bar=m_bar, I_bar=I_bar, rod=rod, m_link=p["m_n"] - 2 * m_bar, izz=izz)


def _options(root, p, dt):
    _el(root, "compiler", angle="radian", inertiafromgeom="false", autolimits="true")
    opt = _el(root, "option", timestep=dt, integrator="RK4", solver="Newton", tolerance=1e-10, jacobian="dense")
    opt.set("gravity", _f(0.0, 0.0, -p["g"]))
    _el(opt, "flag", contact="disable")
    default = _el(root, "default")
    _el(default, "equality", solref=_f(2 * dt, 1.0), solimp=_f(0.9999, 0.9999, 0.001))
    _el(default, "geom", contype="0", conaffinity="0", group="1")


def _chain(world, p, fr, hw, ms, q_ref, P, i):
    """Rotor (elastic joints), rear arm and forearm rod of chain i (0-based), built at the reference."""
    rigid, k = math.isinf(hw["joint_stiffness"]), i + 1
    J_m = p["gear_ratio"] ** 2 * p["I_act"] if hw["I_act_motor_side"] > 0 else p["I_act"]
    fric = dict(damping=hw["viscous"][i], frictionloss=hw["coulomb"][i])
    if not rigid:  # the rotor on its own hinge, inertia J_m about u_i (joint side), friction on the motor side
        rotor = _el(world, "body", name=f"rotor{k}", pos=fr.A[i])
        _el(rotor, "joint", name=f"rotor{k}", type="hinge", axis=fr.u[i], ref=q_ref[i], **fric)
        _inertial(rotor, np.zeros(3), EPS_M, [J_m] * 3)
    arm = _el(world, "body", name=f"arm{k}", pos=fr.A[i])
    extra = dict(armature=J_m, **fric) if rigid else {}
    _el(arm, "joint", name=f"q{k}", type="hinge", axis=fr.u[i], ref=q_ref[i], **extra)
    a = (P.E[i] - fr.A[i]) / p["L"]
    _inertial(arm, p["L_rG"] * a, p["m_r"], [ms["I_c"]] * 3)  # turns about u_i only: isotropic is exact
    _el(arm, "geom", type="capsule", fromto=np.r_[np.zeros(3), P.E[i] - fr.A[i]], size=0.02)
    rod = _el(arm, "body", name=f"rod{k}", pos=P.E[i] - fr.A[i])
    w, _ = geo.cardan_axes(fr.u[i : i + 1], P.d[i : i + 1])
    _el(rod, "joint", name=f"elbow{k}_u", type="hinge", axis=fr.u[i])
    _el(rod, "joint", name=f"elbow{k}_w", type="hinge", axis=w[0])
    I_t, I_a = ms["rod"]
    d = P.d[i]
    _inertial(rod, (P.C[i] - P.E[i]) / 2, p["m_f"], [I_t, I_t, I_a], _quat([w[0], np.cross(d, w[0]), d]))
    _el(rod, "geom", type="capsule", fromto=np.r_[np.zeros(3), P.C[i] - P.E[i]], size=FOREARM_RADIUS)
    _el(rod, "site", name=f"rod{k}", pos=p["l"] * d)  # the rod's far end, at its length l


def _nacelle(world, p, fr, ms, X_ref, P):
    """Bar A on three slides -> central link (psi) -> bar B (held at -psi); TCP site and payload body."""
    barA = _el(world, "body", name="barA", pos=P.b_A)
    for axis, name, ref in zip(np.eye(3), "xyz", P.b_A):
        _el(barA, "joint", name=name, type="slide", axis=axis, ref=ref)
    _inertial(barA, np.zeros(3), ms["m_bar"], [ms["I_bar"]] * 3)  # translates only
    link = _el(barA, "body", name="link")
    _el(link, "joint", name="psi", type="hinge", axis=geo.EZ, ref=X_ref[3])
    centre = P.b_B - P.b_A
    _inertial(link, centre / 2, ms["m_link"], [ms["izz"]] * 3)  # turns about z only
    _el(link, "geom", type="capsule", fromto=np.r_[np.zeros(3), centre], size=0.015)
    _el(link, "site", name="tcp", pos=centre / 2)
    payload = _el(link, "body", name="payload", pos=centre / 2)
    _inertial(payload, np.zeros(3), 0.0, [0.0] * 3)  # a point mass on the psi axis, set by `set_payload`
    barB = _el(link, "body", name="barB", pos=centre)
    _el(barB, "joint", name="barB", type="hinge", axis=geo.EZ, ref=-X_ref[3])
    _inertial(barB, np.zeros(3), ms["m_bar"], [ms["I_bar"]] * 3)
    for i in range(4):
        _el(barB if geo.S[i] > 0 else barA, "site", name=f"att{i + 1}", pos=fr.v[i])


def mjcf(robot: T3KR, masses: str = "paper", *, dt: float = DT, hardware=None, X_ref=None) -> str:
    """The MJCF (XML) of `robot` with mass model "paper" (eq. 9 exactly) or "full" (docs/MODEL.md).

    dt: the RK4 step (s), also the constraints' time constant 2 dt. hardware: None (rigid, ideal) or a
    Scenario / mapping of `HW_KEYS`: joint_stiffness (finite: two-mass joints), joint_damping,
    I_act_motor_side (rotor N^2 I_act), torque_bw_hz (finite: a first-order current loop), viscous and
    coulomb friction (joint damping, frictionloss), tau_dist (a constant torque, the drive's bias).
    X_ref (4,): the pose the tree is built at (default: the task's P0). ValueError for bad input.
    """
    p = geo.params(robot)
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt must be finite and positive, got {dt!r}")
    hw = hardware_options(hardware)
    fr = geo.frames(p)
    ms = _masses(p, fr, masses)
    X_ref = default_reference() if X_ref is None else np.asarray(X_ref, float)
    q_ref, _ = joint_motion(robot, X_ref, np.zeros(4))
    P = geo.pose(p, fr, X_ref, q_ref)
    if np.max(np.abs(np.linalg.norm(P.C - P.E, axis=1) - p["l"])) > 1e-9:
        raise ValueError(f"the mechanism does not close at X_ref={X_ref.tolist()}")
    root = ET.Element("mujoco", model=f"T3KR-{masses}")
    _options(root, p, dt)
    custom = _el(root, "custom")
    _el(custom, "numeric", name="X_ref", data=X_ref)
    _el(custom, "text", name="masses", data=masses)
    world = _el(root, "worldbody")
    for i in range(4):
        _chain(world, p, fr, hw, ms, q_ref, P, i)
    _nacelle(world, p, fr, ms, X_ref, P)
    _constraints(root, hw)
    return ET.tostring(root, encoding="unicode")


def _constraints(root, hw):
    """The closures (connects, bars), the elastic joints' springs and the drives."""
    eq = _el(root, "equality")
    for k in range(1, 5):
        _el(eq, "connect", name=f"connect{k}", site1=f"rod{k}", site2=f"att{k}")
    _el(eq, "joint", name="bars", joint1="barB", joint2="psi", polycoef=_f(0, -1, 0, 0, 0))
    rigid = math.isinf(hw["joint_stiffness"])
    if not rigid:  # the joint's spring-damper on the tendon length theta_i - q_i
        tendon = _el(root, "tendon")
        for k in range(1, 5):
            t = _el(tendon, "fixed", name=f"spring{k}", stiffness=hw["joint_stiffness"], damping=hw["joint_damping"])
            t.set("springlength", "0")
            _el(t, "joint", joint=f"rotor{k}", coef=1.0)
            _el(t, "joint", joint=f"q{k}", coef=-1.0)
    act = _el(root, "actuator")  # force = act (current loop) or ctrl, minus the constant torque tau_d
    bw = hw["torque_bw_hz"]
    lag = {} if math.isinf(bw) else dict(dyntype="filter", dynprm=1 / (2 * math.pi * bw))
    for k in range(1, 5):
        joint = f"{'q' if rigid else 'rotor'}{k}"
        bias = _f(-hw["tau_dist"][k - 1], 0, 0)
        _el(act, "general", name=f"motor{k}", joint=joint, gainprm="1", biastype="affine", biasprm=bias, **lag)


def model(robot: T3KR, masses: str = "paper", **kw) -> mujoco.MjModel:
    """The compiled MjModel of `mjcf(robot, masses, **kw)`."""
    return mujoco.MjModel.from_xml_string(mjcf(robot, masses, **kw))


def set_payload(m: mujoco.MjModel, mass) -> None:
    """Set the payload carried by the platform (kg, a point mass at the TCP), as at a pick or release."""
    mass = float(mass)
    if not (np.isfinite(mass) and mass >= 0):
        raise ValueError(f"payload mass must be finite and non-negative, got {mass!r}")
    m.body_mass[m.body("payload").id] = mass
