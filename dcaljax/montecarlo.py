"""Monte Carlo robustness studies: many randomised P&T runs per control law, vmapped and sharded.

    python -m dcaljax.montecarlo --n 1000 --controllers dcal,arise,rdcal_ag --seed 0 --out out/mc

(the command line lives in `dcaljax.cli.montecarlo`; this module only computes and returns).
A run draws its operating conditions with `sample_scenarios` (payload masses per object,
a_max, the I_arm model error, the joint noise std and the unmodelled disturbance Gamma_d of
eq. (1) -- viscous and Coulomb friction plus a constant torque, which the paper names but
never simulates; with hw=True also the hardware plant of S1-hw, its joint stiffness and
delay drawn) and is simulated with `simulate(..., record=False)` on its own P&T task.
`monte_carlo` vmaps the runs in chunks of fixed size (bounded memory, one compilation) and
shards each chunk over `jax.devices()` along a 1-D mesh; run i always uses the noise key
`fold_in(key, i)`, so the numbers do not depend on the device count or the chunk size.
Diverged runs are listed by index and never averaged in. Chunks already computed (`done`)
are not run again, which is how the command line resumes an interrupted study.

Multi-host: call `jax.distributed.initialize()` (the CLI's `--distributed`) in every
process before anything else; `jax.devices()` then lists the devices of all hosts, every
process runs the same program on the same (deterministic) scenarios, each host computes
the shard of every chunk that lives on its devices, and the results are all-gathered; only
process 0 writes files.
"""
from __future__ import annotations

import math
import time
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import controllers as ctl
from .metrics import landing_error, peak_torque, rmse_cartesian, rmse_joint, saturation_fraction
from .robot import G0, T3KR
from .scenarios import DELAY_MAX, HW_FIELDS, Scenario, scenario, validate
from .simulation import simulate, substeps_for
from .trajectory import default_geometry, default_horizon, min_accel_for, task_plan

# Default sampling ranges (lo, hi), each drawn uniformly and independently per run (and per
# object / per joint for the vector fields). Units: kg, G (9.81 m/s^2), relative, rad,
# N m s/rad, N m, N m (joint side, where the limit is gear_ratio * tau_max = 578 N m).
RANGES = {
    "payload": (0.0, 0.4),        # each of the 8 object masses (paper: 0.05-0.2 kg)
    "a_max_g": (4.2, 9.0),        # maximum acceleration of the reference, S1 .. S2
    "I_arm_error": (-0.2, 0.2),   # I_hat = (1 + err) I_arm, both signs (paper: +10 %)
    "noise_std": (0.0, 3e-5),     # white noise on the measured joint positions (nominal 1e-5)
    "viscous": (0.0, 2.0),        # Gamma_d: viscous friction per joint
    "coulomb": (0.0, 5.0),        # Gamma_d: Coulomb friction per joint
    "tau_dist": (-10.0, 10.0),    # Gamma_d: constant torque per joint
}
_NON_NEGATIVE = ("payload", "noise_std", "viscous", "coulomb")
# The hardware plant (opt-in: `sample_scenarios(hw=True)`, CLI --hw): S1-hw's fields (`hw_fixed`)
# with these two drawn per run. One stiffness per run, as the Scenario holds it (the four
# chains are alike); "inf inf" keeps rigid joints with the other effects on.
HW_RANGES = {
    "joint_stiffness": (3.5e4, 6.5e4),  # N m/rad, joint side: S1-hw's 5e4 +- 30 %
    "delay_steps": (0, 2),              # whole control periods, each integer lo..hi equally likely
}
# Hardware fields that stay S1-hw's unless a range is given (drawn from a stream of their own,
# so the default draws do not change): e.g. torque_bw_hz=(700, 1300), the current loop's bandwidth.
HW_OPTIONAL = ("torque_bw_hz",)
METRICS = ("rmse_cartesian", "rmse_joint", "peak_torque", "saturation_fraction", "landing_error", "diverged")


