"""Pick-and-throw reference (paper Section 4.1, Fig. 2): jerk-limited S-curves and ballistics.

Every motion is a rest-to-rest S-curve along a straight line: seven phases of constant
jerk (+j, 0, -j, 0, -j, 0, +j) with |jerk| <= j_max, |acc| <= a_max, |vel| <= v_max,
evaluated in closed form (a cubic per phase) at any time. A throw runs from pick P_i
along a straight line through the release point P_ri to a stop point; its cruise speed is
the ballistic speed that lands the object on the target P_f, and P_ri sits in the cruise
phase, so a larger a_max keeps the same path and the same throws. The geometry (picks,
release points, stop points) is fixed by `TaskGeometry`; only the timing depends on a_max.
The jerk limit is j_max = a_max / T_JERK (the acceleration ramps in T_JERK seconds).
"""

from __future__ import annotations

import dataclasses
from functools import lru_cache, partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..checks import positive_int
from .kinematics import ik_derivatives, reachable
from .robot import G0, T3KR

T_JERK = 0.02  # s, acceleration ramp time: j_max = a_max / T_JERK
A_MIN_DESIGN = 4.2 * G0  # m/s^2: the geometry makes this the smallest a_max that throws (paper S1)
V_MOVE = 2.5  # m/s, speed limit of the moves between throws
T_DWELL = 0.05  # s, rest at each pick (gripping) and at P0 before the task
DT = 4e-4  # s, the paper's fixed step


class SCurve(NamedTuple):
    """A rest-to-rest jerk-limited profile of length D: phase durations (7,) and jerks (7,)."""

    durations: jax.Array
    jerks: jax.Array

    @property
    def T(self):
        return jnp.sum(self.durations, -1)


def scurve(D, v_max, a_max, j_max) -> SCurve:
    """Time-optimal rest-to-rest S-curve over distance D >= 0 under the three limits.

    Handles every case in closed form: cruise or not, a_max reached or not. Jittable and
    vmappable over all arguments.
    """
    D, v_max, a_max, j_max = jnp.broadcast_arrays(*map(jnp.asarray, (D, v_max, a_max, j_max)))
    D = jnp.maximum(D, 0.0)
    # Peak speed if v_max is reached: v_max. Otherwise the speed that covers D with no cruise.
    reach_a = v_max * j_max >= a_max**2
    Ta_v = jnp.where(reach_a, a_max / j_max + v_max / a_max, 2 * jnp.sqrt(v_max / j_max))
    cruise = D >= v_max * Ta_v
    # No cruise: peak speed v solves D = v Ta(v).
    v_a = a_max * (-a_max / j_max + jnp.sqrt((a_max / j_max) ** 2 + 4 * D / a_max)) / 2  # a_max reached
    v_na = (D**2 * j_max / 4) ** (1 / 3)  # a_max not reached
    v_nc = jnp.where(v_a >= a_max**2 / j_max, v_a, v_na)
    v = jnp.where(cruise, v_max, v_nc)
    a_p = jnp.minimum(a_max, jnp.sqrt(v * j_max))
    Tj = a_p / j_max
    Ta = jnp.where(a_p >= a_max, Tj + v / a_max, 2 * Tj)
    Tv = jnp.where(cruise, (D - v * Ta) / jnp.where(v > 0, v, 1.0), 0.0)
    z = jnp.zeros_like(Tj)
    durations = jnp.stack([Tj, Ta - 2 * Tj, Tj, jnp.maximum(Tv, 0.0), Tj, Ta - 2 * Tj, Tj], -1)
    durations = jnp.maximum(durations, 0.0)
    j = j_max
    jerks = jnp.stack([j, z, -j, z, -j, z, j], -1)
    return SCurve(durations, jerks)


