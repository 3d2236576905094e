"""The closed loop of paper Section 4: plant + noisy sensor + control law in one lax.scan.

The loop lives here; its parts each in a module of their own: the reference (planned inside
the loop or streamed from a sampled task) in `reference`, the plant (RK4, substeps, delay
buffer, current loop, elastic joints, measurement; docs/MODEL.md, *Hardware plant*) in
`plant`, the running Summary and the metrics read from it in `metrics`. Each step: measure
(joint positions plus white noise, the rotor angle on two-mass joints, encoder counts), the
derivative of the error by backward difference (optionally low-pass filtered), the law's
torque with its own model (I_arm off by the scenario's error, m_hat(0) = 0), saturation, one
control period of the plant, the Summary. Each absent hardware field leaves the rigid,
ideal graph untouched.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..checks import positive_int
from . import controllers as ctl
from ..model.dynamics import platform_mass
from ..model.kinematics import chain_angles, chain_constants, chain_state, inverse_kinematics
from .metrics import DIVERGENCE_RAD, Summary, summary_init, summary_update  # noqa: F401
from ..precision import check_dtype
from .plant import (  # noqa: F401  (OMEGA_H, OMEGA_H_MAX, measure: re-exported, simulation's names before the split)
    OMEGA_H,
    OMEGA_H_MAX,
    PlantState,
    make_plant,
    measure,
    plant_init,
    plant_step,
    read,
    substeps_for,
)
from ..model.reference import reference
from ..model.robot import T3KR
from .scenarios import Scenario, out_of_domain, validate
from ..model.trajectory import Task, TaskPlan, default_horizon, pick_and_throw, sample_plan


class Rollout(NamedTuple):
    """A simulated run. Trajectory fields (N, ...) are None when simulated with record=False.

    t (N,); q true joints, q_d desired (N, 4); X true pose, X_d desired, Xdot true velocity
    (N, 4); tau commanded joint torque (N, 4) N m; m_hat (N,) kg; Lambda_p, Lambda_v (N, 4);
    m_tp (N,) true platform mass; mask (N,); release_times (8,); target (3,); tau_limit ()
    joint-side limit; gear_ratio (); summary; diverged; tau_applied (N, 4) the torque reaching
    the joints at t_k (after saturation, delay and the current loop; None with record=False or
    without delay, current loop and elastic joints); q_m (N, 4) the joint positions the
    controller read (the encoder: rotor or link side, noise, counts; None with record=False).
    """

    t: jax.Array | None
    q: jax.Array | None
    q_d: jax.Array | None
    X: jax.Array | None
    X_d: jax.Array | None
    Xdot: jax.Array | None
    tau: jax.Array | None
    m_hat: jax.Array | None
    Lambda_p: jax.Array | None
    Lambda_v: jax.Array | None
    m_tp: jax.Array | None
    mask: jax.Array | None
    release_times: jax.Array
    target: jax.Array
    tau_limit: jax.Array
    gear_ratio: jax.Array
    summary: Summary
    diverged: jax.Array
    tau_applied: jax.Array | None = None
    q_m: jax.Array | None = None


CHUNK = 16  # time steps per inner loop, see `chunked_scan`
SCHEDULES = {"carry": 2}  # gain schedules of `simulate`: name -> number of phases


def schedule_phases(schedule: str | None) -> int:
    """Phases of gain schedule `schedule` (1 for None: constant gains); ValueError for an unknown one."""
    if schedule is not None and not (isinstance(schedule, str) and schedule in SCHEDULES):
        raise ValueError(f"unknown gain schedule {schedule!r}; choose None or one of {', '.join(SCHEDULES)}")
    return SCHEDULES.get(schedule, 1)


def chunked_scan(body, carry, xs, n, unroll=1, chunk=CHUNK, wrap=None):
    """lax.scan(body, carry, xs) over n steps as an outer scan over chunks of `chunk` steps.

    Same results as one scan. Speed: XLA's CPU runtime runs a loop body's operations one after
    the other in the calling thread only when each buffer they touch is small (<= 512 bytes);
    a body that slices the whole (n, 4) input arrays is scheduled as a task graph instead, which
    costs more than the arithmetic. The inner loop sees (chunk, ...) slices only. wrap: applied
    to the inner loop (e.g. jax.checkpoint per chunk; benchmarks/chunk_sweep.py).
    """
    m = n // chunk * chunk
    tm = jax.tree_util.tree_map
    inner = lambda c, x: jax.lax.scan(body, c, x, unroll=unroll)
    inner = wrap(inner) if wrap is not None else inner
    carry, ys = jax.lax.scan(inner, carry, tm(lambda a: a[:m].reshape(m // chunk, chunk, *a.shape[1:]), xs))
    ys = tm(lambda a: a.reshape(m, *a.shape[2:]), ys)
    if m < n:
        carry, ys_tail = jax.lax.scan(body, carry, tm(lambda a: a[m:], xs), unroll=unroll)
        ys = tm(lambda a, b: jnp.concatenate([a, b]), ys, ys_tail)
    return carry, ys


def _cast(tree, dtype):
    return jax.tree_util.tree_map(
        lambda v: (
            jnp.asarray(v, dtype) if jnp.issubdtype(jnp.asarray(v).dtype, jnp.floating) or isinstance(v, float) else v
        ),
        tree,
    )


def simulate(
    robot: T3KR,
    controller: str,
    gains: dict,
    scenario: Scenario,
    key,
    task: Task | None = None,
    *,
    exact_sign: bool = False,
    record: bool = True,
    dtype=None,
    checkpoint: bool = False,
    unroll: int = 1,
    substeps: int | None = None,
    schedule: str | None = None,
) -> Rollout:
    """Closed-loop P&T run of law `controller` with `gains` under `scenario`.

    key: PRNG key of the sensor noise. task: the reference (default: the P&T task at
    scenario.a_max on the default horizon), a `Task` or a `TaskPlan` (`task_plan`): with
    record=False a plan is evaluated inside the time loop, so a batch of runs on their own
    tasks stores no per-run reference arrays (Monte Carlo; same results to round-off).
    exact_sign: sgn instead of its smooth surrogate. record: keep the trajectories (False: only the Summary, for tuning and
    Monte Carlo). dtype: cast robot, gains, scenario (e.g. jnp.float32). checkpoint: wrap the
    scan body in jax.checkpoint, so reverse-mode gradients store only the carry per step.
    unroll: time steps per iteration of the compiled loop (lax.scan's unroll; same results).
    substeps: RK4 steps of the plant per control period (default `substeps_for`: enough for the
    two-mass joint mode; 1 for a rigid plant).
    schedule: None, or "carry": gains scheduled over the task's phases, each gain with a leading
    axis of SCHEDULES["carry"] = 2 phases: [0] while no object is held, [1] from an object's
    grip (its pick dwell) to its release (the trajectory generator knows the phase).
    Jittable (controller, exact_sign, record, checkpoint, unroll, substeps static) and vmappable
    over gains, scenarios (which hardware fields are None is part of the structure: stack with
    `scenarios.stack`), keys and tasks. Bad names, gains or scenario fields raise ValueError
    (concrete values); traced ones (under jax.jit) that `validate` would refuse (a negative
    payload or gain, I_arm_error <= -1, a negative delay ...) flag the run as diverged, so its
    metrics are NaN. Shapes are checked either way.
    """
    ctl.check_name(controller)
    ctl.validate_gains(controller, gains, phases=schedule_phases(schedule))
    gains = {k: jnp.asarray(v) if isinstance(v, (list, tuple)) else v for k, v in gains.items()}  # lists: arrays
    validate(scenario)
    check_dtype(dtype)
    if dtype is not None:
        robot, gains, scenario = robot.astype(dtype), _cast(gains, dtype), _cast(scenario, dtype)
    if task is None:
        task = pick_and_throw(scenario.a_max, robot, n_steps=default_horizon())
    elif isinstance(task, TaskPlan) and record:
        task = sample_plan(task)
    positive_int(unroll, "unroll")
    if (
        scenario.joint_stiffness is not None
        and not isinstance(robot.I_act, jax.core.Tracer)
        and not float(robot.I_act) > 0
    ):
        raise ValueError("two-mass joints (scenario joint_stiffness) need a rotor inertia: T3KR.I_act > 0")
    if substeps is None:
        substeps = substeps_for(robot, scenario, task.dt)
    positive_int(substeps, "substeps")
    return simulate_jit(
        robot, controller, gains, scenario, key, task, exact_sign, record, checkpoint, unroll, int(substeps), schedule
    )


class Carry(NamedTuple):
    """The time loop's carry: platform pose X and velocity Xd, the law's state, the last error
    e_prev = q_d - q_m, the filtered de/dt, the last commanded torque, the running Summary,
    the plant's state and the carry of a planned reference (() when streamed)."""

    X: jax.Array
    Xd: jax.Array
    law: object
    e_prev: jax.Array
    de_f: jax.Array
    tau_prev: jax.Array
    summary: Summary
    plant: PlantState
    ref: tuple


@partial(jax.jit, static_argnums=(1, 6, 7, 8, 9, 10, 11))
def simulate_jit(
    robot,
    controller,
    gains,
    sc: Scenario,
    key,
    task: Task,
    exact_sign,
    record,
    checkpoint=False,
    unroll=1,
    n_sub=1,
    schedule=None,
):
    """The compiled loop behind `simulate` (static arguments by position, no input checks);
    `simulate_batch` vmaps it."""
    law = ctl.get(controller, exact_sign)
    dtype, dt = task.dt.dtype, task.dt
    n = task.n_steps if isinstance(task, TaskPlan) else task.t.shape[0]
    one = jnp.ones(4, dtype)
    ch = chain_constants(robot, dtype)  # plant constants, hoisted out of the time loop
    P = make_plant(robot, sc, ch, dt, n_sub)
    model = ctl.Model((1 + sc.I_arm_error) * P.I_plant * one, robot.g * robot.m_req * one, sc.m_hat0)
    lim = jnp.asarray(robot.tau_limit, dtype)
    alpha = sc.vel_tau / (sc.vel_tau + dt)
    noise = sc.noise_std * jax.random.normal(key, (n, 4), dtype)
    if sc.sensing is not None:  # the link encoder's own noise, [rotor, link] per step
        std = 0.0 if sc.link_noise_std is None else sc.link_noise_std
        noise = jnp.concatenate([noise, std * jax.random.normal(jax.random.fold_in(key, 1), (n, 4), dtype)], -1)
    src = reference(task, robot, model, sc.payloads, noise, P.grav, bool(schedule))
    X0 = src.first.X
    p0, div0 = plant_init(P, X0, src.Xd0, src.first.m_tp)
    div0 = div0 | out_of_domain(sc) | ctl.gains_out_of_domain(gains)  # traced bad input: flagged, not computed
    e0 = src.first.ref.q - read(P, inverse_kinematics(robot, X0), p0, src.first.noise)[1]
    # A gain schedule picks each step's gains by phase (static: absent, the graph is unchanged).
    phase_gains = lambda held: jax.tree_util.tree_map(lambda a: jnp.where(held, a[1], a[0]), gains)
    carry0 = Carry(
        X0,
        src.Xd0,
        law.init(phase_gains(False) if schedule else gains, model, src.first.ref),
        e0,
        jnp.zeros(4, dtype),
        jnp.zeros(4, dtype),
        summary_init(dtype, div0),
        p0,
        src.cur0,
    )

    def body(c: Carry, x):
        st, cur = src.at(c.ref, x)
        g = phase_gains(st.held) if schedule else gains
        log = law.log(g, c.law) if record else None  # state used at this step
        cs = chain_state(ch, c.X)
        q = chain_angles(cs)
        qm, qv = read(P, q, c.plant, st.noise)  # position reading, velocity source (the same one encoder)
        # de/dt by backward difference of the error signal e = q_d - q_m (optionally low-pass
        # filtered), as a digital PD differentiates it; meas.qd = qd_d - de/dt.
        de = alpha * c.de_f + (1 - alpha) * ((st.ref.q - qv) - c.e_prev) / dt
        tau, law_state = law.step(g, c.law, ctl.Meas(qm, st.ref.qd - de), st.ref, model, dt)
        tau_app = jnp.where(sc.saturate > 0, jnp.clip(tau, -lim, lim), tau)
        Xn, Xdn, p, tau_j = plant_step(P, c.X, c.Xd, cs, c.plant, tau_app, platform_mass(robot, st.m_tp, dtype))
        bad = ~jnp.all(jnp.isfinite(p.theta)) if P.flex else None
        s = summary_update(
            c.summary, st.mask, c.X, c.Xd, st.X, q, st.ref.q, tau, c.tau_prev, lim, st.k, task.release_index, dt, bad
        )
        out = (q, c.X, c.Xd, tau, log, tau_j if P.hw else None, qm) if record else None
        return Carry(Xn, Xdn, law_state, st.ref.q - qv, de, tau, s, p, cur), out

    end, ys = chunked_scan(jax.checkpoint(body) if checkpoint else body, carry0, src.xs, n, unroll)
    return _rollout(robot, task, src, lim, end, ys if record else None)


def _rollout(robot, task, src, lim, end: Carry, ys) -> Rollout:
    """The Rollout of the scan's final carry and its recorded outputs (None: the summary only)."""
    summ, traj, tau_applied, q_m = end.summary, [None] * 12, None, None
    if ys is not None:
        q, X, Xd, tau, lg, tau_applied, q_m = ys
        traj = [
            task.t,
            q,
            task.q,
            X,
            task.X,
            Xd,
            tau,
            lg["m_hat"],
            lg["Lambda_p"],
            lg["Lambda_v"],
            src.xs[3],
            task.mask,
        ]
    gear = jnp.asarray(robot.gear_ratio, lim.dtype)
    return Rollout(*traj, task.release_times, task.target, lim, gear, summ, summ.diverged, tau_applied, q_m)
