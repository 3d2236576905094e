"""How far the simulator is from the CPU's arithmetic limit.

    python -m benchmarks.compute_limit [--batch 256] [--steps 2000] [--repeats 5] [--json FILE]

FLOPs and transcendentals per loop step from XLA's cost model
(jax.jit(...).lower(...).compile().cost_analysis() of a record=False rollout). The cost model
counts a loop body once, whatever its trip count (a scan of 1 step and of 1,000 cost the
same), so the whole-program figure is the per-rollout precomputation plus ONE step. One step is
measured as cost(unroll=2) - cost(unroll=1) (the compiled body then holds 2 steps instead of 1;
checked against (cost(unroll=4) - cost(unroll=2)) / 2) on a horizon that is a multiple of the
loop's chunk (no tail loop); the precomputation is the rest. The peak FLOP/s of the machine is
(1) estimated from /proc/cpuinfo as cores x clock x SIMD f64 lanes x 2 (FMA) x 2 FMA units,
(2) measured as the rate of a 2048 x 2048 f64 matmul, and the fraction of each that a vmapped
batch of rollouts reaches is rate x (one step + precomputation / steps).
"""

from __future__ import annotations

import json
import os
import sys

import jax
import jax.numpy as jnp

import dcaljax as dj
from dcaljax import cli

from . import output
from .timing import machine, rate, s1_task, timed

PROG = "python -m benchmarks.compute_limit"


KEYS = ("flops", "transcendentals", "bytes accessed")


def program_cost(n_steps, law="dcal", unroll=1):
    """XLA's cost model of one record=False rollout of n_steps (loop bodies counted once)."""
    robot, sc, task = s1_task(n_steps=n_steps)
    f = jax.jit(lambda rb, g, sc, k, t: dj.simulate(rb, law, g, sc, k, t, record=False, unroll=unroll).summary)
    ca = f.lower(robot, dj.paper_gains(law), sc, jax.random.key(0), task).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {k: float(ca.get(k, float("nan"))) for k in KEYS}


def cost_per_step(n_steps=2000, law="dcal"):
    """One loop step = cost(unroll=2) - cost(unroll=1); cross-check (cost(4) - cost(2)) / 2;
    precomputation = cost(unroll=1) - one step. n_steps must be a multiple of CHUNK (no tail loop)."""
    from dcaljax.sim.simulation import CHUNK

    if n_steps % CHUNK:
        raise ValueError(f"n_steps must be a multiple of {CHUNK} (no tail loop), got {n_steps}")
    c = {u: program_cost(n_steps, law, u) for u in (1, 2, 4)}
    step = {k: c[2][k] - c[1][k] for k in KEYS}
    check = {k: (c[4][k] - c[2][k]) / 2 for k in KEYS}
    pre = {k: c[1][k] - step[k] for k in KEYS}
    return {
        "n_steps": n_steps,
        "program_unroll1": c[1],
        "program_unroll2": c[2],
        "program_unroll4": c[4],
        "step": step,
        "step_check": check,
        "precompute": pre,
        "whole_program_over_steps": {k: c[1][k] / n_steps for k in KEYS},
    }


def cpu_peak_estimate():
    """Peak f64 FLOP/s from the clock and the SIMD flags (an upper bound: 2 FMA ports assumed)."""
    mhz, flags = None, set()
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("cpu MHz") and mhz is None:
                    mhz = float(line.split(":")[1])
                if line.startswith("flags") and not flags:
                    flags = set(line.split(":")[1].split())
    except OSError:
        pass
    lanes = 8 if "avx512f" in flags else 4 if "avx2" in flags else 2
    fma = 2 if "fma" in flags or "avx512f" in flags else 1
    cores = os.cpu_count() or 1
    peak = None if mhz is None else cores * mhz * 1e6 * lanes * fma * 2
    return {
        "cores": cores,
        "mhz": mhz,
        "f64_lanes": lanes,
        "flops_per_fma": fma,
        "fma_units_assumed": 2,
        "peak_f64_flops": peak,
    }


def matmul_rate(n=2048, repeats=5):
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float64)
    f = jax.jit(lambda x: x @ x)
    ts = timed(f, a, repeats=repeats)
    return rate(2 * n**3, ts)


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--batch", type=cli.positive_int, default=256)
    p.add_argument("--steps", type=cli.positive_int, default=2000)
    p.add_argument("--repeats", type=cli.positive_int, default=5)
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    if a.batch < 1 or a.steps < 1 or a.repeats < 1:
        p.error("--batch, --steps and --repeats must be >= 1")
    from .throughput import measure_batch

    R = {"machine": machine(), "args": vars(a)}
    print("machine:", json.dumps(R["machine"]))
    R["cost"] = cost = cost_per_step(2000)
    st, pre, ck = cost["step"], cost["precompute"], cost["step_check"]
    print(
        f"one loop step (XLA cost model, cost(unroll=2) - cost(unroll=1)): {st['flops']:.0f} FLOPs, "
        f"{st['transcendentals']:.0f} transcendentals, {st['bytes accessed']:.0f} bytes "
        f"(check (cost(4) - cost(2)) / 2: {ck['flops']:.0f} FLOPs, {ck['transcendentals']:.0f} transcendentals)"
    )
    print(
        f"precomputation of a 2,000-step rollout: {pre['flops']:.0f} FLOPs, {pre['transcendentals']:.0f} "
        f"transcendentals (the old whole-program / steps figure: {cost['whole_program_over_steps']['flops']:.0f} "
        f"FLOPs per step)"
    )
    R["peak_estimate"] = est = cpu_peak_estimate()
    R["matmul"] = mm = matmul_rate(repeats=a.repeats)
    b = measure_batch("dcal", a.batch, a.steps, a.repeats)
    R["batch"] = b
    per_env_step = st["flops"] + pre["flops"] / a.steps  # the batch's rollouts have a.steps steps
    R["flops_per_env_step"] = per_env_step
    achieved = b["env_steps_per_s"]["median"] * per_env_step
    R["achieved_flops"] = achieved
    pk = est["peak_f64_flops"]
    print(
        f"peak estimate: {est['cores']} cores x {est['mhz']} MHz x {est['f64_lanes']} f64 lanes x 2 (FMA) x 2 units "
        f"= {pk / 1e9 if pk else float('nan'):.1f} GFLOP/s; measured 2048^3 f64 matmul {mm['median'] / 1e9:.1f} GFLOP/s"
    )
    print(
        f"batch B={a.batch}: {b['env_steps_per_s']['median'] / 1e3:.1f} k env-steps/s x {per_env_step:.0f} "
        f"FLOPs = {achieved / 1e9:.2f} GFLOP/s = {100 * achieved / pk if pk else float('nan'):.2f} % of the estimate, "
        f"{100 * achieved / mm['median']:.2f} % of the matmul rate"
    )
    output.write_json(json_path, R, PROG)
    return 0


if __name__ == "__main__":
    sys.exit(main())
