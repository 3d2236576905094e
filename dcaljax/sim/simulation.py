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

import jax
import jax.numpy as jnp

from ..checks import positive_int
from ..model.kinematics import chain_constants
from ..model.robot import T3KR
from ..model.trajectory import Task, TaskPlan, default_horizon, pick_and_throw, sample_plan
from ..precision import check_dtype
from . import controllers as ctl
from .plant import make_plant, substeps_for
from .rollout import Rollout, rollout
from .scenarios import Scenario, validate
from .step import MAX_KNOTS, init, knots_of, make_law, step


CHUNK = 16  # time steps per inner loop, see `chunked_scan`
SCHEDULES = {"carry": 2}  # gain schedules of `simulate`: name -> number of phases (and "time:K")


def schedule_phases(schedule: str | None) -> int:
    """Phases of gain schedule `schedule` (1 for None: constant gains; K knots for "time:K");
    ValueError for an unknown one."""
    if knots_of(schedule):
        return knots_of(schedule)
    if schedule is not None and not (isinstance(schedule, str) and schedule in SCHEDULES):
        raise ValueError(
            f"unknown gain schedule {schedule!r}; choose None, time:K (2 <= K <= {MAX_KNOTS}) or one of {', '.join(SCHEDULES)}"
        )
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


def checked(robot, controller, gains, scenario, task, *, record, dtype=None, substeps=None, schedule=None):
    """The inputs of a closed-loop run checked (ValueError naming what is wrong) and completed:
    (robot, gains, scenario cast to `dtype`, the task (the default P&T task; a plan sampled when
    recorded), the substeps (default `substeps_for`)). Every plant's loop checks its inputs here."""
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
    if (
        scenario.joint_stiffness is not None
        and not isinstance(robot.I_act, jax.core.Tracer)
        and not float(robot.I_act) > 0
    ):
        raise ValueError("two-mass joints (scenario joint_stiffness) need a rotor inertia: T3KR.I_act > 0")
    substeps = substeps_for(robot, scenario, task.dt) if substeps is None else substeps
    positive_int(substeps, "substeps")
    return robot, gains, scenario, task, int(substeps)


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
    grip (its pick dwell) to its release (the trajectory generator knows the phase); or "time:K":
    a leading axis of K knots, evenly over the default horizon, smoothly interpolated in time
    (`step.knot_gains`).
    Jittable (controller, exact_sign, record, checkpoint, unroll, substeps static) and vmappable
    over gains, scenarios (which hardware fields are None is part of the structure: stack with
    `scenarios.stack`), keys and tasks. Bad names, gains or scenario fields raise ValueError
    (concrete values); traced ones (under jax.jit) that `validate` would refuse (a negative
    payload or gain, I_arm_error <= -1, a negative delay ...) flag the run as diverged, so its
    metrics are NaN. Shapes are checked either way.
    """
    robot, gains, scenario, task, substeps = checked(
        robot, controller, gains, scenario, task, record=record, dtype=dtype, substeps=substeps, schedule=schedule
    )
    positive_int(unroll, "unroll")
    return simulate_jit(
        robot,
        controller,
        gains,
        scenario,
        key,
        task,
        exact_sign=exact_sign,
        record=record,
        checkpoint=checkpoint,
        unroll=unroll,
        substeps=substeps,
        schedule=schedule,
    )


@partial(
    jax.jit, static_argnames=("controller", "exact_sign", "record", "checkpoint", "unroll", "substeps", "schedule")
)
def simulate_jit(
    robot,
    controller: str,
    gains,
    sc: Scenario,
    key,
    task: Task,
    *,
    exact_sign: bool = False,
    record: bool = True,
    checkpoint: bool = False,
    unroll: int = 1,
    substeps: int = 1,
    schedule: str | None = None,
) -> Rollout:
    """The compiled loop behind `simulate` (no input checks; static arguments by name):
    `lax.scan` of `step.step` over the task. `simulate_batch` vmaps it."""
    dtype, dt = task.dt.dtype, task.dt
    n = task.n_steps if isinstance(task, TaskPlan) else task.t.shape[0]
    P = make_plant(robot, sc, chain_constants(robot, dtype), dt, substeps)  # constants hoisted out of the loop
    noise = sc.noise_std * jax.random.normal(key, (n, 4), dtype)
    if sc.sensing is not None:  # the link encoder's own noise, [rotor, link] per step
        std = 0.0 if sc.link_noise_std is None else sc.link_noise_std
        noise = jnp.concatenate([noise, std * jax.random.normal(jax.random.fold_in(key, 1), (n, 4), dtype)], -1)
    law = make_law(robot, controller, gains, sc, noise, task, P, exact_sign, record, schedule)
    body = lambda c, x: step(P, law, c, x)
    end, ys = chunked_scan(
        jax.checkpoint(body) if checkpoint else body, init(P, law, robot, sc, gains), law.reference.xs, n, unroll
    )
    return rollout(robot, task, law.reference, P.lim, end.summary, ys if record else None)