def _phase_starts(c: SCurve):
    """State (s, v, a) at the start of each of the 7 phases, by exact cubic integration."""
    s = v = a = jnp.zeros_like(c.durations[..., 0])
    out = []
    for k in range(7):
        out.append(jnp.stack([s, v, a], -1))
        T, jk = c.durations[..., k], c.jerks[..., k]
        s, v, a = s + v * T + a * T**2 / 2 + jk * T**3 / 6, v + a * T + jk * T**2 / 2, a + jk * T
    return jnp.stack(out, -2)  # (..., 7, 3)


def scurve_eval(c: SCurve, t):
    """Position, velocity, acceleration, jerk of the S-curve at times t (clamped to [0, T])."""
    t = jnp.clip(t, 0.0, c.T)
    ends = jnp.cumsum(c.durations, -1)
    k = jnp.clip(jnp.sum(t[..., None] >= ends, -1), 0, 6)
    start = jnp.take_along_axis(ends - c.durations, k[..., None], -1)[..., 0]
    s0, v0, a0 = jnp.moveaxis(jnp.take_along_axis(_phase_starts(c), k[..., None, None], -2)[..., 0, :], -1, 0)
    jk = jnp.take_along_axis(c.jerks, k[..., None], -1)[..., 0]
    tau = t - start
    return (s0 + v0 * tau + a0 * tau**2 / 2 + jk * tau**3 / 6, v0 + a0 * tau + jk * tau**2 / 2, a0 + jk * tau, jk)


def accel_distance(v, a_max, j_max):
    """Distance a rest-to-v S-curve needs (a_max reached when v >= a_max^2/j_max)."""
    return jnp.where(v * j_max >= a_max**2, v * (v / a_max + a_max / j_max) / 2, v * jnp.sqrt(v / j_max))


def min_accel_for(v, s):
    """Smallest a_max (with j_max = a_max/T_JERK) whose rest-to-v S-curve fits in distance s."""
    # s = v (v/a + T_JERK)/2 when a_max is reached (v >= a T_JERK): a = v^2 / (2 s - v T_JERK).
    a = v**2 / (2 * s - v * T_JERK)
    return np.where((2 * s - v * T_JERK > 0) & (v >= a * T_JERK), a, np.inf)


# ------------------------------------------------------------------------------ ballistics


def ballistic_speed(P_r, P_f, elevation, g=G0):
    """Launch speed from P_r at `elevation` (rad) towards P_f so a point mass lands on P_f."""
    dh = np.hypot(*(P_f[:2] - P_r[:2]))
    dz = P_f[2] - P_r[2]
    return np.sqrt(g * dh**2 / (2 * np.cos(elevation) ** 2 * (dh * np.tan(elevation) - dz)))


def ballistic_flight(P_r, V_r, z_land, n=60, g=G0):
    """Free flight of an object released at P_r (3,) with velocity V_r (3,) until z = z_land.

    Returns (landing point (3,), sampled path (n, 3)). Jittable; batch with vmap.
    """
    vz, dz = V_r[2], P_r[2] - z_land
    t_f = (vz + jnp.sqrt(vz**2 + 2 * g * dz)) / g
    ts = jnp.linspace(0.0, 1.0, n)[:, None] * t_f
    path = P_r + V_r * ts - 0.5 * g * ts**2 * jnp.array([0.0, 0.0, 1.0])
    return path[-1], path


# ------------------------------------------------------------------------- task geometry


class TaskGeometry(NamedTuple):
    """Waypoints of the P&T task (m, psi = 0 throughout), see docs/MODEL.md."""

    P0: np.ndarray  # (3,) home
    picks: np.ndarray  # (8, 3)
    releases: np.ndarray  # (8, 3)
    stops: np.ndarray  # (8, 3)
    v_release: np.ndarray  # (8,) cruise speed of each throw (m/s)
    target: np.ndarray  # (3,) P_f
    elevation: float  # throw elevation (rad)
    masses: np.ndarray  # (8,) object masses (kg)


