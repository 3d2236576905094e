"""How far the simulator is from the CPU's arithmetic limit.

    python -m benchmarks.compute_limit [--batch 256] [--steps 2000] [--repeats 5] [--json FILE]

FLOPs and transcendentals per env-step from XLA's cost model
(jax.jit(...).lower(...).compile().cost_analysis() of a record=False rollout, whole program
divided by the number of steps: it includes the per-step precomputation outside the loop), the
peak FLOP/s of the machine (1) estimated from /proc/cpuinfo as cores x clock x SIMD f64 lanes x
2 (FMA) x 2 FMA units, (2) measured as the rate of a 2048 x 2048 f64 matmul, and the fraction of
each that a vmapped batch of rollouts reaches.
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import jax
import jax.numpy as jnp

import dcaljax as dj

from ._timing import machine, rate, s1_task, timed


def cost_per_step(n_steps, law="dcal"):
    robot, sc, task = s1_task(n_steps=n_steps)
    f = jax.jit(lambda rb, g, sc, k, t: dj.simulate(rb, law, g, sc, k, t, record=False).summary)
    ca = f.lower(robot, dj.paper_gains(law), sc, jax.random.key(0), task).compile().cost_analysis()
    ca = ca[0] if isinstance(ca, (list, tuple)) else ca
    return {k: float(ca.get(k, float("nan"))) / n_steps for k in ("flops", "transcendentals", "bytes accessed")}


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
    return {"cores": cores, "mhz": mhz, "f64_lanes": lanes, "flops_per_fma": fma, "fma_units_assumed": 2,
            "peak_f64_flops": peak}


def matmul_rate(n=2048, repeats=5):
    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float64)
    f = jax.jit(lambda x: x @ x)
    ts = timed(f, a, repeats=repeats)
    return rate(2 * n**3, ts)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=int, default=256)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--json", default=None)
    a = p.parse_args(argv)
    if a.batch < 1 or a.steps < 1 or a.repeats < 1:
        p.error("--batch, --steps and --repeats must be >= 1")
    from .throughput import measure_batch
    R = {"machine": machine(), "args": vars(a)}
    print("machine:", json.dumps(R["machine"]))
    R["per_step"] = cost_per_step(dj.trajectory.default_horizon())
    print("per env-step (XLA cost model, full S1 task): %.0f FLOPs, %.1f transcendentals, %.0f bytes"
          % (R["per_step"]["flops"], R["per_step"]["transcendentals"], R["per_step"]["bytes accessed"]))
    R["peak_estimate"] = est = cpu_peak_estimate()
    R["matmul"] = mm = matmul_rate(repeats=a.repeats)
    b = measure_batch("dcal", a.batch, a.steps, a.repeats)
    R["batch"] = b
    achieved = b["env_steps_per_s"]["median"] * R["per_step"]["flops"]
    R["achieved_flops"] = achieved
    pk = est["peak_f64_flops"]
    print(f"peak estimate: {est['cores']} cores x {est['mhz']} MHz x {est['f64_lanes']} f64 lanes x 2 (FMA) x 2 units "
          f"= {pk / 1e9 if pk else float('nan'):.1f} GFLOP/s; measured 2048^3 f64 matmul {mm['median'] / 1e9:.1f} GFLOP/s")
    print(f"batch B={a.batch}: {b['env_steps_per_s']['median'] / 1e3:.1f} k env-steps/s x {R['per_step']['flops']:.0f} "
          f"FLOPs = {achieved / 1e9:.2f} GFLOP/s = {100 * achieved / pk if pk else float('nan'):.2f} % of the estimate, "
          f"{100 * achieved / mm['median']:.2f} % of the matmul rate")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(R, f, indent=1, default=float)
    return 0


if __name__ == "__main__":
    sys.exit(main())
