"""The closed loop on the MuJoCo robot: the library's own step (reference, sensor, law, drive,
summary; `dcaljax.sim.step`) around MuJoCo's integration, one control period at a time.

    out = simulate_mujoco(robot, "rdcal_ag", gains, dj.scenario("S1-hw"), key, masses="full")
    summaries = run_mujoco(robot, "rdcal_ag", gains, scenarios, key, n)     # B runs, every core

Each period the host reads each robot's state (rear arms, rotors, the nacelle's slides and psi:
the platform's pose and velocity, exactly), calls one compiled JAX step for all runs (vmapped; its
reference is planned in the loop, so no per-run arrays), sets each robot's drive (the current
loop's mean over the hold) and payload, and steps MuJoCo (RK4 at the control period, in threads:
MuJoCo releases the GIL). The result is a `Rollout`, so metrics, logs, plots and statistics work
unchanged. Not jittable (MuJoCo runs on the host); runs are independent of the batch they are in.
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from ..model.reference import Ref, Reference, streamed_at
from ..model.trajectory import DT, default_horizon, pick_and_throw, task_plan
from ..sim.rollout import Rollout
from ..sim.simulation import checked
from ..sim.step import init, knots_of, law_model, law_with, make_law, step
from . import mjcf
from .plant import mujoco_plant
from .state import layout, set_state

MODEL_FIELDS = ("joint_stiffness", "joint_damping", "I_act_motor_side", "viscous", "coulomb", "tau_dist")
BATCH = 128  # runs stepped together by default (one vmapped step per period: 128 cost ~25 % less per run than 32)
OBS = 21  # per run and period: X, Xd, q, theta, thetad (4 each) and MuJoCo's instability flag
BADQACC = int(mujoco.mjtWarning.mjWARN_BADQACC)


def _noise(sc, key, n, dtype):
    """The sensor's noise of a run, as `simulate` draws it ([rotor, link] with a link encoder)."""
    nz = sc.noise_std * jax.random.normal(key, (n, 4), dtype)
    if sc.sensing is not None:
        std = 0.0 if sc.link_noise_std is None else sc.link_noise_std
        nz = jnp.concatenate([nz, std * jax.random.normal(jax.random.fold_in(key, 1), (n, 4), dtype)], -1)
    return nz


@partial(jax.jit, static_argnames=("controller", "n", "exact_sign", "schedule"))
def _start(robot, controller, gains, scs, keys, *, n, exact_sign, schedule):
    """(carry at t = 0, [X0, Xd0, theta0, thetad0] (B, 16), the streamed reference's inputs (B, n, W),
    the release samples (B, 8)) of B runs, each on its own P&T task (sampled, as `simulate`'s)."""

    def one(sc, key):
        task = pick_and_throw(sc.a_max, robot, n_steps=n)
        P = mujoco_plant(robot, sc, task.dt)
        law = make_law(
            robot, controller, gains, sc, _noise(sc, key, n, task.dt.dtype), task, P, exact_sign, False, bool(schedule)
        )
        c = init(P, law, robot, sc, gains)
        th = c.plant.q if c.plant.theta is None else c.plant.theta
        thd = jnp.zeros(4, th.dtype) if c.plant.thetad is None else c.plant.thetad
        rows = jnp.concatenate(
            [jnp.reshape(a, (n, -1)).astype(th.dtype) for a in jax.tree_util.tree_leaves(law.reference.xs)], 1
        )
        return c, jnp.concatenate([c.X, c.Xd, th, thd]), rows, task.release_index

    return jax.vmap(one)(scs, keys)


def _row(x, schedule: bool):
    """The streamed reference's inputs of one step from its row (`_start`): Ref, X_d, noise, m_tp,
    mask, k (and the phase)."""
    nz = x.shape[-1] - 27 - bool(schedule)  # 4 or 8 noise columns
    cut = np.cumsum([4, 4, 4, 4, 4, 4, nz, 1, 1, 1])
    p = jnp.split(x, cut)
    ref = Ref(*p[:5])
    held = (p[10][0] > 0,) if schedule else ()
    return (ref, p[5], p[6], p[7][0], p[8][0], p[9][0].astype(jnp.int32)) + held


