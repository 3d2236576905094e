"""Monte Carlo robustness studies: many randomised P&T runs per control law, vmapped and sharded.

    python -m dcaljax.montecarlo --n 1000 --controllers dcal,arise,rdcal_ag --seed 0 --out out/mc

A run draws its operating conditions with `sample_scenarios` (payload masses per object,
a_max, the I_arm model error, the joint noise std and the unmodelled disturbance Gamma_d of
eq. (1) -- viscous and Coulomb friction plus a constant torque, which the paper names but
never simulates) and is simulated with `simulate(..., record=False)` on its own P&T task.
`monte_carlo` vmaps the runs in chunks of fixed size (bounded memory, one compilation) and
shards each chunk over `jax.devices()` along a 1-D mesh; run i always uses the noise key
`fold_in(key, i)`, so the numbers do not depend on the device count or the chunk size.
Diverged runs are listed by index and never averaged in.

Multi-host: call `jax.distributed.initialize()` (the CLI's `--distributed`) in every
process before anything else; `jax.devices()` then lists the devices of all hosts, every
process runs the same program on the same (deterministic) scenarios, each host computes
the shard of every chunk that lives on its devices, and the results are all-gathered; only
process 0 writes files.
"""
from __future__ import annotations

import argparse
import csv
import math
import os
import sys
import time
from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import controllers as ctl
from .gainsio import check_out_folder, load_gains, write_json
from .metrics import landing_error, peak_torque, rmse_cartesian, rmse_joint, saturation_fraction
from .robot import G0, T3KR
from .scenarios import Scenario
from .simulation import simulate
from .trajectory import default_geometry, default_horizon, min_accel_for, pick_and_throw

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
METRICS = ("rmse_cartesian", "rmse_joint", "peak_torque", "saturation_fraction", "landing_error", "diverged")


def min_a_max_g() -> float:
    """Smallest a_max (in G) of the default task: below it (4.1958 G) the S-curve cannot reach
    a throw's release speed before its release point, so `pick_and_throw` raises ValueError
    (and gives NaN samples under jit)."""
    geo = default_geometry()
    return float(np.max(min_accel_for(geo.v_release, np.linalg.norm(geo.releases - geo.picks, axis=1)))) / G0


def check_ranges(**ranges) -> dict:
    """Default RANGES updated with `ranges`; ValueError for an unknown name, a non-finite or
    inverted (lo > hi) range, or one outside the physical domain. A scalar v means (v, v)."""
    out = dict(RANGES)
    for name, r in ranges.items():
        if name not in RANGES:
            raise ValueError(f"unknown range {name!r}; choose from {', '.join(RANGES)}")
        lo, hi = (r, r) if np.ndim(r) == 0 else tuple(r)
        lo, hi = float(lo), float(hi)
        if not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(f"range {name} must be finite, got ({lo}, {hi})")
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
    return out


