"""What compiling each of the project's programs costs (issue 28), and how many programs a tuning run compiles.

    python -m benchmarks.compile_time [--quick] [--short N] [--programs a,b] [--count-steps N] [--json FILE]

For each program, built with the inputs its caller gives it: the seconds of JAX's three
ahead-of-time stages (`jitted.trace(...)`, `.lower()`, `.compile()`) and the size of the program
(operations in the lowered StableHLO module and in the optimised HLO XLA compiled), on a short
horizon (--short samples) and on the default (the full task; --quick: the short one only).
Programs: one recorded rollout on S1 and on S1-hw (`simulate_jit`), the batched rollout (16 keys,
`batch._chunk`), the tuner's loss, candidate batch and Gauss-Newton Jacobian on the rigid (S1, S2)
and the hardware (the default's 10 scenarios) training sets (`objective`), identification's
residual and Jacobian on two S1-hw logs (the tasks of S1 and S2), the held-out validation (a chunk of 64 hardware draws)
and the margins' probe (S1-hw, S2-hw x 2 keys). JAX's caches are cleared before each program and
the persistent cache is not used, so each is compiled from nothing.

Then (unless --count-steps 0) `python -m tune.optimize --n-steps N` (the default run on a short
horizon, no persistent cache) in a subprocess that counts XLA compilations through
jax.monitoring's backend-compile events: how many programs, of which functions, and their seconds.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import tempfile
import time

from dcaljax import cli

from . import output
from .timing import machine

PROG = "python -m benchmarks.compile_time"
LAW = "rdcal_ag"


def hlo_ops(text: str, mlir: bool) -> int:
    """Operations in a module's text: `dialect.op` uses (StableHLO) or instruction lines (HLO)."""
    if mlir:
        return len(re.findall(r"\b(?:stablehlo|chlo|mhlo|sdy)\.\w+", text))
    return len(re.findall(r"^\s*(?:ROOT )?%?[\w.\-]+ = ", text, re.M))


def measure(jitted, args, kw) -> dict:
    """Seconds of trace, lower and compile, and the op counts, of jitted(*args, **kw) from nothing."""
    import jax

    jax.clear_caches()
    t0 = time.perf_counter()
    traced = jitted.trace(*args, **kw)
    t1 = time.perf_counter()
    lowered = traced.lower()
    t2 = time.perf_counter()
    compiled = lowered.compile()
    t3 = time.perf_counter()
    return dict(
        trace_s=t1 - t0,
        lower_s=t2 - t1,
        compile_s=t3 - t2,
        stablehlo_ops=hlo_ops(lowered.as_text(), True),
        hlo_ops=hlo_ops(compiled.as_text(), False),
    )


def _rollout(sc_name, n):
    import jax

    import dcaljax as dj
    from dcaljax.sim.simulation import checked, simulate_jit

    task = dj.pick_and_throw(dj.scenario(sc_name).a_max, n_steps=n)
    rb, g, sc, task, sub = checked(dj.T3KR(), LAW, dj.paper_gains(LAW), dj.scenario(sc_name), task, record=True)
    return simulate_jit, (rb, LAW, g, sc, jax.random.key(0), task), dict(record=True, substeps=sub)


def _chunk(scs, keys, n, per_run, reduce, task=None):
    import jax.numpy as jnp

    import dcaljax as dj
    from dcaljax.sim.plant import substeps_for
    from dcaljax.studies import batch

    rb = dj.T3KR()
    g = {k: jnp.asarray(v, float) for k, v in dj.paper_gains(LAW).items()}
    sub = substeps_for(rb, scs)
    kw = dict(per_run=per_run, n_steps=n, exact_sign=False, substeps=sub, schedule=None, reduce=reduce)
    return batch._chunk, (rb, LAW, g, scs, keys, task), kw