PAYLOADS = np.array([50, 100, 150, 200, 50, 100, 150, 200]) * 1e-3  # kg, objects 1..8 (paper S1/S2)


@lru_cache(maxsize=8)
def default_geometry(a_design=A_MIN_DESIGN, margin=1e-3, cruise=0.02) -> TaskGeometry:
    """The task of Fig. 2: two rows of four picks, each thrown to P_f at 35 deg elevation.

    Each release point is placed where the acceleration phase at a_design*(1 - margin)
    ends, which makes a_design (4.2 G) the smallest a_max that can throw every object;
    the stop point leaves a cruise of `cruise` m and the deceleration at that a_max.
    Concrete (numpy) values, also when called while a jit is tracing; computed once per
    argument set and shared, so its arrays are read-only.
    """
    with jax.ensure_compile_time_eval():
        geo = _default_geometry(a_design, margin, cruise)
    for v in geo:
        if isinstance(v, np.ndarray):
            v.setflags(write=False)
    return geo


def _default_geometry(a_design, margin, cruise):
    P0 = np.array([0.0, 0.0, -0.75])
    target = np.array([1.6, 0.0, -1.0])
    ys = np.array([-0.24, -0.08, 0.08, 0.24])
    picks = np.concatenate(
        [
            np.stack([np.full(4, -0.25), ys, np.full(4, -0.95)], 1),
            np.stack([np.full(4, -0.10), ys[::-1], np.full(4, -0.95)], 1),
        ]
    )
    elev = np.deg2rad(35.0)
    a = a_design * (1 - margin)
    j = a / T_JERK
    rel, stops, vr = [], [], []
    for P in picks:
        h = (target - P)[:2] / np.linalg.norm((target - P)[:2])
        u = np.array([h[0] * np.cos(elev), h[1] * np.cos(elev), np.sin(elev)])
        s = 0.2
        for _ in range(50):  # fixed point: release distance <-> ballistic speed
            v = ballistic_speed(P + s * u, target, elev)
            s = float(accel_distance(v, a, j))
        rel.append(P + s * u)
        stops.append(P + (2 * s + cruise) * u)
        vr.append(ballistic_speed(P + s * u, target, elev))
    return TaskGeometry(P0, picks, np.array(rel), np.array(stops), np.array(vr), target, float(elev), PAYLOADS.copy())


def check_geometry(robot: T3KR, geo: TaskGeometry, a_max=None):
    """Raise ValueError for a waypoint outside the workspace, or (a_max given, concrete) a
    throw whose release speed cannot be reached before its release point. Concrete inputs
    are checked even while an enclosing jit is tracing."""
    with jax.ensure_compile_time_eval():
        _check_geometry(robot, geo, a_max)


def _check_geometry(robot, geo, a_max):
    names = (
        ["P0"] + [f"P{i + 1}" for i in range(8)] + [f"Pr{i + 1}" for i in range(8)] + [f"stop{i + 1}" for i in range(8)]
    )
    pts = np.concatenate([geo.P0[None], geo.picks, geo.releases, geo.stops])
    X = np.concatenate([pts, np.zeros((len(pts), 1))], 1)
    traced = any(isinstance(v, jax.core.Tracer) for v in jax.tree_util.tree_leaves(robot))
    ok = np.ones(len(pts), bool) if traced else np.asarray(reachable(robot, jnp.asarray(X), 0.02))
    for n, p, good in zip(names, pts, ok):
        if not good:
            raise ValueError(f"waypoint {n}={p.tolist()} is outside the workspace of the robot")
    if a_max is None or isinstance(a_max, jax.core.Tracer):
        return
    a_max = float(a_max)
    if not np.isfinite(a_max) or a_max <= 0:
        raise ValueError(f"a_max must be finite and positive, got {a_max}")
    s_r = np.linalg.norm(geo.releases - geo.picks, axis=1)
    need = np.asarray(accel_distance(geo.v_release, a_max, a_max / T_JERK))
    a_min = min_accel_for(geo.v_release, s_r)
    for i in range(8):
        if need[i] > s_r[i] * (1 + 1e-9):
            raise ValueError(
                f"a_max = {a_max:.3f} m/s^2 ({a_max / G0:.3f} G) cannot reach throw {i + 1}'s release speed "
                f"{geo.v_release[i]:.3f} m/s within {s_r[i]:.4f} m of its pick; the minimum a_max that works is "
                f"{a_min.max():.3f} m/s^2 ({a_min.max() / G0:.3f} G)"
            )


