"""Simulator throughput: one S1 rollout, vmapped batches, f64 vs f32, scan unroll, NumPy peer.

    python -m benchmarks.throughput [--repeats 5] [--batch-steps 2000] [--numpy-steps 1500]
                                    [--baseline DIR] [--json FILE] [--devices N]

Compile and run times are measured separately (jax.jit(...).lower(...).compile(), then the
compiled executable). Every rate is the median of --repeats runs with the range over the runs.
Batches vmap record=False rollouts over noise keys on the first --batch-steps samples of the
S1 task (the cost per step does not depend on the phase of the task); the NumPy loop runs on
the first --numpy-steps samples and its rate is compared per step. --baseline DIR times the
single rollout of another checkout (a directory holding its dcaljax/) in subprocesses
interleaved with this one, for a before/after ratio on the same machine. The batches are
sharded over --devices host devices (default one per core; single rollouts run on one).
Exit code 1 when a target is missed, 2 for bad arguments.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax import cli

from . import output, reference_numpy
from .timing import compile_time, fmt_rate, git_rev, machine, rate, s1_task, stats, timed

PROG = "python -m benchmarks.throughput"


TARGET_SINGLE = 100e3  # steps/s, one full-task rollout
TARGET_VS_NUMPY = 20.0  # x the NumPy loop
TARGET_BATCH = 500e3  # env-steps/s at B >= 256
BATCHES = (1, 16, 256, 1024)


def _single_fn(law, record, unroll=1):
    def f(robot, gains, sc, key, task):
        return dj.simulate(robot, law, gains, sc, key, task, record=record, unroll=unroll)

    return jax.jit(f)


def _batch_fn(law, unroll=1):
    def f(robot, gains, sc, keys, task):
        run = lambda k: dj.simulate(robot, law, gains, sc, k, task, record=False, unroll=unroll).summary
        return jax.vmap(run)(keys)

    return jax.jit(f)


def measure_single(law, record, repeats, unroll=1, dtype=None):
    robot, sc, task = s1_task(dtype=dtype)
    g = dj.paper_gains(law)
    if dtype is not None:
        g = {k: jnp.asarray(v, dtype) for k, v in g.items()}
    args = (robot, g, sc, jax.random.key(0), task)
    exe, tc = compile_time(_single_fn(law, record, unroll), *args)
    ts = timed(exe, *args, repeats=repeats)
    out = exe(*args)
    n = int(task.t.shape[0])
    return {
        "law": law,
        "record": record,
        "unroll": unroll,
        "dtype": str(task.X.dtype),
        "steps": n,
        "compile_s": tc,
        "run_s": stats(ts),
        "steps_per_s": rate(n, ts),
        "rmse_tc": float(dj.rmse_cartesian(out)),
        "out_dtype": str(out.summary.se_cart.dtype),
    }


def measure_batch(law, B, n_steps, repeats, dtype=None, unroll=1):
    robot, sc, task = s1_task(n_steps=n_steps, dtype=dtype)
    g = dj.paper_gains(law)
    if dtype is not None:
        g = {k: jnp.asarray(v, dtype) for k, v in g.items()}
    keys = dj.shard_batch(jax.random.split(jax.random.key(1), B), B)  # over the devices dividing B
    args = (robot, g, sc, keys, task)
    exe, tc = compile_time(_batch_fn(law, unroll), *args)
    ts = timed(exe, *args, repeats=repeats)
    return {
        "law": law,
        "B": B,
        "steps": n_steps,
        "dtype": str(task.X.dtype),
        "compile_s": tc,
        "run_s": stats(ts),
        "env_steps_per_s": rate(B * n_steps, ts),
    }


def f64_ops_in(law, dtype=jnp.float32):
    """Number of f64 values in the optimised HLO of the f32 rollout (0: no silent promotion)."""
    robot, sc, task = s1_task(n_steps=64, dtype=dtype)
    g = {k: jnp.asarray(v, dtype) for k, v in dj.paper_gains(law).items()}
    txt = _single_fn(law, False).lower(robot, g, sc, jax.random.key(0), task).compile().as_text()
    return txt.count("f64[")


def measure_numpy(law, n_steps, repeats):
    robot, sc, task = s1_task(n_steps=n_steps)
    noise = np.asarray(sc.noise_std * jax.random.normal(jax.random.key(0), (n_steps, 4)))
    g = dj.paper_gains(law)
    ts = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        r = reference_numpy.simulate(robot, law, g, sc, task, noise)
        ts.append(time.perf_counter() - t0)
    jx = dj.simulate(robot, law, g, sc, jax.random.key(0), task, record=False)
    return {
        "law": law,
        "steps": n_steps,
        "run_s": stats(ts),
        "steps_per_s": rate(n_steps, ts),
        "rmse_tc_numpy": r["rmse_tc"],
        "rmse_tc_jax": float(dj.rmse_cartesian(jx)),
    }


_CHILD = r"""
import json, sys, time, statistics
import jax
jax.config.update("jax_enable_x64", True)  # the programs' precision (either tree)
import dcaljax as dj
from dcaljax.model import trajectory as tr
rb = dj.T3KR(); sc = dj.scenario("S1")
task = dj.pick_and_throw(sc.a_max, rb, n_steps=tr.default_horizon())
g = dj.paper_gains(sys.argv[1]); rec = sys.argv[2] == "1"
f = jax.jit(lambda rb, g, sc, k, t: dj.simulate(rb, sys.argv[1], g, sc, k, t, record=rec))
args = (rb, g, sc, jax.random.key(0), task)
t0 = time.perf_counter(); exe = f.lower(*args).compile(); tc = time.perf_counter() - t0
jax.block_until_ready(exe(*args)); ts = []
for _ in range(int(sys.argv[3])):
    t0 = time.perf_counter(); jax.block_until_ready(exe(*args)); ts.append(time.perf_counter() - t0)