def min_a_max_g() -> float:
    """Smallest a_max (in G) of the default task: below it (4.1958 G) the S-curve cannot reach
    a throw's release speed before its release point, so `pick_and_throw` raises ValueError
    (and gives NaN samples under jit)."""
    geo = default_geometry()
    return float(np.max(min_accel_for(geo.v_release, np.linalg.norm(geo.releases - geo.picks, axis=1)))) / G0


def hw_fixed() -> dict:
    """The hardware fields a hw study holds fixed: those of dj.scenario("S1-hw") not in HW_RANGES."""
    s = scenario("S1-hw")
    return {k: float(getattr(s, k)) for k in HW_FIELDS if k not in HW_RANGES}


def check_ranges(*, hw: bool = False, **ranges) -> dict:
    """Default RANGES (and HW_RANGES with hw) updated with `ranges`; ValueError for an unknown
    name, a hardware range without hw, a non-finite or inverted (lo > hi) range, or one
    outside the physical domain. A scalar v means (v, v). delay_steps comes back as ints."""
    out = dict(RANGES, **(HW_RANGES if hw else {}))
    for name, r in ranges.items():
        if name in HW_RANGES and not hw:
            raise ValueError(f"range {name} belongs to the hardware plant: sample it with hw=True (--hw)")
        if name in HW_OPTIONAL and not hw:
            raise ValueError(f"range {name} belongs to the hardware plant: sample it with hw=True (--hw)")
        if name not in out and name not in HW_OPTIONAL:
            raise ValueError(f"unknown range {name!r}; choose from {', '.join((*RANGES, *HW_RANGES, *HW_OPTIONAL))}")
        lo, hi = (r, r) if np.ndim(r) == 0 else tuple(r)
        lo, hi = float(lo), float(hi)
        rigid = name == "joint_stiffness" and lo == hi == math.inf
        if not rigid and not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"range {name} must be finite, got ({lo}, {hi})"
                             + (" (inf inf: rigid joints)" if name == "joint_stiffness" else ""))
        if lo > hi:
            raise ValueError(f"range {name} is inverted: lo = {lo} > hi = {hi}")
        out[name] = (lo, hi)
    for name in _NON_NEGATIVE:
        if out[name][0] < 0:
            raise ValueError(f"range {name} must be non-negative, got {out[name]}")
    if out["I_arm_error"][0] <= -1:
        raise ValueError(f"range I_arm_error must stay > -1 (a positive inertia), got {out['I_arm_error']}")
    a_min = min_a_max_g()
    if out["a_max_g"][0] < a_min - 1e-9:
        raise ValueError(f"range a_max_g starts at {out['a_max_g'][0]} G, below the task's minimum {a_min:.4f} G "
                         "(the S-curve cannot reach the release speeds before the release points)")
    if hw:
        if out["joint_stiffness"][0] <= 0:
            raise ValueError(f"range joint_stiffness must be positive (N m/rad), got {out['joint_stiffness']}")
        d = out["delay_steps"]
        if any(v != round(v) for v in d) or d[0] < 0 or d[1] > DELAY_MAX:
            raise ValueError(f"range delay_steps must be whole numbers of control periods in 0..{DELAY_MAX}, "
                             f"got {d}")
        out["delay_steps"] = (int(d[0]), int(d[1]))
        if "torque_bw_hz" in out and out["torque_bw_hz"][0] <= 0:
            raise ValueError(f"range torque_bw_hz must be positive (Hz), got {out['torque_bw_hz']}")
    return out