# ------------------------------------------------------------------------------- the task


class Task(NamedTuple):
    """Sampled P&T reference on a static horizon N (pytree; batch it with vmap).

    dt (s); t (N,); X, Xd, Xdd (N, 4) Cartesian reference [x, y, z, psi]; q, qd, qdd (N, 4)
    joint reference; payload (N,) kg carried; mask (N,) 1 inside the task's own duration;
    release_times (8,) s; release_index (8,) first sample at or after each release;
    target (3,) P_f; duration () s.
    """

    dt: jax.Array
    t: jax.Array
    X: jax.Array
    Xd: jax.Array
    Xdd: jax.Array
    q: jax.Array
    qd: jax.Array
    qdd: jax.Array
    payload: jax.Array
    obj: jax.Array
    mask: jax.Array
    release_times: jax.Array
    release_index: jax.Array
    target: jax.Array
    duration: jax.Array


def _segments(geo: TaskGeometry, a_max, v_move):
    """Line segments (start (S,3), end (S,3), v_limit (S,), dwell flag) of the whole task."""
    starts, ends, vlim = [geo.P0], [geo.P0], [0.0]  # dwell at P0
    prev = geo.P0
    for i in range(8):
        starts += [prev, geo.picks[i], geo.picks[i]]
        ends += [geo.picks[i], geo.picks[i], geo.stops[i]]
        vlim += [v_move, 0.0, geo.v_release[i]]  # move, dwell (pick), throw
        prev = geo.stops[i]
    starts.append(prev), ends.append(geo.P0), vlim.append(v_move)
    return np.array(starts), np.array(ends), np.array(vlim)


def task_duration(a_max, geo: TaskGeometry | None = None, v_move=V_MOVE):
    """Duration (s) of the P&T task at a_max (jittable in a_max)."""
    geo = geo or default_geometry()
    S, E, vl = _segments(geo, a_max, v_move)
    D = np.linalg.norm(E - S, axis=1)
    c = scurve(D, np.where(vl > 0, vl, 1.0), a_max, a_max / T_JERK)
    return jnp.sum(jnp.where(vl > 0, c.T, T_DWELL))


def default_horizon(geo: TaskGeometry | None = None, dt=DT, pad=0.05):
    """Static number of samples that fits the task at every a_max >= the design minimum
    (computed once per (dt, pad) for the default geometry: it takes ~1 s of eager work)."""
    return _horizon(dt, pad) if geo is None else _horizon_of(geo, dt, pad)


@lru_cache(maxsize=8)
def _horizon(dt, pad):
    return _horizon_of(None, dt, pad)


def _horizon_of(geo, dt, pad):
    with jax.ensure_compile_time_eval():
        return int(np.ceil((float(task_duration(A_MIN_DESIGN * (1 - 2e-3), geo)) + pad) / dt))


def pick_and_throw(
    a_max=A_MIN_DESIGN,
    robot: T3KR | None = None,
    n_steps: int | None = None,
    dt: float = DT,
    geo: TaskGeometry | None = None,
    v_move: float = V_MOVE,
) -> Task:
    """The paper's P&T reference at maximum acceleration a_max (m/s^2).

    Same path for every a_max (S1 4.2 G, S2 9 G); only the timing changes. n_steps is the
    static horizon (None: fits every a_max >= 4.2 G; else a positive int, ValueError
    otherwise); the end is padded with rest at P0.
    Jittable and vmappable over a_max. Outside jit, a_max too low to reach a release speed,
    a non-finite or non-positive a_max, or a waypoint outside the workspace raise ValueError;
    under jit an infeasible a_max gives NaN samples.
    """
    return sample_plan(task_plan(a_max, robot, n_steps, dt, geo, v_move))


