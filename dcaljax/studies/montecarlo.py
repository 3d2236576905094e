"""Monte Carlo robustness studies: many randomised P&T runs per control law, vmapped and sharded.

    python -m dcaljax.cli.montecarlo --n 1000 --controllers dcal,arise,rdcal_ag --seed 0 --out out/mc

(the command line lives in `dcaljax.cli.montecarlo`; this module only computes and returns).
A run draws its operating conditions with `sample_scenarios` (module `sampling`: payload masses per object,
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

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..checks import positive_int
from ..model.robot import G0, T3KR
from ..mujoco.loop import check_masses
from ..sim import controllers as ctl
from ..sim.metrics import (
    landing_error,
    peak_torque,
    rmse_cartesian,
    rmse_cartesian_measured,
    rmse_joint,
    saturation_fraction,
)
from ..sim.plant import substeps_for
from ..sim.scenarios import Scenario, validate
from ..sim.simulation import schedule_phases
from .batch import chunk_size, run_batch
from .statistics import describe
from .sampling import HW_OPTIONAL, HW_RANGES, RANGES, check_ranges, hw_fixed, min_a_max_g, sample_scenarios  # noqa: F401

METRICS = (
    "rmse_cartesian",
    "rmse_cartesian_measured",
    "rmse_joint",
    "peak_torque",
    "saturation_fraction",
    "landing_error",
    "diverged",
)


# --------------------------------------------------------------------------- the runs


def run_metrics(out, task):
    """What a study keeps of one run (`batch.run_batch`'s reducer): RMSE_Tc (of the true platform,
    and through FK of the measured joints), RMSE_J, peak torque, saturation, landing error (NaN
    for a throw past a short horizon) and diverged."""
    rc, rj = rmse_cartesian(out), rmse_joint(out)
    released = (task.release_index >= 0) & (task.release_index < task.n_steps)  # a short horizon may cut throws
    diverged = out.diverged | ~jnp.isfinite(rc) | ~jnp.isfinite(rj)
    return dict(
        rmse_cartesian=rc,
        rmse_cartesian_measured=rmse_cartesian_measured(out),
        rmse_joint=rj,
        peak_torque=peak_torque(out),
        saturation_fraction=saturation_fraction(out),
        landing_error=jnp.where(released, landing_error(out), jnp.nan),
        diverged=diverged,
    )


class MonteCarlo(NamedTuple):
    """runs[controller][metric]: per-run numpy arrays (n,) ((n, 4) peak_torque, (n, 8)
    landing_error); summary[controller]: `summarize` of them; timing[controller]: compile_s,
    run_s (after compilation), runs_per_s; devices, chunk (per chunk, a multiple of devices)."""

    runs: dict
    summary: dict
    timing: dict
    devices: int
    chunk: int


def _gains_for(controllers, gains, phases=1):
    gains = dict(gains or {})
    if len(controllers) == 1 and gains and not set(gains) & set(ctl.NAMES):
        gains = {controllers[0]: gains}  # a flat gains dict of the only law
    extra = [c for c in gains if c not in controllers]
    if extra:
        raise ValueError(
            f"gains given for {', '.join(map(str, extra))}, not among the controllers {', '.join(controllers)}"
        )
    if phases > 1 and any(c not in gains for c in controllers):
        raise ValueError("a gain schedule needs scheduled gains for every controller (Table 2's are constant)")
    return {c: ctl.validate_gains(c, dict(gains[c]) if c in gains else ctl.paper_gains(c), phases) for c in controllers}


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
        raise ValueError(
            f"run {low[0]}: scenario field a_max is {a[low[0]]:.4g} G, below the task's minimum "
            f"{min_a_max_g():.4f} G ({low.size} run(s) in all)"
        )
    return n


def _check_done(done: dict, controllers, n: int, c: int) -> dict:
    """done (chunks computed before) after checking that each fits n runs in chunks of c."""
    starts = range(0, n, c)
    for name, chunks in done.items():
        if name not in controllers:
            raise ValueError(f"done holds chunks of {name!r}, not among the controllers")
        for start, m in chunks.items():
            size = min(c, n - start) if start in starts else -1
            if size < 0 or set(m) != set(METRICS) or any(np.shape(v)[:1] != (size,) for v in m.values()):
                raise ValueError(f"done chunk {start} of {name} does not fit {n} runs in chunks of {c}")
    return done


def _law_names(controllers) -> tuple:
    """controllers (a name or a sequence) as a tuple; ValueError for none, an unknown or a repeated name."""
    controllers = (controllers,) if isinstance(controllers, str) else tuple(controllers)
    if not controllers:
        raise ValueError("no controller given")
    for c in controllers:
        ctl.check_name(c)
    if len(set(controllers)) != len(controllers):
        raise ValueError(f"controllers repeat a name: {', '.join(controllers)}")
    return controllers


def monte_carlo(
    controllers,
    gains,
    scenarios: Scenario,
    key,
    chunk: int | None = 128,
    *,
    n_steps: int | None = None,
    robot: T3KR | None = None,
    devices=None,
    exact_sign: bool = False,
    progress: Callable | None = None,
    done: dict | None = None,
    on_chunk: Callable | None = None,
    schedule: str | None = None,
    mujoco: str | None = None,
    should_stop: Callable | None = None,
) -> MonteCarlo:
    """Simulate every scenario of the batch with every law of `controllers` (`batch.run_batch`).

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
    study resumed this way ends with the same numbers. on_chunk(controller, start, metrics) after
    each chunk run here (it may raise to stop the study). timing: the chunks run here only.
    Two-mass joints: the RK4 substeps of the stiffest run (`substeps_for`). schedule: every law's gains over the task's phases (`dj.load_schedule`). mujoco: the
    runs on the MuJoCo robot of that mass model ("paper", "full") instead of the library's plant
    (`dcaljax.mujoco.loop`; should_stop() polled within its chunks: `Stopped` once true).
    ValueError for bad controllers, gains or scenarios (`check_scenarios`).
    """
    controllers = _law_names(controllers)
    check_masses(mujoco, none_ok=True)
    gains = _gains_for(controllers, gains, schedule_phases(schedule))
    robot = robot or T3KR()
    n = check_scenarios(scenarios)
    n_sub = substeps_for(robot, scenarios)  # RK4 substeps that resolve the stiffest run's joint mode (1: rigid)
    positive_int(n_steps, "n_steps", none_ok=True)
    devices = list(devices or jax.devices())
    c = chunk_size(n, chunk, len(devices))
    done = _check_done(done or {}, controllers, n, c)
    runs, summary, timing = {}, {}, {}
    for name in controllers:
        prior = {s: {k: np.asarray(v) for k, v in m.items()} for s, m in done.get(name, {}).items()}
        runs[name], tm = run_batch(
            robot, name, gains[name], scenarios, key, n, n_steps=n_steps, chunk=c, schedule=schedule,
            exact_sign=exact_sign, substeps=n_sub, reduce=run_metrics, devices=devices, done=prior, mujoco=mujoco,
            should_stop=should_stop, **_hooks(name, on_chunk, progress)
        )  # fmt: skip
        summary[name] = summarize(runs[name])
        rate = tm["ran"] / tm["run_s"] if tm["ran"] else None
        timing[name] = dict(compile_s=tm["compile_s"], run_s=tm["run_s"], runs_per_s=rate)
    return MonteCarlo(runs, summary, timing, len(devices), c)


def _hooks(name, on_chunk, progress) -> dict:
    """run_batch's on_chunk and progress of law `name` from the study's (which take the name)."""
    return dict(
        on_chunk=None if on_chunk is None else (lambda start, m: on_chunk(name, start, m)),
        progress=None if progress is None else (lambda d, total, el: progress(name, d, total, el)),
    )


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
        "n_runs": int(div.size),
        "n_diverged": int(div.sum()),
        "diverged_runs": np.flatnonzero(div).tolist(),
        "rmse_cartesian_mm": describe(runs["rmse_cartesian"][ok]),
        "rmse_cartesian_measured_mm": describe(runs["rmse_cartesian_measured"][ok]),
        "rmse_joint_deg": describe(runs["rmse_joint"][ok]),
        "peak_motor_torque_Nm": describe(np.max(runs["peak_torque"][ok], axis=-1) if ok.any() else []),
        "saturation_fraction": describe(runs["saturation_fraction"][ok]),
        "landing_error_mm": describe(land.ravel()),
        "landing_error_worst_mm": describe(worst),
    }


def rank_correlations(sc: Scenario, runs: dict) -> dict:
    """Spearman rank correlation of each law's RMSE_Tc with each sampled factor (per-run means
    of the vector factors; abs for tau_dist; joint_stiffness and delay_steps where present),
    over the runs that did not diverge: which condition the law is sensitive to.
    {law: {factor: rho or None}}."""
    rank = lambda v: np.argsort(np.argsort(v)).astype(float)
    f = {
        "a_max": np.asarray(sc.a_max),
        "payload": np.mean(np.asarray(sc.payloads), 1),
        "I_arm_error": np.asarray(sc.I_arm_error),
        "noise_std": np.asarray(sc.noise_std),
        "viscous": np.mean(np.asarray(sc.viscous), 1),
        "coulomb": np.mean(np.asarray(sc.coulomb), 1),
        "abs_tau_dist": np.mean(np.abs(np.asarray(sc.tau_dist)), 1),
    }
    for k in ("joint_stiffness", "delay_steps"):  # the hardware factors, where sampled (per-run mean)
        if getattr(sc, k) is not None:
            f[k] = np.asarray(getattr(sc, k), float).reshape(len(f["a_max"]), -1).mean(1)
    out = {}
    for name, r in runs.items():
        ok = ~np.asarray(r["diverged"], bool)
        y = np.asarray(r["rmse_cartesian"])[ok]
        out[name] = {
            k: (float(np.corrcoef(rank(x[ok]), rank(y))[0, 1]) if ok.sum() > 2 and np.ptp(x[ok]) > 0 else None)
            for k, x in f.items()
        }
    return out