def sample_scenarios(key, n: int, *, saturate: bool = False, vel_tau: float = 0.0, m_hat0: float = 0.0,
                     hw: bool = False, dtype=None, **ranges) -> Scenario:
    """n random scenarios as one batched Scenario (leading axis n).

    Ranges (lo, hi) override RANGES (uniform draws, scalar = fixed): payload (kg, each of
    the 8 objects), a_max_g (G, >= 4.1958), I_arm_error (relative, > -1), noise_std (rad),
    viscous (N m s/rad), coulomb (N m), tau_dist (N m) -- the last three are Gamma_d of
    eq. (1), drawn per joint. Scenario i depends only on fold_in(key, i), not on n.
    saturate, vel_tau (s), m_hat0 (kg) are fixed for every run. ValueError for n <= 0, bad
    ranges or a negative or non-finite vel_tau or m_hat0.

    hw=False (default): the rigid, ideal plant, hardware fields None. hw=True: the hardware
    plant of S1-hw (`hw_fixed`: current loop, encoder, joint damping, rotor reading) with
    joint_stiffness (N m/rad, one per run, uniform) and delay_steps (int32, uniform over the
    integers lo..hi) drawn from HW_RANGES; the other fields are the same numbers as with
    hw=False for the same key (paired studies). A range for a field of HW_OPTIONAL (torque_bw_hz,
    Hz) draws it too, from a stream of its own: the other draws stay the same numbers.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    for name, v in (("vel_tau", vel_tau), ("m_hat0", m_hat0)):
        if isinstance(v, (bool, str)) or not isinstance(v, (int, float, np.number)) or not (0 <= float(v) < math.inf):
            raise ValueError(f"{name} must be a finite non-negative number, got {v!r}")
    r = check_ranges(hw=bool(hw), **ranges)
    fixed = tuple(hw_fixed().items()) if hw else None
    return _sample(key, int(n), tuple(r.items()), float(saturate), float(vel_tau), float(m_hat0),
                   jnp.dtype(dtype or jnp.result_type(float)), fixed)


@partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6, 7))
def _sample(key, n, ranges, saturate, vel_tau, m_hat0, dtype, hw_fixed=None):
    r = dict(ranges)

    sizes = dict(a_max_g=1, payload=8, I_arm_error=1, noise_std=1, viscous=4, coulomb=4, tau_dist=4)
    ends = dict(zip(sizes, np.cumsum(list(sizes.values()))))
    lo = jnp.asarray(np.concatenate([np.full(m, r[k][0]) for k, m in sizes.items()]), dtype)
    hi = jnp.asarray(np.concatenate([np.full(m, r[k][1]) for k, m in sizes.items()]), dtype)

    def one(i):  # one uniform draw of all 23 numbers of run i
        ki = jax.random.fold_in(key, i)
        v = lo + (hi - lo) * jax.random.uniform(ki, lo.shape, dtype)
        f = lambda k: v[ends[k] - sizes[k]:ends[k]]
        z = jnp.zeros((), dtype)
        sc = Scenario(a_max=G0 * f("a_max_g")[0], payloads=f("payload"), I_arm_error=f("I_arm_error")[0],
                      noise_std=f("noise_std")[0], vel_tau=z + vel_tau, viscous=f("viscous"), coulomb=f("coulomb"),
                      tau_dist=f("tau_dist"), saturate=z + saturate, m_hat0=z + m_hat0)
        if hw_fixed is None:
            return sc
        kk, kd = jax.random.split(jax.random.fold_in(ki, 1))  # a stream of its own: the draws above stay
        (k_lo, k_hi), (d_lo, d_hi) = r["joint_stiffness"], r["delay_steps"]
        k = z + k_lo if k_lo == k_hi else k_lo + (k_hi - k_lo) * jax.random.uniform(kk, (), dtype)
        sc = sc._replace(joint_stiffness=k, delay_steps=jax.random.randint(kd, (), d_lo, d_hi + 1, jnp.int32),
                         **{name: z + val for name, val in hw_fixed})
        for j, name in enumerate(HW_OPTIONAL):  # opt-in draws, each from a stream of its own
            if name in r:
                b_lo, b_hi = r[name]
                kb = jax.random.fold_in(ki, 2 + j)
                sc = sc._replace(**{name: b_lo + (b_hi - b_lo) * jax.random.uniform(kb, (), dtype)})
        return sc

    return jax.vmap(one)(jnp.arange(n))


# --------------------------------------------------------------------------- the runs

def _run_metrics(robot, controller, gains, sc, i, key, n_steps, exact_sign, substeps=1):
    """One run: its task at sc.a_max, the closed loop (`substeps` RK4 steps per period), the metrics."""
    task = task_plan(sc.a_max, robot, n_steps=n_steps)  # evaluated inside the loop: no per-run arrays
    out = simulate(robot, controller, gains, sc, jax.random.fold_in(key, i), task, exact_sign=exact_sign,
                   record=False, substeps=substeps)
    rc, rj = rmse_cartesian(out), rmse_joint(out)
    released = (task.release_index >= 0) & (task.release_index < n_steps)  # a short horizon may cut throws
    diverged = out.diverged | ~jnp.isfinite(rc) | ~jnp.isfinite(rj)
    return dict(rmse_cartesian=rc, rmse_joint=rj, peak_torque=peak_torque(out), saturation_fraction=
                saturation_fraction(out), landing_error=jnp.where(released, landing_error(out), jnp.nan),
                diverged=diverged)


@partial(jax.jit, static_argnums=(1, 6, 7, 8))
def _chunk(robot, controller, gains, sc, idx, key, n_steps, exact_sign, substeps=1):
    return jax.vmap(lambda s, i: _run_metrics(robot, controller, gains, s, i, key, n_steps, exact_sign, substeps))(
        sc, idx)


class MonteCarlo(NamedTuple):
    """runs[controller][metric]: per-run numpy arrays (n,) ((n, 4) peak_torque, (n, 8)
    landing_error); summary[controller]: `summarize` of them; timing[controller]: compile_s,
    run_s (after compilation), runs_per_s; devices, chunk (per chunk, a multiple of devices)."""
    runs: dict
    summary: dict
    timing: dict
    devices: int
    chunk: int


def _gains_for(controllers, gains):
    gains = dict(gains or {})
    if len(controllers) == 1 and gains and not set(gains) & set(ctl.NAMES):
        gains = {controllers[0]: gains}  # a flat gains dict of the only law
    extra = [c for c in gains if c not in controllers]
    if extra:
        raise ValueError(f"gains given for {', '.join(map(str, extra))}, not among the controllers "
                         f"{', '.join(controllers)}")
    return {c: ctl.validate_gains(c, dict(gains[c]) if c in gains else ctl.paper_gains(c)) for c in controllers}


def _gather(x):
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def check_scenarios(scenarios: Scenario) -> int:
    """The number of runs n of a batched Scenario; ValueError naming the run and the field for
    a value `simulate` refuses (`scenarios.validate`: NaN, negative masses, std, m_hat0 ...) or an
    a_max below the task's minimum (concrete values only)."""
    n = int(np.shape(scenarios.a_max)[0]) if np.ndim(scenarios.a_max) == 1 else 0
    if n == 0:
        raise ValueError("scenarios must be a batched Scenario with a leading axis of length >= 1")
    if any(isinstance(v, jax.core.Tracer) for v in scenarios):
        return n
    try:
        validate(scenarios)
    except ValueError:
        for i in range(n):  # name the first bad run
            try:
                validate(jax.tree_util.tree_map(lambda a: np.asarray(a)[i], scenarios))
            except ValueError as e:
                raise ValueError(f"run {i}: {e}") from None
        raise
    a = np.asarray(scenarios.a_max) / G0
    low = np.flatnonzero(a < min_a_max_g() - 1e-9)
    if low.size:
        raise ValueError(f"run {low[0]}: scenario field a_max is {a[low[0]]:.4g} G, below the task's minimum "
                         f"{min_a_max_g():.4f} G ({low.size} run(s) in all)")
    return n


