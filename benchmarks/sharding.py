"""Throughput over 1, 2 and 4 host devices: batched rollouts and a 1,000-run Monte Carlo study.

    python -m benchmarks.sharding [--devices 1,2,4] [--batch 256] [--mc 1000] [--chunk 256] [--repeats 3]
                                  [--json FILE]

Each device count runs in its own process (the count is fixed when JAX starts). In each:
`dj.simulate_batch` of --batch full-task S1 RDCAL-AG rollouts (Table 2 gains, one noise key
per run), timed after compilation (median of --repeats); then `dj.monte_carlo` of --mc runs of
RDCAL-AG on the default sampled scenarios (each its own a_max, so its own task), in chunks of
--chunk, timed after compilation. The numbers of every run are compared with the first device
count's (max relative difference). With --streamed, one chunk of the Monte Carlo is also run with
the task sampled before the loop (the previous implementation) against the in-loop plan, in one
process, interleaved.
"""

from __future__ import annotations

import json
import subprocess
import sys

from dcaljax import cli
from dcaljax.checks import max_cpu_devices

from . import output

PROG = "python -m benchmarks.sharding"


CHILD = r"""
import json, sys, time
import jax
jax.config.update("jax_enable_x64", True)  # the programs' precision
import dcaljax as dj
nd, B, n_mc, chunk, repeats, streamed = (int(v) for v in sys.argv[1:7])
dj.use_cpu_devices(nd)
import jax, jax.numpy as jnp, numpy as np
from benchmarks.timing import compile_time, rate, stats, timed
from dcaljax.studies import montecarlo as mc
from dcaljax.model.trajectory import default_horizon, pick_and_throw, task_plan
r, g, N = dj.T3KR(), dj.paper_gains("rdcal_ag"), default_horizon()
keys = jax.random.split(jax.random.key(0), B)
t0 = time.perf_counter(); first = dj.simulate_batch(r, "rdcal_ag", g, dj.scenario("S1"), keys)
jax.block_until_ready(first); tc = time.perf_counter() - t0
ts = timed(lambda: dj.simulate_batch(r, "rdcal_ag", g, dj.scenario("S1"), keys), repeats=repeats)
out = dict(devices=len(jax.devices()), batch=dict(B=B, compile_and_first_s=tc, run_s=stats(ts),
           env_steps_per_s=rate(B * N, ts), rmse=np.asarray(dj.rmse_cartesian(first)).tolist()))
sc = mc.sample_scenarios(jax.random.key(1), n_mc)
res = mc.monte_carlo(["rdcal_ag"], None, sc, jax.random.key(2), chunk)
t = res.timing["rdcal_ag"]
out["mc"] = dict(n=n_mc, chunk=res.chunk, compile_s=t["compile_s"], run_s=t["run_s"], runs_per_s=t["runs_per_s"],
                 env_steps_per_s=n_mc * N / t["run_s"], rmse=res.runs["rdcal_ag"]["rmse_cartesian"].tolist(),
                 peak=res.runs["rdcal_ag"]["peak_torque"].ravel().tolist())
if streamed:
    from dcaljax.sim.simulation import simulate
    c = res.chunk
    sub = jax.tree_util.tree_map(lambda a: dj.shard_batch(jnp.asarray(a[:c]), c), sc)
    gj = {k: jnp.asarray(v, float) for k, v in g.items()}
    def mk(build):
        f = jax.jit(lambda s: jax.vmap(lambda x, i: simulate(r, "rdcal_ag", gj, x, jax.random.fold_in(jax.random.key(2), i),
                    build(x.a_max), record=False).summary.se_cart)(s, jnp.arange(c)))
        return compile_time(f, sub)[0]
    fs = dict(streamed=mk(lambda a: pick_and_throw(a, r, n_steps=N)), planned=mk(lambda a: task_plan(a, r, n_steps=N)))
    tt = {k: [] for k in fs}
    for _ in range(repeats):
        for k, f in fs.items():
            tt[k] += timed(f, sub, repeats=1)
    out["chunk_streamed_vs_planned"] = {k: stats(v) for k, v in tt.items()}
print("RESULT " + json.dumps(out))
"""


def _reldiff(a, b):
    import numpy as np

    a, b = np.asarray(a, float), np.asarray(b, float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), 1e-300)))


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--devices", default="1,2,4")
    p.add_argument("--batch", type=cli.positive_int, default=256)
    p.add_argument("--mc", type=cli.positive_int, default=1000)
    p.add_argument("--chunk", type=cli.positive_int, default=256)
    p.add_argument("--repeats", type=cli.positive_int, default=3)
    p.add_argument("--streamed", action="store_true", help="also time one Monte Carlo chunk streamed vs planned")
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    counts = output.comma_ints(a.devices, "--devices", maximum=max_cpu_devices())  # what this machine can run
    from benchmarks.timing import fmt_rate, machine

    R = dict(machine=machine(), args=vars(a), runs=[])
    for nd in counts:
        r = subprocess.run(
            [
                sys.executable,
                "-c",
                CHILD,
                str(nd),
                str(a.batch),
                str(a.mc),
                str(a.chunk),
                str(a.repeats),
                str(int(a.streamed)),
            ],
            capture_output=True,
            text=True,
        )
        if r.returncode != 0:
            print(f"{nd} device(s) failed (exit {r.returncode}):\n{r.stderr[-3000:]}", file=sys.stderr)
            return 1
        o = json.loads(next(line for line in r.stdout.splitlines() if line.startswith("RESULT "))[7:])
        R["runs"].append(o)
        b, m = o["batch"], o["mc"]
        print(
            f"{nd} device(s): batch B={b['B']} {fmt_rate(b['env_steps_per_s'], ' env-steps/s')}; "
            f"Monte Carlo {m['n']} runs (chunk {m['chunk']}) {m['run_s']:.1f} s after {m['compile_s']:.1f} s "
            f"compilation, {m['runs_per_s']:.1f} runs/s, {m['env_steps_per_s'] / 1e6:.2f} M env-steps/s",
            flush=True,
        )
        if "chunk_streamed_vs_planned" in o:
            c = o["chunk_streamed_vs_planned"]
            print(
                f"  one chunk: streamed task {c['streamed']['median']:.2f} s, planned {c['planned']['median']:.2f} s "
                f"({c['planned']['median'] / c['streamed']['median']:.2f}x)"
            )
        ref = R["runs"][0]
        if o is not ref:
            d = dict(
                batch_rmse=_reldiff(b["rmse"], ref["batch"]["rmse"]),
                mc_rmse=_reldiff(m["rmse"], ref["mc"]["rmse"]),
                mc_peak=_reldiff(m["peak"], ref["mc"]["peak"]),
            )
            o["max_rel_diff_vs_first"] = d
            print(
                "  max relative difference to {} device(s): ".format(ref["devices"])
                + ", ".join(f"{k} {v:.1e}" for k, v in d.items())
            )
    print("load average at the end:", [round(v, 2) for v in __import__("os").getloadavg()])
    for o in R["runs"]:
        for k in ("batch", "mc"):
            o[k].pop("rmse", None), o[k].pop("peak", None)
    output.write_json(json_path, R, PROG)
    return 0


if __name__ == "__main__":
    sys.exit(main())