def _period(robot, controller, gains, scs, rel, carry, rows, obs, *, exact_sign, record, schedule):
    """One control period of B runs from the reference's rows (B, W) and MuJoCo's observations obs
    (B, OBS): (carry, [drive (4), payload, the recorded step (21) when `record`] (B, 5 or 26))."""

    def one(sc, rl, c, x, ob):
        P = mujoco_plant(robot, sc, jnp.asarray(DT, x.dtype))
        model = law_model(robot, sc, P)
        src = Reference(None, None, (), None, streamed_at(bool(schedule)), rl)
        law = law_with(controller, gains, sc, model, src, P, exact_sign, record, bool(schedule))
        s = c.plant._replace(q=ob[8:12], bad=c.plant.bad | (ob[20] > 0))
        if s.theta is not None:
            s = s._replace(theta=ob[12:16], thetad=ob[16:20])
        c, out = step(P, law, c._replace(X=ob[:4], Xd=ob[4:8], plant=s), _row(x, schedule))
        back = [c.plant.u, c.plant.payload[None]]
        if record:
            tau_j = out.tau if out.tau_j is None else out.tau_j
            lg = out.log
            back += [out.tau, lg["m_hat"][None], lg["Lambda_p"], lg["Lambda_v"], tau_j, out.q_m]
        return c, jnp.concatenate(back)

    return jax.vmap(one)(scs, rel, carry, rows, obs)


def flatten(tree):
    """(one float64 vector of tree's leaves, its spec): the spec (treedef, leaf shapes and dtypes) is
    hashable, so a jitted function given it as a static argument compiles once per structure."""
    leaves, treedef = jax.tree_util.tree_flatten(tree)
    spec = (treedef, tuple((jnp.shape(a), jnp.result_type(a)) for a in leaves))
    flat = jnp.concatenate([jnp.ravel(jnp.asarray(a, jnp.float64)) for a in leaves]) if leaves else jnp.zeros(0)
    return flat, spec


def unflatten(flat, spec):
    """The tree of `flatten`'s vector and spec."""
    treedef, shapes = spec
    out, i = [], 0
    for shape, dtype in shapes:
        m = math.prod(shape)
        out.append(flat[i : i + m].reshape(shape).astype(dtype))
        i += m
    return jax.tree_util.tree_unflatten(treedef, out)


@partial(jax.jit, static_argnames=("controller", "cspec", "kspec", "exact_sign", "record", "schedule"))
def _flat_period(consts, flat, rows, obs, *, controller, cspec, kspec, **kw):
    """`_period` over flat vectors of its constants and its carry (`flatten`), so that a call, made
    every period by the host, dispatches four buffers instead of the runs' hundreds of leaves."""
    robot, gains, scs, rel = unflatten(consts, cspec)
    carry, back = _period(robot, controller, gains, scs, rel, unflatten(flat, kspec), rows, obs, **kw)
    return flatten(carry)[0], back


def check_masses(masses, none_ok: bool = False) -> None:
    """ValueError unless `masses` names a mass model of the MuJoCo robot (`mjcf.MASS_MODELS`) or,
    with none_ok, is None (the library's plant)."""
    if masses not in mjcf.MASS_MODELS and not (none_ok and masses is None):
        raise ValueError(f"unknown MuJoCo mass model {masses!r}; choose one of {', '.join(mjcf.MASS_MODELS)}")


def model_of(robot, sc, masses: str, dt: float):
    """The MuJoCo model of one run's robot under scenario sc (its elastic joints, rotor inertia,
    friction and constant torque; the current loop and the sensor stay the library's)."""
    hw = {f: np.asarray(getattr(sc, f)) for f in MODEL_FIELDS if getattr(sc, f) is not None}
    return mjcf.model(robot, masses, dt=dt, hardware=hw)