def sample_scenarios(key, n: int, *, saturate: bool = False, vel_tau: float = 0.0, m_hat0: float = 0.0,
                     dtype=None, **ranges) -> Scenario:
    """n random scenarios as one batched Scenario (leading axis n).

    Ranges (lo, hi) override RANGES (uniform draws, scalar = fixed): payload (kg, each of
    the 8 objects), a_max_g (G, >= 4.1958), I_arm_error (relative, > -1), noise_std (rad),
    viscous (N m s/rad), coulomb (N m), tau_dist (N m) -- the last three are Gamma_d of
    eq. (1), drawn per joint. Scenario i depends only on fold_in(key, i), not on n.
    saturate, vel_tau, m_hat0 are fixed for every run. ValueError for n <= 0 or bad ranges.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"n must be a positive integer, got {n!r}")
    r = check_ranges(**ranges)
    return _sample(key, int(n), tuple(r.items()), float(saturate), float(vel_tau), float(m_hat0),
                   jnp.dtype(dtype or jnp.result_type(float)))


@partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6))
def _sample(key, n, ranges, saturate, vel_tau, m_hat0, dtype):
    r = dict(ranges)

    sizes = dict(a_max_g=1, payload=8, I_arm_error=1, noise_std=1, viscous=4, coulomb=4, tau_dist=4)
    ends = dict(zip(sizes, np.cumsum(list(sizes.values()))))
    lo = jnp.asarray(np.concatenate([np.full(m, r[k][0]) for k, m in sizes.items()]), dtype)
    hi = jnp.asarray(np.concatenate([np.full(m, r[k][1]) for k, m in sizes.items()]), dtype)

    def one(i):  # one uniform draw of all 23 numbers of run i
        v = lo + (hi - lo) * jax.random.uniform(jax.random.fold_in(key, i), lo.shape, dtype)
        f = lambda k: v[ends[k] - sizes[k]:ends[k]]
        z = jnp.zeros((), dtype)
        return Scenario(G0 * f("a_max_g")[0], f("payload"), f("I_arm_error")[0], f("noise_std")[0], z + vel_tau,
                        f("viscous"), f("coulomb"), f("tau_dist"), z + saturate, z + m_hat0)

    return jax.vmap(one)(jnp.arange(n))


# --------------------------------------------------------------------------- the runs

def _run_metrics(robot, controller, gains, sc, i, key, n_steps, exact_sign):
    """One run: its task at sc.a_max, the closed loop, and the per-run metrics."""
    task = pick_and_throw(sc.a_max, robot, n_steps=n_steps)
    out = simulate(robot, controller, gains, sc, jax.random.fold_in(key, i), task, exact_sign=exact_sign,
                   record=False)
    rc, rj = rmse_cartesian(out), rmse_joint(out)
    released = (task.release_index >= 0) & (task.release_index < task.t.shape[0])  # a short horizon may cut throws
    diverged = out.diverged | ~jnp.isfinite(rc) | ~jnp.isfinite(rj)
    return dict(rmse_cartesian=rc, rmse_joint=rj, peak_torque=peak_torque(out), saturation_fraction=
                saturation_fraction(out), landing_error=jnp.where(released, landing_error(out), jnp.nan),
                diverged=diverged)


@partial(jax.jit, static_argnums=(1, 6, 7))
def _chunk(robot, controller, gains, sc, idx, key, n_steps, exact_sign):
    return jax.vmap(lambda s, i: _run_metrics(robot, controller, gains, s, i, key, n_steps, exact_sign))(sc, idx)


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


def monte_carlo(controllers, gains, scenarios: Scenario, key, chunk: int | None = 128, *, n_steps: int | None = None,
                robot: T3KR | None = None, devices=None, exact_sign: bool = False,
                progress: Callable | None = None) -> MonteCarlo:
    """Simulate every scenario of the batch with every law of `controllers`.

    controllers: a name or a sequence of names; gains: {name: gains} (missing laws get
    Table 2's `paper_gains`; None: all Table 2; a flat dict is accepted for one law);
    scenarios: a batched Scenario (e.g. `sample_scenarios`); key: run i's sensor noise is
    `fold_in(key, i)`, the same for every law. chunk: runs per vmapped call (None: all at
    once), rounded up to a multiple of the device count; the last chunk is padded and the
    padding dropped. n_steps: task horizon (default `default_horizon()`: the full task; a
    shorter one truncates it). devices: default jax.devices(). progress(controller, done,
    total, elapsed_s) is called after each chunk. ValueError for bad controllers or gains.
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
    n = int(np.shape(scenarios.a_max)[0]) if np.ndim(scenarios.a_max) == 1 else 0
    if n == 0:
        raise ValueError("scenarios must be a batched Scenario with a leading axis of length >= 1")
    if n_steps is not None and (not isinstance(n_steps, (int, np.integer)) or n_steps <= 0):
        raise ValueError(f"n_steps must be a positive integer, got {n_steps!r}")
    n_steps = int(n_steps or default_horizon())
    devices = list(devices or jax.devices())
    nd = len(devices)
    if chunk is not None and (not isinstance(chunk, (int, np.integer)) or chunk <= 0):
        raise ValueError(f"chunk must be a positive integer or None, got {chunk!r}")
    c = min(chunk or n, n)
    c = -(-c // nd) * nd
    sharding = NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))
    host = jax.tree_util.tree_map(np.asarray, scenarios)
    put = lambda a: jax.make_array_from_callback(a.shape, sharding, lambda ix: a[ix])

    def batch(start):
        idx = np.minimum(np.arange(start, start + c), n - 1)  # pad by repeating the last run
        return jax.tree_util.tree_map(lambda a: put(a[idx]), host), put(idx.astype(np.int32))

    runs, summary, timing = {}, {}, {}
    for name in controllers:
        g = {k: jnp.asarray(v, float) for k, v in gains[name].items()}
        t0 = time.perf_counter()
        sc0, i0 = batch(0)
        fn = _chunk.lower(robot, name, g, sc0, i0, key, n_steps, exact_sign).compile()
        t1 = time.perf_counter()
        parts = []
        for start in range(0, n, c):
            sc_b, i_b = (sc0, i0) if start == 0 else batch(start)
            m = min(c, n - start)
            parts.append({k: _gather(v)[:m] for k, v in fn(robot, g, sc_b, i_b, key).items()})
            if progress is not None:
                progress(name, start + m, n, time.perf_counter() - t1)
        t2 = time.perf_counter()
        runs[name] = {k: np.concatenate([p[k] for p in parts]) for k in METRICS}
        summary[name] = summarize(runs[name])
        timing[name] = dict(compile_s=t1 - t0, run_s=t2 - t1, runs_per_s=n / (t2 - t1))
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
    of the vector factors; abs for tau_dist), over the runs that did not diverge: which
    condition the law is sensitive to. {law: {factor: rho or None}}."""
    rank = lambda v: np.argsort(np.argsort(v)).astype(float)
    f = {"a_max": np.asarray(sc.a_max), "payload": np.mean(np.asarray(sc.payloads), 1),
         "I_arm_error": np.asarray(sc.I_arm_error), "noise_std": np.asarray(sc.noise_std),
         "viscous": np.mean(np.asarray(sc.viscous), 1), "coulomb": np.mean(np.asarray(sc.coulomb), 1),
         "abs_tau_dist": np.mean(np.abs(np.asarray(sc.tau_dist)), 1)}
    out = {}
    for name, r in runs.items():
        ok = ~np.asarray(r["diverged"], bool)
        y = np.asarray(r["rmse_cartesian"])[ok]
        out[name] = {k: (float(np.corrcoef(rank(x[ok]), rank(y))[0, 1]) if ok.sum() > 2 and np.ptp(x[ok]) > 0
                         else None) for k, x in f.items()}
    return out


# ------------------------------------------------------------------------------- the CLI

class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)


def _parser():
    p = _Parser(prog="python -m dcaljax.montecarlo", description=__doc__.split("\n\n")[0])
    p.add_argument("--n", type=int, default=100, help="number of runs (default 100)")
    p.add_argument("--controllers", default="dcal,arise,rdcal_ag", help="comma-separated laws")
    p.add_argument("--gains", nargs="+", default=[], metavar="FILE", help='{"controller": ..., "gains": {...}} files')
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=os.path.join("out", "montecarlo"), help="output folder")
    p.add_argument("--chunk", type=int, default=128, help="runs per vmapped call (memory bound)")
    p.add_argument("--n-steps", type=int, default=None, help="task horizon (default: the full task)")
    p.add_argument("--saturate", action="store_true", help="clip torques at the actuator limit")
    p.add_argument("--distributed", action="store_true", help="call jax.distributed.initialize() first")
    p.add_argument("--no-plots", action="store_true")
    for name, (lo, hi) in RANGES.items():
        p.add_argument("--" + name.replace("_", "-"), type=float, nargs=2, metavar=("LO", "HI"), default=None,
                       help=f"range of {name} (default {lo:g} {hi:g})")
    return p


def _scenario_columns(sc):
    cols = {"a_max_g": np.asarray(sc.a_max) / G0}
    cols.update({f"payload_{j + 1}_kg": np.asarray(sc.payloads)[:, j] for j in range(8)})
    cols["I_arm_error"], cols["noise_std_rad"] = np.asarray(sc.I_arm_error), np.asarray(sc.noise_std)
    for f, unit in (("viscous", "Nms"), ("coulomb", "Nm"), ("tau_dist", "Nm")):
        cols.update({f"{f}_{j + 1}_{unit}": np.asarray(getattr(sc, f))[:, j] for j in range(4)})
    return cols


def _metric_columns(name, r):
    land = r["landing_error"]
    fin = np.isfinite(land)
    mean = np.where(fin.any(1), np.nansum(np.where(fin, land, 0), 1) / np.maximum(fin.sum(1), 1), np.nan)
    worst = np.where(fin.any(1), np.max(np.where(fin, land, -np.inf), 1), np.nan)
    return {f"{name}_rmse_cartesian_mm": r["rmse_cartesian"], f"{name}_rmse_joint_deg": r["rmse_joint"],
            f"{name}_peak_motor_torque_Nm": np.max(r["peak_torque"], 1),
            f"{name}_saturation_fraction": r["saturation_fraction"], f"{name}_landing_mean_mm": mean,
            f"{name}_landing_worst_mm": worst, f"{name}_diverged": r["diverged"].astype(int)}


def _plots(out, sc, res):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    names = list(res.runs)
    ok = {c: ~res.runs[c]["diverged"] for c in names}
    labels = [f"{c}\n({int((~ok[c]).sum())} diverged)" for c in names]
    metrics = (("rmse_cartesian", "RMSE$_{Tc}$ (mm)"), ("rmse_joint", "RMSE$_J$ (deg)"))
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    for ax, (m, lab) in zip(axs, metrics):
        data = [res.runs[c][m][ok[c]] for c in names]
        pos = [i + 1 for i, d in enumerate(data) if d.size]
        if pos:
            ax.violinplot([data[i - 1] for i in pos], pos, showextrema=False)
            ax.boxplot([data[i - 1] for i in pos], positions=pos, widths=0.15, showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), labels)
        ax.set_ylabel(lab)
        ax.set_yscale("log")
    fig.suptitle(f"Monte Carlo, {len(sc.a_max)} runs per law (diverged runs excluded)")
    fig.tight_layout()
    fig.savefig(os.path.join(out, "rmse_box.png"), dpi=120)
    plt.close(fig)
    xs = (("payload", np.mean(np.asarray(sc.payloads), 1), "mean payload per object (kg)"),
          ("amax", np.asarray(sc.a_max) / G0, "a$_{max}$ (G)"))
    for tag, x, xlab in xs:
        fig, axs = plt.subplots(1, 2, figsize=(10, 4))
        for ax, (m, lab) in zip(axs, metrics):
            for c in names:
                ax.scatter(x[ok[c]], res.runs[c][m][ok[c]], s=6, alpha=0.6, label=c)
            ax.set_xlabel(xlab)
            ax.set_ylabel(lab)
            ax.set_yscale("log")
        axs[0].legend()
        fig.tight_layout()
        fig.savefig(os.path.join(out, f"rmse_vs_{tag}.png"), dpi=120)
        plt.close(fig)


def main(argv=None) -> int:
    a = _parser().parse_args(argv)
    try:
        if a.n <= 0:
            raise ValueError(f"--n must be positive, got {a.n}")
        if a.chunk <= 0:
            raise ValueError(f"--chunk must be positive, got {a.chunk}")
        if a.n_steps is not None and a.n_steps <= 0:
            raise ValueError(f"--n-steps must be positive, got {a.n_steps}")
        names = [c.strip() for c in a.controllers.split(",") if c.strip()]
        if not names:
            raise ValueError("--controllers is empty; choose from " + ", ".join(ctl.NAMES))
        for c in names:
            ctl.check_name(c)
        gains = {}
        for path in a.gains:
            c, g = load_gains(path)  # ValueError naming the file
            if c not in names:
                raise ValueError(f"gains file {path} is for {c!r}, which is not in --controllers {','.join(names)}")
            if c in gains:
                raise ValueError(f"two gains files for {c!r}")
            gains[c] = g
        ranges = {k: tuple(getattr(a, k)) for k in RANGES if getattr(a, k) is not None}
        check_ranges(**ranges)
        check_out_folder(a.out)
    except ValueError as e:
        sys.stderr.write(f"montecarlo: error: {e}\n")
        return 2
    if a.distributed:
        jax.distributed.initialize()
    root = jax.random.key(a.seed)
    sc = sample_scenarios(jax.random.fold_in(root, 0), a.n, saturate=a.saturate, **ranges)

    def progress(name, done, total, el):
        rate = done / el if el > 0 else float("nan")
        print(f"[{name}] {done}/{total} runs, {rate:.1f} runs/s, ETA {(total - done) / rate:.0f} s",
              file=sys.stderr, flush=True)

    res = monte_carlo(names, gains, sc, jax.random.fold_in(root, 1), a.chunk, n_steps=a.n_steps, progress=progress)
    if jax.process_index() != 0:
        return 0
    os.makedirs(a.out, exist_ok=True)
    used = {c: {k: float(v) for k, v in _gains_for(names, gains)[c].items()} for c in names}
    results = {
        "config": dict(n=a.n, seed=a.seed, controllers=names, gains=used, gains_files=a.gains,
                       ranges={k: list(v) for k, v in check_ranges(**ranges).items()}, saturate=a.saturate,
                       n_steps=a.n_steps, chunk=res.chunk, devices=res.devices, jax=jax.__version__,
                       platform=jax.devices()[0].platform, tau_max_Nm=float(T3KR().tau_max)),
        "summary": res.summary, "timing": res.timing, "rank_correlation_rmse_tc": rank_correlations(sc, res.runs),
    }
    write_json(os.path.join(a.out, "results.json"), results)
    cols = {"run": np.arange(a.n), **_scenario_columns(sc)}
    for c in names:
        cols.update(_metric_columns(c, res.runs[c]))
    with open(os.path.join(a.out, "samples.csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i in range(a.n):
            w.writerow([f"{float(v[i]):.10g}" if np.issubdtype(v.dtype, np.floating) else int(v[i])
                        for v in cols.values()])
    if not a.no_plots:
        _plots(a.out, sc, res)
    for c in names:
        s = res.summary[c]
        fmt = lambda d: "n/a" if d["mean"] is None else f"{d['mean']:.3g}/{d['median']:.3g}/{d['p95']:.3g}/{d['max']:.3g}"
        print(f"{c}: diverged {s['n_diverged']}/{s['n_runs']}; RMSE_Tc mm mean/median/p95/max "
              f"{fmt(s['rmse_cartesian_mm'])}; RMSE_J deg {fmt(s['rmse_joint_deg'])}")
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