def task_plan(
    a_max=A_MIN_DESIGN,
    robot: T3KR | None = None,
    n_steps: int | None = None,
    dt: float = DT,
    geo: TaskGeometry | None = None,
    v_move: float = V_MOVE,
) -> TaskPlan:
    """The P&T task at a_max as a `TaskPlan`: `pick_and_throw` without its samples (same
    arguments, same checks). `simulate` evaluates a plan inside its time loop, so a batch of
    tasks costs no per-run arrays; `sample_plan(plan)` is `pick_and_throw(...)` exactly."""
    robot = robot or T3KR()
    geo = geo or default_geometry()
    check_geometry(robot, geo, a_max)
    if n_steps is None:
        n_steps = default_horizon(geo, dt)
    else:
        positive_int(n_steps, "n_steps", hint=" (None: the default horizon)")
    return _plan_of(robot, a_max, geo, n_steps, dt, v_move)


def _plan_of(robot, a_max, geo, n_steps, dt, v_move):
    S, E, vl = _segments(geo, a_max, v_move)
    D = np.linalg.norm(E - S, axis=1)
    consts = dict(
        S=S,
        u=(E - S) / np.where(D > 0, D, 1.0)[:, None],
        D=D,
        vl=vl,
        s_r=np.linalg.norm(geo.releases - geo.picks, axis=1),
        vr=geo.v_release,
        masses=geo.masses,
        P0=geo.P0,
        target=geo.target,
    )
    a_max = jnp.asarray(a_max, jnp.result_type(a_max, float))
    consts = {k: jnp.asarray(v, a_max.dtype) for k, v in consts.items()}
    return _plan(robot, a_max, consts, int(n_steps), dt)


@partial(
    jax.tree_util.register_dataclass,
    meta_fields=["n_steps"],
    data_fields=[
        "robot",
        "dt",
        "durations",
        "jerks",
        "seg_start",
        "is_move",
        "S",
        "u",
        "P0",
        "duration",
        "carry_start",
        "release_times",
        "release_index",
        "masses",
        "target",
        "feasible",
    ],
)
@dataclasses.dataclass(frozen=True)
class TaskPlan:
    """The P&T task at one a_max, unsampled (a pytree; batch it with vmap; n_steps is static).

    robot (for the IK); dt; per segment of the task: S-curve phase durations and jerks (S, 7),
    start time seg_start (S,), is_move (S,) (False: dwell), start point S (S, 3), unit
    direction u (S, 3); P0 (3,) home; duration (); carry_start, release_times (8,) s (object i
    is carried from its pick's dwell to its release), release_index (8,); masses (8,) kg;
    target (3,) P_f; feasible () every release speed reachable (else the samples are NaN).
    """

    robot: T3KR
    dt: jax.Array
    durations: jax.Array
    jerks: jax.Array
    seg_start: jax.Array
    is_move: jax.Array
    S: jax.Array
    u: jax.Array
    P0: jax.Array
    duration: jax.Array
    carry_start: jax.Array
    release_times: jax.Array
    release_index: jax.Array
    masses: jax.Array
    target: jax.Array
    feasible: jax.Array
    n_steps: int