def _batched(n):
    import jax

    import dcaljax as dj
    from dcaljax.studies.batch import whole

    sc = dj.scenario("S1")
    task = dj.pick_and_throw(sc.a_max, n_steps=n)
    return _chunk(sc, jax.random.split(jax.random.key(0), 16), n, False, whole, task)


def _validation(n):
    import jax

    from dcaljax.tuning import families
    from dcaljax.tuning.validation import draw_metrics

    scs, key = families.validation_draws(0, 64)
    keys = jax.vmap(lambda i: jax.random.fold_in(key, i))(jax.numpy.arange(64))
    return _chunk(scs, keys, n, True, draw_metrics)


def _margins(n):
    import jax

    import dcaljax as dj
    from dcaljax.sim.scenarios import stack
    from dcaljax.tuning.validation import draw_metrics

    scs = stack([dj.scenario(s) for s in ("S1-hw", "S2-hw") for _ in range(2)])
    keys = jax.vmap(lambda i: jax.random.fold_in(jax.random.key(1000), i))(jax.numpy.arange(4))
    return _chunk(scs, keys, n, True, draw_metrics)


_OBJECTIVES = {}


def _objective(plant, n):
    """The Objective of `python -m tune.optimize --plant PLANT --n-steps n` (the tuner's own Problem)."""
    if (plant, n) not in _OBJECTIVES:
        import jax

        from tune import options as opt
        from tune.setup import problem

        argv = ["--plant", plant, "--n-steps", str(n)]
        cfg = opt.config_from_args(opt.parser().parse_args(argv), len(jax.devices()))
        _OBJECTIVES[plant, n] = problem(cfg, LAW, None).objective()
    return _OBJECTIVES[plant, n]


def _tuner(which, plant, n):
    import jax.numpy as jnp

    from dcaljax.tuning import objective as ob
    from dcaljax.tuning.parameterization import to_params

    o = _objective(plant, n)
    u = jnp.asarray(to_params(o.space, o.space.base_gains()))
    if which == "loss":
        return ob._loss_jit, (o.cfg, o.data, o.keys, u, ()), {}
    if which == "batch":
        return ob._batch_jit, (o.cfg, o.data, o.keys, jnp.stack([u] * 16)), {}
    return ob._gauss_newton, (o.cfg, o.data, o.keys, u), {}


def _identification(jac, n):
    import jax
    import jax.numpy as jnp

    import dcaljax as dj
    from dcaljax.studies import identification as idf

    sc = dj.scenario("S1-hw")  # two logs of two tasks (S1's and S2's a_max), as two readings
    scs = [sc, sc._replace(a_max=dj.scenario("S2").a_max)]
    prs = [idf.problem(dj.T3KR(), "dcal", dj.paper_gains("dcal"), s, jnp.zeros((n, 4))) for s in scs]
    names = tuple(idf.spec(sc))
    rf = idf.residual_fn(prs, names)
    x0 = jnp.asarray(idf.to_x(idf.initial(names), names))
    f = jax.jit(jax.jacfwd(rf) if jac else rf)
    return f, (x0, jnp.asarray(0, jnp.int32), [p.q_m for p in prs]), {}


PROGRAMS = {
    "rollout-S1": lambda n: _rollout("S1", n),
    "rollout-S1-hw": lambda n: _rollout("S1-hw", n),
    "batch-16": _batched,
    "loss-rigid": lambda n: _tuner("loss", "rigid", n),
    "gauss-newton-rigid": lambda n: _tuner("gn", "rigid", n),
    "loss-hw": lambda n: _tuner("loss", "hw", n),
    "batch-loss-hw": lambda n: _tuner("batch", "hw", n),
    "gauss-newton-hw": lambda n: _tuner("gn", "hw", n),
    "identify-residual": lambda n: _identification(False, n),
    "identify-jacobian": lambda n: _identification(True, n),
    "validation-64": _validation,
    "margins-probe": _margins,
}

