"""The closed loop's step: one control period of plant + sensor + law, a pure function.

    carry, out = step(plant, law, carry, inputs)

in named stages: `reference` (the desired motion at step k: the law's reference source), the
sensor (`Plant.read`: what the encoder reads of the plant's state), `control` (the velocity
estimate and the law's torque), the drive (saturation, then `Plant.advance`: delay, current
loop) and the integration of one period (`Plant.advance`), and the running `Summary`. `simulate`
is `lax.scan` over it; any plant with the `Plant` interface (`joints`, `read`, `advance`,
`failed`, `dt`, `lim`, `M_ip`) runs under the same step: the rigid and hardware plant of
`dcaljax.sim.plant`, or a plant integrated outside JAX (the MuJoCo robot), whose `advance`
returns the drive and leaves the integration to its host.

`law` is a `Law` (`make_law`): the controller's functions, gains, model and reference source;
`plant` a `Plant` (`dcaljax.sim.plant.make_plant`); `carry` a `Carry` (`init`); `inputs` one
element of `law.reference.xs` (the scan's inputs).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..model.kinematics import chain_state, inverse_kinematics, pose_of_reading
from ..model.reference import Reference, Step, reference
from ..model.trajectory import default_horizon
from ..model.robot import out_of_domain as robot_out_of_domain
from . import controllers as ctl
from .summary import Summary, summary_init, summary_update
from .scenarios import out_of_domain


class Law(NamedTuple):
    """The controller side of the loop: controller (init, step, log), gains (each with a leading
    phase axis when `schedule`), model (what the law knows), reference (the desired motion's
    source), alpha = vel_tau / (vel_tau + dt) of the velocity estimate's filter, schedule (the
    gains are picked per step by phase, an object held or not: True or "carry"; or in time:
    "time:K", `knot_gains`), record (the step outputs the
    trajectories; static)."""

    controller: ctl.Controller
    gains: dict
    model: ctl.Model
    reference: Reference
    alpha: jax.Array
    schedule: bool | str | None
    record: bool


class Carry(NamedTuple):
    """The loop's carry: platform pose X and velocity Xd, the law's state, the last error
    e_prev = q_d - q_m, the filtered de/dt, the last commanded torque, the running Summary,
    the plant's state and the carry of a planned reference (() when streamed)."""

    X: jax.Array
    Xd: jax.Array
    law: object
    e_prev: jax.Array
    de_f: jax.Array
    tau_prev: jax.Array
    summary: Summary
    plant: object
    ref: tuple


class Out(NamedTuple):
    """What a recorded step outputs: true joints q, pose X, velocity Xd, commanded torque tau,
    the law's log, the torque at the joints tau_j (None without a drive state) and the reading q_m."""

    q: jax.Array
    X: jax.Array
    Xd: jax.Array
    tau: jax.Array
    log: dict
    tau_j: jax.Array | None
    q_m: jax.Array


def law_model(robot, sc, plant) -> ctl.Model:
    """What a law knows: the plant's rigid-equivalent inertia off by sc.I_arm_error, g m_req, m_hat(0)."""
    one = jnp.ones(4, plant.dt.dtype)
    return ctl.Model((1 + sc.I_arm_error) * plant.I_plant * one, robot.g * robot.m_req * one, sc.m_hat0)


def make_law(robot, controller: str, gains, sc, noise, task, plant, exact_sign: bool, record: bool, schedule: bool):
    """The Law of `controller` with `gains` under scenario sc on `plant`: its model (`law_model`) and
    the reference source of `task` (a Task or a TaskPlan) with the sensor's noise (n, 4 or 8)."""
    model = law_model(robot, sc, plant)
    src = reference(task, robot, model, sc.payloads, noise, plant.grav, phased(schedule))
    return law_with(controller, gains, sc, model, src, plant, exact_sign, record, schedule)


def law_with(controller: str, gains, sc, model, src: Reference, plant, exact_sign, record, schedule) -> Law:
    """The Law of `controller` with `gains`, `model` and reference source `src` (e.g. a streamed
    reference whose inputs a host passes step by step)."""
    alpha = sc.vel_tau / (sc.vel_tau + plant.dt)
    return Law(ctl.get(controller, exact_sign), gains, model, src, alpha, schedule, record)


MAX_KNOTS = 64


def knots_of(schedule) -> int:
    """K of a time schedule 'time:K' (2 <= K <= MAX_KNOTS), 0 for any other schedule."""
    if not (isinstance(schedule, str) and schedule.startswith("time:")):
        return 0
    K = schedule[5:]
    if not (K.isdigit() and 2 <= int(K) <= MAX_KNOTS):
        raise ValueError(f"gain schedule {schedule!r}: time:K needs an integer 2 <= K <= {MAX_KNOTS}")
    return int(K)