class _Robots:
    """B MuJoCo robots: their models, data, layouts and payload bodies, stepped in threads."""

    def __init__(self, robot, scs, B: int, masses: str, threads: int, substeps: int = 1):
        if isinstance(substeps, bool) or not isinstance(substeps, int) or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        dt = DT / substeps  # MuJoCo's step: `substeps` of them per control period, the drive held
        host = jax.tree_util.tree_map(lambda a: np.asarray(a) if a is not None else None, scs)
        one = lambda i: jax.tree_util.tree_map(lambda a: a[i], host)
        self.m = [model_of(robot, one(i), masses, dt) for i in range(B)]
        self.d = [mujoco.MjData(m) for m in self.m]
        self.L = layout(self.m[0])
        self.pid = self.m[0].body("payload").id
        self.half_m = float(robot.r * math.cos(robot.alpha0))
        self.payload, self.substeps = np.full(B, np.nan), substeps
        self.dead = np.zeros(B, bool)  # diverged: no longer stepped (MuJoCo would warn at every step)
        self.parts = [range(j, B, threads) for j in range(min(threads, B))]
        self.pool = ThreadPoolExecutor(len(self.parts)) if len(self.parts) > 1 else None

    def start(self, robot, s0):
        for m, d, s in zip(self.m, self.d, s0):
            set_state(robot, m, d, s[:4], s[4:8], *((s[8:12], s[12:16]) if self.L.rotor is not None else ()))

    def observe(self) -> np.ndarray:
        """(B, OBS): the platform's pose and velocity from the nacelle's joints (the TCP on the psi
        axis: p = b_A + (m/2) e(psi)), the rear arms, the rotors (the arms for rigid joints), bad."""
        L = self.L
        qp, qv = np.stack([d.qpos for d in self.d]), np.stack([d.qvel for d in self.d])
        psi, w = qp[:, L.psi], qv[:, L.psi]
        e, de = np.stack([np.cos(psi), np.sin(psi)], -1), np.stack([-np.sin(psi), np.cos(psi)], -1) * w[:, None]
        p, pd = qp[:, L.slides].copy(), qv[:, L.slides].copy()
        p[:, :2] += self.half_m * e
        pd[:, :2] += self.half_m * de
        rot = L.q if L.rotor is None else L.rotor
        warned = np.fromiter((d.warning[BADQACC].number for d in self.d), int, len(self.d)) > 0
        self.dead |= warned | ~np.isfinite(np.stack([d.qacc for d in self.d])).all(1)
        bad = self.dead  # a robot left where it is stays flagged: its run is diverged
        return np.concatenate(
            [p, psi[:, None], pd, w[:, None], qp[:, L.q], qp[:, rot], qv[:, rot], np.asarray(bad, float)[:, None]], 1
        )

    def advance(self, u: np.ndarray, payload: np.ndarray) -> None:
        """Hold drive u (B, 4) over one step of every robot, with its payload (B,) kg on; a robot
        that diverged, or is given a drive that is not finite, is left where it is."""
        self.dead |= ~np.isfinite(u).all(1)
        for i in np.flatnonzero(payload != self.payload):
            self.m[i].body_mass[self.pid] = max(float(payload[i]), 0.0)
        self.payload = payload

        def part(idx):
            for i in idx:
                if self.dead[i]:
                    continue
                self.d[i].ctrl[:] = u[i]
                for _ in range(self.substeps):
                    mujoco.mj_step(self.m[i], self.d[i])

        if self.pool is None:
            part(self.parts[0])
        else:
            list(self.pool.map(part, self.parts))

    def close(self):
        if self.pool is not None:
            self.pool.shutdown()


def _keys(key, n: int):
    """n noise keys: fold_in(key, i) of one key, or the n keys given."""
    key = jnp.asarray(key) if not isinstance(key, jax.Array) else key
    return jax.vmap(lambda i: jax.random.fold_in(key, i))(jnp.arange(n)) if key.ndim == 0 else key


def run_mujoco(
    robot,
    controller: str,
    gains: dict,
    scenarios,
    key,
    n: int,
    *,
    masses: str = "paper",
    n_steps: int | None = None,
    schedule: str | None = None,
    exact_sign: bool = False,
    record: bool = False,
    threads: int | None = None,
    progress=None,
    should_stop=None,
    inspect=None,
    substeps: int = 1,
):
    """n runs of one law with one set of gains on MuJoCo robots (mass model `masses`), each on its
    own P&T task (planned in the loop) with the noise key fold_in(key, i) (or key[i]), stepped in
    `threads` threads (default one per core). scenarios: batched (leading axis n). Returns
    (final carries (batched), the recorded steps (N, n, 21) or None, the observations (N, n, OBS)
    or None). progress(k, N) every 256 periods; should_stop() polled there too (None back then);
    inspect(k, robots) after every period (tests: the robots' MuJoCo models and data). substeps:
    MuJoCo steps (RK4 at DT / substeps) per period (docs/MODEL.md). Inputs are checked by the caller."""
    if knots_of(schedule):
        raise ValueError(f"schedule {schedule!r}: time schedules do not run on the MuJoCo robot yet")
    N = int(n_steps or default_horizon())
    g = {k: jnp.asarray(v) for k, v in gains.items()}
    carry, s0, rows, rel = _start(
        robot, controller, g, scenarios, _keys(key, n), n=N, exact_sign=exact_sign, schedule=schedule
    )
    rows = np.ascontiguousarray(np.swapaxes(np.asarray(rows), 0, 1))  # (N, B, W): a period's rows together
    robots = _Robots(robot, scenarios, n, masses, threads or os.cpu_count() or 1, substeps)
    kw = dict(exact_sign=exact_sign, record=record, schedule=schedule)
    recs, obs_all = [], []
    try:
        robots.start(robot, np.asarray(s0))
        consts, cspec = flatten((robot, g, scenarios, rel))
        flat, kspec = flatten(carry)
        period = partial(_flat_period, consts, controller=controller, cspec=cspec, kspec=kspec, **kw)
        for k in range(N):
            obs = robots.observe()
            flat, back = period(flat, rows[k], obs)
            back = np.asarray(back)
            robots.advance(back[:, :4], back[:, 4])
            if inspect is not None:
                inspect(k, robots)
            if record:
                recs.append(back[:, 5:])
                obs_all.append(obs)
            if k % 256 == 255:
                if progress is not None:
                    progress(k + 1, N)
                if should_stop is not None and should_stop():
                    return None
    finally:
        robots.close()
    return unflatten(flat, kspec), (np.stack(recs) if record else None), (np.stack(obs_all) if record else None)