@partial(jax.jit, static_argnums=(3, 4))
def _plan(robot, a_max, cs, n_steps, dt):
    dtype = a_max.dtype
    is_move = cs["vl"] > 0
    c = scurve(cs["D"], jnp.where(is_move, cs["vl"], 1.0), a_max, a_max / T_JERK)
    seg_T = jnp.where(is_move, c.T, T_DWELL)
    seg_start = jnp.concatenate([jnp.zeros(1, dtype), jnp.cumsum(seg_T)[:-1]])
    # Release i happens in throw segment 3 + 3 i at distance s_r, inside its cruise phase.
    throw = 3 + 3 * np.arange(8)
    s_r, vr = cs["s_r"], cs["vr"]
    Ta = jnp.sum(c.durations[throw, :3], 1)
    feasible = accel_distance(vr, a_max, a_max / T_JERK) <= s_r * (1 + 1e-9)
    release_times = jnp.where(feasible, seg_start[throw] + Ta + (s_r - vr * Ta / 2) / vr, jnp.nan)
    return TaskPlan(
        robot,
        jnp.asarray(dt, dtype),
        c.durations,
        c.jerks,
        seg_start,
        is_move,
        cs["S"],
        cs["u"],
        cs["P0"],
        jnp.sum(seg_T),
        seg_start[throw - 1],
        release_times,
        jnp.ceil(release_times / dt - 1e-9).astype(jnp.int32),
        cs["masses"],
        cs["target"],
        jnp.all(feasible),
        n_steps,
    )


def plan_at(plan: TaskPlan, t):
    """(X, Xd, Xdd (..., 4), carried (..., 8)) of the plan at times t (...): the Cartesian
    reference and which object is carried (NaN reference where the plan is infeasible)."""
    k = jnp.clip(jnp.sum(t[..., None] >= plan.seg_start[1:], -1), 0, plan.seg_start.shape[-1] - 1)
    s, v, a, _ = scurve_eval(
        SCurve(plan.durations[k], plan.jerks[k]), jnp.where(plan.is_move[k], t - plan.seg_start[k], 0.0)
    )
    after = (t >= plan.duration)[..., None]  # rest at P0
    u = plan.u[k]
    P = jnp.where(after, plan.P0, plan.S[k] + s[..., None] * u)
    V = jnp.where(after, 0.0, v[..., None] * u)
    A = jnp.where(after, 0.0, a[..., None] * u)
    zero = jnp.zeros(t.shape + (1,), t.dtype)
    X, Xd, Xdd = (jnp.where(plan.feasible, jnp.concatenate([x, zero], -1), jnp.nan) for x in (P, V, A))
    carried = (t[..., None] >= plan.carry_start) & (t[..., None] < plan.release_times)
    return X, Xd, Xdd, carried


def carried_object(carried):
    """Index of the object carried (-1: none) from `plan_at`'s carried flags."""
    return jnp.where(jnp.any(carried, -1), jnp.argmax(carried, -1), -1).astype(jnp.int32)


@jax.jit
def sample_plan(plan: TaskPlan) -> Task:
    """The plan sampled at t_k = k dt on its horizon: the `Task` of `pick_and_throw`."""
    t = jnp.arange(plan.n_steps, dtype=plan.dt.dtype) * plan.dt
    X, Xd, Xdd, carried = plan_at(plan, t)
    payload = jnp.sum(jnp.where(carried, plan.masses, 0.0), -1)
    q, qd, qdd = jax.vmap(lambda x, xd, xdd: ik_derivatives(plan.robot, x, xd, xdd))(X, Xd, Xdd)
    return Task(
        plan.dt,
        t,
        X,
        Xd,
        Xdd,
        q,
        qd,
        qdd,
        payload,
        carried_object(carried),
        (t < plan.duration).astype(t.dtype),
        plan.release_times,
        plan.release_index,
        plan.target,
        plan.duration,
    )


__all__ = [
    "SCurve",
    "scurve",
    "scurve_eval",
    "Task",
    "TaskGeometry",
    "pick_and_throw",
    "default_geometry",
    "ballistic_flight",
    "ballistic_speed",
    "task_duration",
    "default_horizon",
    "TaskPlan",
    "task_plan",
    "sample_plan",
    "plan_at",
]