def chunk_size(n: int, chunk: int | None, n_devices: int) -> int:
    """Runs per vmapped call: min(chunk or n, n) rounded up to a multiple of the device count."""
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer)) or chunk <= 0):
        raise ValueError(f"chunk must be a positive integer or None, got {chunk!r}")
    c = min(chunk or n, n)
    return -(-c // n_devices) * n_devices


def monte_carlo(controllers, gains, scenarios: Scenario, key, chunk: int | None = 128, *, n_steps: int | None = None,
                robot: T3KR | None = None, devices=None, exact_sign: bool = False,
                progress: Callable | None = None, done: dict | None = None,
                on_chunk: Callable | None = None) -> MonteCarlo:
    """Simulate every scenario of the batch with every law of `controllers`.

    controllers: a name or a sequence of names; gains: {name: gains} (missing laws get
    Table 2's `paper_gains`; None: all Table 2; a flat dict is accepted for one law);
    scenarios: a batched Scenario (e.g. `sample_scenarios`); key: run i's sensor noise is
    `fold_in(key, i)`, the same for every law. chunk: runs per vmapped call (None: all at
    once), rounded up to a multiple of the device count (`chunk_size`); the last chunk is
    padded and the padding dropped. n_steps: task horizon (default `default_horizon()`: the
    full task; a shorter one truncates it). devices: default jax.devices().
    progress(controller, done, total, elapsed_s) is called after each chunk (elapsed_s: the
    chunks run by this call, compilation excluded). done: {controller: {start: metrics}} of
    chunks computed before with the same chunk size and devices (metrics: that chunk's
    per-run arrays, as `on_chunk` received them); they are not run again, so an interrupted
    study resumed this way ends with the same numbers. on_chunk(controller, start, metrics)
    is called after each chunk run here (it may raise to stop the study; the chunks passed
    to it are complete). timing counts only the chunks run here (runs_per_s None if none).
    Two-mass joints are integrated with the RK4 substeps that resolve the stiffest run of the
    batch (`substeps_for`; 1 for rigid joints and for S1-hw's stiffness range).
    ValueError for bad controllers, gains or scenarios (`check_scenarios`).
    """
    controllers = (controllers,) if isinstance(controllers, str) else tuple(controllers)
    if not controllers:
        raise ValueError("no controller given")
    for c in controllers:
        ctl.check_name(c)
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"controllers repeat a name: {', '.join(controllers)}")
    gains = _gains_for(controllers, gains)
    robot = robot or T3KR()
    n = check_scenarios(scenarios)
    n_sub = substeps_for(robot, scenarios)  # RK4 substeps that resolve the stiffest run's joint mode (1: rigid)
    if n_steps is not None and (isinstance(n_steps, bool) or not isinstance(n_steps, (int, np.integer))
                                or n_steps <= 0):
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    n_steps = int(n_steps or default_horizon())
    devices = list(devices or jax.devices())
    nd = len(devices)
    c = chunk_size(n, chunk, nd)
    starts = range(0, n, c)
    done = done or {}
    for name, chunks in done.items():
        if name not in controllers:
            raise ValueError(f"done holds chunks of {name!r}, not among the controllers")
        for start, m in chunks.items():
            size = min(c, n - start) if start in starts else -1
            if size < 0 or set(m) != set(METRICS) or any(np.shape(v)[:1] != (size,) for v in m.values()):
                raise ValueError(f"done chunk {start} of {name} does not fit {n} runs in chunks of {c}")
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    host = jax.tree_util.tree_map(np.asarray, scenarios)
    put = lambda a: jax.make_array_from_callback(a.shape, sharding, lambda ix: a[ix])

    def batch(start):
        idx = np.minimum(np.arange(start, start + c), n - 1)  # pad by repeating the last run
        return jax.tree_util.tree_map(lambda a: put(a[idx]), host), put(idx.astype(np.int32))

    runs, summary, timing = {}, {}, {}
    for name in controllers:
        parts = {s: {k: np.asarray(v) for k, v in m.items()} for s, m in done.get(name, {}).items()}
        todo = [s for s in starts if s not in parts]
        g = {k: jnp.asarray(v, float) for k, v in gains[name].items()}
        t0 = t1 = time.perf_counter()
        if todo:
            sc0, i0 = batch(todo[0])
            fn = _chunk.lower(robot, name, g, sc0, i0, key, n_steps, exact_sign, n_sub).compile()
            t1 = time.perf_counter()
        for j, start in enumerate(todo):
            sc_b, i_b = (sc0, i0) if j == 0 else batch(start)
            m = min(c, n - start)
            parts[start] = {k: _gather(v)[:m] for k, v in fn(robot, g, sc_b, i_b, key).items()}
            if on_chunk is not None:
                on_chunk(name, start, parts[start])
            if progress is not None:
                progress(name, sum(min(c, n - s) for s in parts), n, time.perf_counter() - t1)
        t2 = time.perf_counter()
        runs[name] = {k: np.concatenate([parts[s][k] for s in starts]) for k in METRICS}
        summary[name] = summarize(runs[name])
        ran = sum(min(c, n - s) for s in todo)
        timing[name] = dict(compile_s=t1 - t0, run_s=t2 - t1, runs_per_s=ran / (t2 - t1) if ran else None)
    return MonteCarlo(runs, summary, timing, nd, c)