@partial(jax.jit, static_argnames=("n_steps", "reduce"))
def _reduced(robot, summaries, scs, *, n_steps, reduce):
    """reduce(record=False Rollout, TaskPlan) of each run from its final Summary."""

    def one(s, sc):
        plan = task_plan(sc.a_max, robot, n_steps=n_steps)
        return reduce(rollout_of(robot, plan, sc, s), plan)

    return jax.vmap(one)(summaries, scs)


class Stopped(Exception):
    """should_stop() turned true during MuJoCo runs: they were left unfinished."""


def mujoco_reduced(
    robot, controller, gains, scs, keys, n, *, masses, n_steps, schedule, exact_sign, reduce, should_stop=None
):
    """What `reduce` (a batched driver's reducer, `dcaljax.studies.batch`) keeps of each of n runs
    on the MuJoCo robot (`run_mujoco`, record=False). Stopped when should_stop() turns true
    (polled every 256 periods)."""
    kw = dict(masses=masses, n_steps=n_steps, schedule=schedule, exact_sign=exact_sign, should_stop=should_stop)
    done = run_mujoco(robot, controller, gains, scs, keys, n, **kw)
    if done is None:
        raise Stopped("the MuJoCo runs were stopped")
    return _reduced(robot, done[0].summary, scs, n_steps=n_steps, reduce=reduce)


def simulate_mujoco(
    robot,
    controller: str,
    gains: dict,
    scenario,
    key,
    *,
    masses: str = "paper",
    n_steps: int | None = None,
    record: bool = True,
    exact_sign: bool = False,
    schedule: str | None = None,
    substeps: int = 1,
) -> Rollout:
    """One closed-loop P&T run on the MuJoCo robot, as `dj.simulate` on the library's plant: the
    same law, reference, sensor, delay and current loop, MuJoCo's rigid-body and elastic-joint
    dynamics (`masses`: "paper", eq. 9 exactly, or "full", docs/MODEL.md). A Rollout (record: the
    trajectories too); substeps: MuJoCo steps per control period (`run_mujoco`). ValueError for bad
    names, gains, scenario fields, mass model or substeps."""
    check_masses(masses)
    robot, gains, scenario, _, _ = checked(robot, controller, gains, scenario, None, record=False, schedule=schedule)
    scs = jax.tree_util.tree_map(lambda a: jnp.asarray(a)[None], scenario)
    keys = jnp.asarray(key)[None] if jnp.ndim(key) == 0 else key
    end, recs, obs = run_mujoco(
        robot, controller, gains, scs, keys, 1, masses=masses, n_steps=n_steps, schedule=schedule,
        exact_sign=exact_sign, record=record, threads=1, substeps=substeps,
    )  # fmt: skip
    c = jax.tree_util.tree_map(lambda a: a[0], end)
    task = pick_and_throw(scenario.a_max, robot, n_steps=int(n_steps or default_horizon()))
    return rollout_of(robot, task, scenario, c.summary, None if recs is None else (recs[:, 0], obs[:, 0]))


def rollout_of(robot, task, sc, summary, rec=None) -> Rollout:
    """The Rollout of a MuJoCo run on the sampled task under scenario sc, from its Summary and,
    when recorded, its steps (N, 21) and observations (N, OBS)."""
    lim = jnp.asarray(robot.tau_limit, task.dt.dtype)
    traj = dict.fromkeys(("t", "q", "q_d", "X", "X_d", "Xdot", "tau", "m_hat", "Lambda_p", "Lambda_v", "m_tp", "mask"))
    extra = {}
    if rec is not None:
        r, ob = (jnp.asarray(a) for a in rec)
        m_tp = robot.m_ip0 + jnp.where(task.obj >= 0, sc.payloads[jnp.maximum(task.obj, 0)], 0.0)
        traj = dict(
            t=task.t, q=ob[:, 8:12], q_d=task.q, X=ob[:, :4], X_d=task.X, Xdot=ob[:, 4:8], tau=r[:, :4],
            m_hat=r[:, 4], Lambda_p=r[:, 5:9], Lambda_v=r[:, 9:13], m_tp=m_tp, mask=task.mask,
        )  # fmt: skip
        extra = dict(tau_applied=r[:, 13:17], q_m=r[:, 17:21])
    return Rollout(
        **traj,
        release_times=task.release_times,
        target=task.target,
        tau_limit=lim,
        gear_ratio=jnp.asarray(robot.gear_ratio, lim.dtype),
        summary=summary,
        diverged=summary.diverged,
        **extra,
    )