def phased(schedule) -> bool:
    """Whether `schedule` picks gains by the task's phase (an object held: "carry", or True)."""
    return bool(schedule) and not knots_of(schedule)


def knot_gains(gains, k, K: int):
    """The gains at step k of a time schedule: K knots g_0..g_K-1 (each gain's leading axis) evenly
    over the default horizon H, g(k) = g_i + s(a) (g_i+1 - g_i) at x = k (K - 1) / (H - 1) = i + a,
    s(a) = a^2 (3 - 2 a): C1 in time, between its knots (positive gains stay positive), and
    exactly g_i where the knots are equal."""
    x = jnp.clip(k * ((K - 1) / (default_horizon() - 1)), 0.0, K - 1.0)
    i = jnp.minimum(jnp.floor(x).astype(jnp.int32), K - 2)
    a = x - i
    s = a * a * (3.0 - 2.0 * a)
    return jax.tree_util.tree_map(lambda g: g[i] + s * (g[i + 1] - g[i]), gains)


def phase_gains(law: Law, held, k=0):
    """The gains of step k: a schedule's phase (held: an object is gripped), a time schedule's
    (`knot_gains`) or the constant gains."""
    if not law.schedule:
        return law.gains
    if knots_of(law.schedule):
        return knot_gains(law.gains, k, knots_of(law.schedule))
    return jax.tree_util.tree_map(lambda a: jnp.where(held, a[1], a[0]), law.gains)


def init(plant, law: Law, robot, sc, gains) -> Carry:
    """The carry at t = 0: the platform at the reference's first pose and velocity, the plant at
    rest under its holding torque (`Plant.init`), the law's initial state, the empty Summary
    (diverged at once for traced input `validate` would refuse, or a joint mode the integrator
    cannot resolve)."""
    dtype = plant.dt.dtype
    src = law.reference
    X0 = src.first.X
    p0, div0 = plant.init(X0, src.Xd0, src.first.m_tp)
    div0 = div0 | out_of_domain(sc) | ctl.gains_out_of_domain(gains) | robot_out_of_domain(robot)  # traced bad input
    e0 = src.first.ref.q - plant.read(inverse_kinematics(robot, X0), p0, src.first.noise)[1]
    zero = jnp.zeros(4, dtype)
    law0 = law.controller.init(phase_gains(law, False), law.model, src.first.ref)
    return Carry(X0, src.Xd0, law0, e0, zero, zero, summary_init(dtype, div0), p0, src.cur0)


def control(law: Law, g, c: Carry, st: Step, qm, qv, dt):
    """(de/dt, tau, law state): the error's derivative by backward difference of the error signal
    e = q_d - q_m (optionally low-pass filtered), as a digital PD differentiates it, then the law's
    torque with meas.qd = qd_d - de/dt."""
    de = law.alpha * c.de_f + (1 - law.alpha) * ((st.ref.q - qv) - c.e_prev) / dt
    tau, state = law.controller.step(g, c.law, ctl.Meas(qm, st.ref.qd - de), st.ref, law.model, dt)
    return de, tau, state


def step(plant, law: Law, c: Carry, inputs):
    """One control period (module doc): (the next Carry, the step's Out or None unless law.record)."""
    st, cur = law.reference.at(c.ref, inputs)  # reference
    g = phase_gains(law, st.held, st.k)
    log = law.controller.log(g, c.law) if law.record else None  # the law's state used at this step
    cs, q = plant.joints(c.X, c.plant)
    qm, qv = plant.read(q, c.plant, st.noise)  # sensor: position reading, velocity source
    de, tau, law_state = control(law, g, c, st, qm, qv, plant.dt)  # law
    tau_app = jnp.where(plant.saturate > 0, jnp.clip(tau, -plant.lim, plant.lim), tau)  # drive: saturation
    Xn, Xdn, p, tau_j = plant.advance(c.X, c.Xd, cs, c.plant, tau_app, plant.M_ip(st.m_tp))  # drive, integrate
    X_m = pose_of_reading(plant.ch, c.X, chain_state(plant.ch, c.X) if cs is None else cs, qm)  # what FK of q_m gives
    s = summary_update(
        c.summary,
        st,
        c.X,
        c.Xd,
        q,
        X_m,
        tau,
        c.tau_prev,
        plant.lim,
        law.reference.release_index,
        plant.dt,
        plant.failed(p),
    )
    out = Out(q, c.X, c.Xd, tau, log, tau_j if plant.hw else None, qm) if law.record else None
    return Carry(Xn, Xdn, law_state, st.ref.q - qv, de, tau, s, p, cur), out