def _stats(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if x.size == 0:
        return dict(mean=None, median=None, p95=None, max=None)
    return dict(mean=float(np.mean(x)), median=float(np.median(x)), p95=float(np.percentile(x, 95)),
                max=float(np.max(x)))


def summarize(runs: dict) -> dict:
    """Statistics (mean, median, p95 by linear interpolation, max) of one law's runs over the
    runs that did not diverge; diverged runs are counted and listed by index. Statistics of
    an empty set are None. RMSE_Tc in mm, RMSE_J in deg, peak motor torque (max over the 4
    joints) in N m, landing error in mm over every released throw (and per run, the worst)."""
    div = np.asarray(runs["diverged"], bool)
    ok = ~div
    land = np.asarray(runs["landing_error"], float)[ok]
    worst = np.array([np.max(r[np.isfinite(r)]) if np.isfinite(r).any() else np.nan for r in land])
    return {
        "n_runs": int(div.size), "n_diverged": int(div.sum()), "diverged_runs": np.flatnonzero(div).tolist(),
        "rmse_cartesian_mm": _stats(runs["rmse_cartesian"][ok]),
        "rmse_joint_deg": _stats(runs["rmse_joint"][ok]),
        "peak_motor_torque_Nm": _stats(np.max(runs["peak_torque"][ok], axis=-1) if ok.any() else []),
        "saturation_fraction": _stats(runs["saturation_fraction"][ok]),
        "landing_error_mm": _stats(land.ravel()),
        "landing_error_worst_mm": _stats(worst),
    }


def rank_correlations(sc: Scenario, runs: dict) -> dict:
    """Spearman rank correlation of each law's RMSE_Tc with each sampled factor (per-run means
    of the vector factors; abs for tau_dist; joint_stiffness and delay_steps where present),
    over the runs that did not diverge: which condition the law is sensitive to.
    {law: {factor: rho or None}}."""
    rank = lambda v: np.argsort(np.argsort(v)).astype(float)
    f = {"a_max": np.asarray(sc.a_max), "payload": np.mean(np.asarray(sc.payloads), 1),
         "I_arm_error": np.asarray(sc.I_arm_error), "noise_std": np.asarray(sc.noise_std),
         "viscous": np.mean(np.asarray(sc.viscous), 1), "coulomb": np.mean(np.asarray(sc.coulomb), 1),
         "abs_tau_dist": np.mean(np.abs(np.asarray(sc.tau_dist)), 1)}
    for k in ("joint_stiffness", "delay_steps"):  # the hardware factors, where sampled (per-run mean)
        if getattr(sc, k) is not None:
            f[k] = np.asarray(getattr(sc, k), float).reshape(len(f["a_max"]), -1).mean(1)
    out = {}
    for name, r in runs.items():
        ok = ~np.asarray(r["diverged"], bool)
        y = np.asarray(r["rmse_cartesian"])[ok]
        out[name] = {k: (float(np.corrcoef(rank(x[ok]), rank(y))[0, 1]) if ok.sum() > 2 and np.ptp(x[ok]) > 0
                         else None) for k, x in f.items()}
    return out


if __name__ == "__main__":  # `python -m dcaljax.montecarlo`: the command line of dcaljax.cli.montecarlo
    import sys

    from dcaljax.cli.montecarlo import main
    sys.exit(main())