_CHILD = """
import collections, json, sys
import jax.monitoring as m
out, argv = sys.argv[1], sys.argv[2:]
seen = collections.defaultdict(list)
def on(event, secs, **kw):
    if event == "/jax/core/compile/backend_compile_duration":
        seen[kw.get("fun_name", "?")].append(secs)
m.register_event_duration_secs_listener(on)
from tune.optimize import main
rc = main(argv)
json.dump({"rc": rc, "programs": {k: v for k, v in seen.items()}}, open(out, "w"))
"""


def count_programs(n_steps: int) -> dict:
    """The XLA compilations of `python -m tune.optimize --n-steps n_steps` (no persistent cache)."""
    with tempfile.TemporaryDirectory() as d:
        res = os.path.join(d, "count.json")
        env = dict(os.environ, DCALJAX_CACHE_DIR="off")
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        argv = ["--n-steps", str(n_steps), "--out", os.path.join(d, "run"), "--no-plots"]
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-c", _CHILD, res, *argv], env=env, check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        with open(res) as f:
            r = json.load(f)
    progs = r["programs"]
    total = sum(len(v) for v in progs.values())
    secs = sum(sum(v) for v in progs.values())
    big = sorted(((sum(v), k, len(v)) for k, v in progs.items()), reverse=True)
    return dict(argv=argv, wall_s=wall, programs=total, compile_s=secs, by_function=big)


def _row(name, horizon, r) -> str:
    return (
        f"| {name} | {horizon} | {r['trace_s']:.2f} | {r['lower_s']:.2f} | {r['compile_s']:.2f} "
        f"| {r['stablehlo_ops']:,} | {r['hlo_ops']:,} |"
    )


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--quick", action="store_true", help="the short horizon only, and a short counted run")
    p.add_argument("--short", type=cli.positive_int, default=800, metavar="N", help="short horizon (samples)")
    p.add_argument("--programs", default=None, help=f"comma list of: {', '.join(PROGRAMS)} (default all)")
    p.add_argument("--count-steps", type=cli.non_negative_int, default=200, metavar="N", help="0: no counted run")
    a = p.parse_args(argv)
    names = list(PROGRAMS) if a.programs is None else a.programs.split(",")
    bad = [n for n in names if n not in PROGRAMS]
    if bad:
        raise cli.UsageError(f"--programs: unknown {', '.join(bad)}; choose from {', '.join(PROGRAMS)}")
    json_path = output.check_json(a, PROG)
    os.environ.pop("JAX_COMPILATION_CACHE_DIR", None)
    os.environ["DCALJAX_CACHE_DIR"] = "off"  # compiled here, never loaded from the persistent cache
    cli.use_devices()  # the programs' devices and float64, as the tuner runs
    import jax

    jax.config.update("jax_enable_compilation_cache", False)
    import dcaljax as dj

    horizons = [a.short] + ([] if a.quick else [dj.model.trajectory.default_horizon()])
    R = {"machine": machine(), "args": vars(a), "load": os.getloadavg(), "programs": {}}
    print("machine:", json.dumps(R["machine"]), "load:", R["load"])
    print("| program | horizon | trace s | lower s | compile s | StableHLO ops | HLO ops |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for name in names:
        for n in horizons:
            fn, args, kw = PROGRAMS[name](n)
            r = R["programs"][f"{name}@{n}"] = measure(fn, args, kw)
            print(_row(name, n, r), flush=True)
    if a.count_steps:
        R["count"] = c = count_programs(a.count_steps)
        print(
            f"`python -m tune.optimize {' '.join(c['argv'][:2])}`: {c['programs']} compilations, {c['compile_s']:.1f} s"
        )
        print(
            f"of {c['wall_s']:.1f} s wall; the costliest: "
            + "; ".join(f"{k} {s:.1f} s x{m}" for s, k, m in c["by_function"][:8])
        )
    output.write_json(json_path, R, PROG)
    return 0


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