o = exe(*args)
print(json.dumps({"compile_s": tc, "ts": ts, "n": int(task.t.shape[0]), "rmse_tc": float(dj.rmse_cartesian(o))}))
"""


def measure_baseline(baseline_dir, law, record, repeats, rounds=3):
    """Interleaved subprocess runs of the baseline tree and this tree: (baseline, current) lists."""
    here = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    res = {"baseline": [], "current": []}
    for _ in range(rounds):
        for name, root in (("baseline", os.path.abspath(baseline_dir)), ("current", here)):
            env = {**os.environ, "PYTHONPATH": root}
            p = subprocess.run(
                [sys.executable, "-c", _CHILD, law, "1" if record else "0", str(repeats)],
                env=env,
                cwd=root,
                capture_output=True,
                text=True,
            )
            if p.returncode:
                raise RuntimeError(f"{name} run failed:\n{p.stderr[-2000:]}")
            res[name].append(json.loads(p.stdout.strip().splitlines()[-1]))
    out = {}
    for name, runs in res.items():
        ts = [t for r in runs for t in r["ts"]]
        out[name] = {
            "compile_s": [r["compile_s"] for r in runs],
            "run_s": stats(ts),
            "steps_per_s": rate(runs[0]["n"], ts),
            "rmse_tc": runs[0]["rmse_tc"],
        }
    out["speedup_median"] = out["baseline"]["run_s"]["median"] / out["current"]["run_s"]["median"]
    return out


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--repeats", type=cli.positive_int, default=5)
    p.add_argument("--batch-steps", type=cli.positive_int, default=2000)
    p.add_argument("--numpy-steps", type=cli.positive_int, default=1500)
    p.add_argument("--batches", type=str, default=",".join(map(str, BATCHES)))
    p.add_argument("--baseline", type=str, default=None, help="directory of another checkout (holds dcaljax/)")
    p.add_argument(
        "--devices",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="host devices the batches are sharded over (default: one per core)",
    )
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    batches = output.comma_ints(a.batches, "--batches")
    if a.numpy_steps < 2:
        p.error("--numpy-steps must be >= 2")
    if a.baseline and not os.path.isdir(os.path.join(a.baseline, "dcaljax")):
        p.error(f"--baseline {a.baseline!r} holds no dcaljax/ package")
    nd = cli.use_devices(a.devices, a.devices is not None)  # before any JAX computation

    info = machine()
    info["devices"] = nd
    info["rev"] = git_rev(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    print("machine:", json.dumps(info))
    R = {"machine": info, "args": vars(a)}
    R["single"] = []
    for law in ("dcal", "rdcal_ag"):
        for record in (True, False):
            r = measure_single(law, record, a.repeats)
            R["single"].append(r)
            print(
                f"single {law:8s} record={record!s:5s} compile {r['compile_s']:.2f} s, run "
                f"{r['run_s']['median'] * 1e3:.1f} ms: {fmt_rate(r['steps_per_s'], ' steps/s')}"
            )
    R["unroll"] = []
    for u in (1, 2, 4):
        r = measure_single("dcal", False, a.repeats, unroll=u)
        R["unroll"].append(r)
        print(f"unroll={u} dcal record=False compile {r['compile_s']:.2f} s: {fmt_rate(r['steps_per_s'], ' steps/s')}")
    R["batch"] = []
    for B in batches:
        r = measure_batch("dcal", B, a.batch_steps, a.repeats)
        R["batch"].append(r)
        print(
            f"batch B={B:5d} x {a.batch_steps} steps compile {r['compile_s']:.2f} s, run "
            f"{r['run_s']['median']:.3f} s: {fmt_rate(r['env_steps_per_s'], ' env-steps/s')}"
        )
    R["f32"] = {
        "single": measure_single("dcal", False, a.repeats, dtype=jnp.float32),
        "batch": [measure_batch("dcal", B, a.batch_steps, a.repeats, dtype=jnp.float32) for B in batches if B >= 256],
        "f64_values_in_hlo": f64_ops_in("dcal"),
    }
    s64 = next(r for r in R["single"] if r["law"] == "dcal" and not r["record"])
    s32 = R["f32"]["single"]
    R["f32"]["rmse_rel_diff"] = abs(s32["rmse_tc"] / s64["rmse_tc"] - 1)
    print(
        f"f32 single dcal: {fmt_rate(s32['steps_per_s'], ' steps/s')} vs f64 {fmt_rate(s64['steps_per_s'])}; "
        f"RMSE_Tc f32 {s32['rmse_tc']:.6f} mm vs f64 {s64['rmse_tc']:.6f} mm (rel diff "
        f"{R['f32']['rmse_rel_diff']:.1e}); f64 values in the f32 HLO: {R['f32']['f64_values_in_hlo']}"
    )
    for r in R["f32"]["batch"]:
        r64 = next(x for x in R["batch"] if x["B"] == r["B"])
        print(
            f"f32 batch B={r['B']}: {fmt_rate(r['env_steps_per_s'], ' env-steps/s')} "
            f"(x{r['env_steps_per_s']['median'] / r64['env_steps_per_s']['median']:.2f} of f64)"
        )
    R["numpy"] = measure_numpy("dcal", a.numpy_steps, a.repeats)
    nps = R["numpy"]["steps_per_s"]
    print(
        f"numpy dcal, first {a.numpy_steps} steps: {fmt_rate(nps, ' steps/s')} (full task would take "
        f"{s64['steps'] / nps['median']:.1f} s); RMSE numpy {R['numpy']['rmse_tc_numpy']:.12f} jax "
        f"{R['numpy']['rmse_tc_jax']:.12f} mm"
    )
    if a.baseline:
        R["baseline"] = measure_baseline(a.baseline, "dcal", True, a.repeats)
        b, c = R["baseline"]["baseline"], R["baseline"]["current"]
        print(
            f"baseline {a.baseline}: {fmt_rate(b['steps_per_s'], ' steps/s')} compile {b['compile_s']}; "
            f"current {fmt_rate(c['steps_per_s'], ' steps/s')} compile {c['compile_s']}; speed-up "
            f"x{R['baseline']['speedup_median']:.2f}; RMSE_Tc {b['rmse_tc']!r} -> {c['rmse_tc']!r}"
        )

    best_single = max(r["steps_per_s"]["median"] for r in R["single"] if r["law"] == "dcal")
    single_rec = next(r for r in R["single"] if r["law"] == "dcal" and r["record"])["steps_per_s"]["median"]
    big = [r["env_steps_per_s"]["median"] for r in R["batch"] if r["B"] >= 256]
    checks = [
        ("single rollout >= 100 k steps/s (dcal, record=True)", single_rec >= TARGET_SINGLE, single_rec),
        ("single rollout >= 100 k steps/s (dcal, record=False)", best_single >= TARGET_SINGLE, best_single),
        (">= 20x NumPy (record=True)", single_rec / nps["median"] >= TARGET_VS_NUMPY, single_rec / nps["median"]),
        (
            "batched (B >= 256) >= 500 k env-steps/s (f64)",
            bool(big) and max(big) >= TARGET_BATCH,
            max(big) if big else float("nan"),
        ),
    ]
    R["checks"] = [{"target": t, "pass": bool(ok), "value": v} for t, ok, v in checks]
    for t, ok, v in checks:
        print(f"{'PASS' if ok else 'MISS'}  {t}: {v:,.1f}")
    output.write_json(json_path, R, PROG)
    return 0 if all(ok for _, ok, _ in checks) else 1


if __name__ == "__main__":
    sys.exit(main())
