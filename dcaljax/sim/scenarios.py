"""Simulation scenarios: S1 (payload changes, 4.2 G) and S2 (speed, 9 G) of paper Section 4.2,
and their hardware-faithful twins S1-hw, S2-hw (docs/MODEL.md, *Hardware plant*)."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.robot import G0
from ..model.trajectory import PAYLOADS
from ..precision import check_dtype
from ..rules import FINITE, NON_NEGATIVE, NOT_NAN, POSITIVE, WHOLE, Rule, broken, first_broken, one_of


class Scenario(NamedTuple):
    """Operating conditions of one run (a pytree: stack scenarios to vmap over them).

    a_max () m/s^2 maximum acceleration of the reference; payloads (8,) kg object masses;
    I_arm_error () relative error of the controller's I_arm (I_hat = (1 + err) I_arm);
    noise_std () rad, white noise on measured joint positions; vel_tau () s, time constant
    of the first-order filter on the backward-difference velocity (0: none);
    viscous, coulomb (4,) unmodelled friction Gamma_d (N m s/rad, N m); tau_dist (4,) constant
    torque disturbance (N m); saturate () 1 to clip torques at the joint-side limit;
    m_hat0 () kg, the controller's initial platform-mass estimate (paper: 0).

    Hardware effects (docs/MODEL.md). None = absent from the computation (S1, S2): the
    simulator's graph is then today's rigid, ideal one. A number puts the effect in the graph,
    where its off value (below) gives the ideal plant again, so batches may mix values:
    delay_steps () int, whole control periods between a measurement and the torque it
    produces (off 0, at most DELAY_MAX); torque_bw_hz () Hz, bandwidth of the current loop,
    a first-order lag on the torque (off inf); encoder_counts () counts per motor revolution
    of the position encoder, read behind the gear ratio (off 0: no quantisation);
    joint_stiffness () N m/rad, joint_damping () N m s/rad, joint side: two-mass joints,
    rotor and rear arm coupled by a spring-damper (off inf: rigid); I_act_motor_side ()
    1 to read Table 1's I_act as the rotor inertia, seen as N^2 I_act at the joint (off 0).

    Sensing (`SENSING_FIELDS`; None: the encoder on the rotor alone, today's graph): sensing ()
    0 the rotor encoder (position and velocity), 1 a link encoder after the spring (both), 2 both
    encoders: position from the link, velocity from the rotor; link_counts () counts per
    revolution of the link encoder (at the joint, no gear; 0: no quantisation); link_noise_std ()
    rad, its white noise (the rotor encoder keeps noise_std and encoder_counts).
    """

    a_max: jax.Array
    payloads: jax.Array
    I_arm_error: jax.Array
    noise_std: jax.Array
    vel_tau: jax.Array
    viscous: jax.Array
    coulomb: jax.Array
    tau_dist: jax.Array
    saturate: jax.Array
    m_hat0: jax.Array
    delay_steps: jax.Array | None = None
    torque_bw_hz: jax.Array | None = None
    encoder_counts: jax.Array | None = None
    joint_stiffness: jax.Array | None = None
    joint_damping: jax.Array | None = None
    I_act_motor_side: jax.Array | None = None
    sensing: jax.Array | None = None
    link_counts: jax.Array | None = None
    link_noise_std: jax.Array | None = None


HW_FIELDS = ("delay_steps", "torque_bw_hz", "encoder_counts", "joint_stiffness", "joint_damping", "I_act_motor_side")
SENSING_FIELDS = ("sensing", "link_counts", "link_noise_std")
SENSING_OFF = dict(sensing=0, link_counts=0.0, link_noise_std=0.0)  # the rotor encoder alone
HW_OFF = dict(
    delay_steps=0,
    torque_bw_hz=np.inf,
    encoder_counts=0.0,
    joint_stiffness=np.inf,
    joint_damping=0.0,
    I_act_motor_side=0.0,
)  # the value of each hardware field that gives the ideal plant
DELAY_MAX = 8  # control periods; the length of the simulator's torque buffer
VECTOR_FIELDS = {"payloads": 8, "viscous": 4, "coulomb": 4, "tau_dist": 4}  # field -> length of its last axis
_COUNTS = ("encoder_counts", "link_counts")
_INF_OK = ("torque_bw_hz", "joint_stiffness")  # inf: the ideal current loop, the rigid joint
_DELAY = Rule(
    lambda xp, a: (a < 0) | (a > DELAY_MAX) | (a != xp.round(a)),
    f"must be a whole number of control periods in 0..{DELAY_MAX}",
)
# Every field's domain (rules.Rule), behind both `validate` (ValueError) and `out_of_domain` (traced).
RULES = {
    "a_max": (FINITE, NON_NEGATIVE),
    "payloads": (FINITE, NON_NEGATIVE),
    "I_arm_error": (FINITE, Rule(lambda xp, a: a <= -1, "must be > -1 (a positive inertia)")),
    "noise_std": (FINITE, NON_NEGATIVE),
    "vel_tau": (FINITE, NON_NEGATIVE),
    "viscous": (FINITE, NON_NEGATIVE),
    "coulomb": (FINITE, NON_NEGATIVE),
    "tau_dist": (FINITE,),
    "saturate": (FINITE,),
    "m_hat0": (FINITE, NON_NEGATIVE),
    "delay_steps": (FINITE, _DELAY),
    "torque_bw_hz": (NOT_NAN, Rule(POSITIVE.bad, "must be positive (inf: ideal)")),
    "encoder_counts": (FINITE, NON_NEGATIVE, Rule(WHOLE.bad, "must be a whole number of counts (0: none)")),
    "joint_stiffness": (NOT_NAN, Rule(POSITIVE.bad, "must be positive (inf: ideal)")),
    "joint_damping": (FINITE, NON_NEGATIVE),
    "I_act_motor_side": (FINITE, one_of((0, 1), "must be 0 or 1")),
    "sensing": (FINITE, one_of((0, 1, 2), "must be 0 (rotor), 1 (link) or 2 (both)")),
    "link_counts": (FINITE, NON_NEGATIVE, Rule(WHOLE.bad, "must be a whole number of counts (0: none)")),
    "link_noise_std": (FINITE, NON_NEGATIVE),
}

NOISE_STD = 1e-5  # rad; docs/MODEL.md


def _hw_leaf(name, v, dtype):
    if v is None or isinstance(v, jax.core.Tracer):
        return v
    if name in ("delay_steps", "sensing"):
        a = np.asarray(v)
        if a.dtype.kind == "f" and np.all(np.isfinite(a)) and np.all(a == np.round(a)):
            a = a.astype(np.int32)  # 1.0 is a whole number of periods; 1.5 is refused by validate
        return jnp.asarray(a) if a.dtype.kind in "iu" else jnp.asarray(a, dtype)
    return jnp.asarray(v, dtype)


def make_scenario(
    a_max,
    payloads=PAYLOADS,
    I_arm_error=0.10,
    noise_std=NOISE_STD,
    vel_tau=0.0,
    viscous=0.0,
    coulomb=0.0,
    tau_dist=0.0,
    saturate=False,
    m_hat0=0.0,
    dtype=None,
    **hw,
) -> Scenario:
    """A Scenario from scalars or arrays (broadcast to the field shapes). Hardware and sensing
    fields (`HW_FIELDS`, `SENSING_FIELDS`) are keywords too; left out they are None (absent). `simulate` validates."""
    dtype = check_dtype(dtype) or jnp.result_type(float)
    bad = set(hw) - set(HW_FIELDS) - set(SENSING_FIELDS)
    if bad:
        raise TypeError(f"make_scenario got unexpected field(s) {', '.join(sorted(bad))}")
    f = lambda v, shape=(): jnp.broadcast_to(jnp.asarray(v, dtype), shape)
    sc = Scenario(
        f(a_max),
        f(payloads, (8,)),
        f(I_arm_error),
        f(noise_std),
        f(vel_tau),
        f(viscous, (4,)),
        f(coulomb, (4,)),
        f(tau_dist, (4,)),
        f(float(saturate)),
        f(m_hat0),
        **{k: _hw_leaf(k, v, dtype) for k, v in hw.items()},
    )
    return sc


def hardware() -> dict:
    """The hardware fields of S1-hw / S2-hw (sources and computations: docs/MODEL.md):
    1-sample computation delay, 1 kHz current loop, 17-bit motor encoder, two-mass joints of
    5e4 N m/rad damped at about 3 % of critical, I_act read as the rotor inertia behind the reducer."""
    return dict(
        delay_steps=1,
        torque_bw_hz=1000.0,
        encoder_counts=2.0**17,
        joint_stiffness=5.0e4,
        joint_damping=6.0,
        I_act_motor_side=1.0,
    )


_NAMED = {"S1": dict(a_max=4.2 * G0), "S2": dict(a_max=9.0 * G0)}
_HW_NAMED = {"S1-hw": "S1", "S2-hw": "S2"}
NAMES = tuple(_NAMED) + tuple(_HW_NAMED)


def scenario(name: str, **overrides) -> Scenario:
    """The paper's scenarios "S1" (4.2 G) and "S2" (9 G), 10 % I_arm error, noisy joints, and
    "S1-hw", "S2-hw": the same with every hardware effect on (`hardware()`)."""
    if name in _HW_NAMED:
        return make_scenario(**{**_NAMED[_HW_NAMED[name]], **hardware(), **overrides})
    if name not in _NAMED:
        raise ValueError(f"unknown scenario {name!r}; choose one of {', '.join(NAMES)}")
    return make_scenario(**{**_NAMED[name], **overrides})


def is_hardware(sc: Scenario) -> bool:
    """Whether sc has a hardware field (a two-mass, delayed, ... plant: `HW_FIELDS`)."""
    return any(getattr(sc, f) is not None for f in HW_FIELDS)


def hw_value(sc: Scenario, name: str):
    """The value of hardware field `name` of sc: its off value (`HW_OFF`) when absent."""
    v = getattr(sc, name)
    return HW_OFF[name] if v is None else v


def stack(scenarios) -> Scenario:
    """Stack a sequence of scenarios into one batched Scenario (leading axis). A hardware field
    absent from some but not all of them takes its off value there."""
    scenarios = list(scenarios)
    fill = {}
    off = {**HW_OFF, **SENSING_OFF}
    for name in (*HW_FIELDS, *SENSING_FIELDS):
        vals = [getattr(s, name) for s in scenarios]
        if any(v is None for v in vals) and not all(v is None for v in vals):
            ref = next(v for v in vals if v is not None)
            fill[name] = jnp.asarray(off[name], jnp.asarray(ref).dtype)
    if fill:
        scenarios = [s._replace(**{k: v for k, v in fill.items() if getattr(s, k) is None}) for s in scenarios]
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *scenarios)


def validate(sc: Scenario) -> Scenario:
    """ValueError naming the field for: a vector field of the wrong length (payloads 8,
    viscous, coulomb, tau_dist 4; traced ones too), a value outside its domain (`RULES`: non-finite
    values (inf allowed for torque_bw_hz and joint_stiffness), negative std, masses, friction,
    damping or counts, I_arm_error <= -1, a delay that is not a whole number in 0..DELAY_MAX, a
    bandwidth or stiffness <= 0, a fractional encoder count), joint_damping without
    joint_stiffness (concrete values only)."""
    for name, v in zip(Scenario._fields, sc):
        if name in VECTOR_FIELDS and np.shape(v)[-1:] != (VECTOR_FIELDS[name],):
            raise ValueError(
                f"scenario field {name} must have a last axis of {VECTOR_FIELDS[name]}, got shape {np.shape(v)}"
            )
        if v is None or isinstance(v, jax.core.Tracer):
            continue
        a = np.asarray(v)
        if a.dtype.kind not in "biuf":
            raise ValueError(f"scenario field {name} must be numeric, got {v!r}")
        rule = first_broken(RULES[name], a)
        if rule is not None:
            raise ValueError(f"scenario field {name} {rule.what}: {a.astype(float)}")
    if sc.joint_damping is not None and sc.joint_stiffness is None:
        raise ValueError("scenario field joint_damping needs joint_stiffness (the damper sits in the elastic joint)")
    for name in ("link_counts", "link_noise_std"):
        if getattr(sc, name) is not None and sc.sensing is None:
            raise ValueError(f"scenario field {name} needs sensing (1: link encoder, 2: both)")
    return sc


def out_of_domain(sc: Scenario):
    """The jitted path's `validate` (the same `RULES`): True (per run) where sc holds a value
    `validate` refuses, so that `simulate` flags the run as diverged instead of returning a
    plausible number."""
    return jnp.any(jnp.stack([broken(RULES[name], v) for name, v in zip(Scenario._fields, sc) if v is not None]))
