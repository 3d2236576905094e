"""Cost of the tuning gradient: value_and_grad of the S1+S2 loss (dcaljax/tuning/objective.py) vs one forward pass.

    python -m benchmarks.gradients [--controller rdcal_ag] [--n-steps N] [--repeats 5] [--json FILE]

Compile time is the first call minus the median run. Variants, each in a fresh subprocess so that its peak resident memory (resource.getrusage
ru_maxrss) is its own: "loss" (the jitted forward loss alone), "reverse" (jax.value_and_grad
through the scan, no checkpointing), "reverse_ckpt" (simulate(checkpoint=True): the scan body
is rematerialised, only the carry is stored per step) and "forward" (jax.jacfwd, one tangent
per log-gain). Each gradient variant also times the forward loss in its process, after its
memory peak was read, and reports the time ratio gradient / forward. Targets: gradient <= 4x
the forward time, peak memory < 2 GB. Exit code 1 when the best reverse variant misses one.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import dcaljax as dj
from dcaljax import cli

from . import output

PROG = "python -m benchmarks.gradients"


VARIANTS = ("loss", "reverse", "reverse_ckpt", "forward")
TARGET_RATIO = 4.0
TARGET_RSS_GB = 2.0


def _rss_gb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # ru_maxrss is KiB on Linux


def run_variant(variant, controller, n_steps, repeats):
    import jax
    import numpy as np

    from dcaljax.tuning.objective import Objective
    from dcaljax.tuning.parameterization import make_space, to_params

    space = make_space(controller)
    obj = Objective(space, ("S1", "S2"), n_steps=n_steps)
    u = jax.numpy.asarray(to_params(space, space.base_gains()))  # Table 2
    rss0 = _rss_gb()

    def bench(fn):  # compile time: first call minus a run (the Objective's methods are jitted inside)
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn(u))
        t_first = time.perf_counter() - t0
        ts = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(u))
            ts.append(time.perf_counter() - t0)
        return out, t_first - float(np.median(ts)), ts

    res = {
        "variant": variant,
        "controller": controller,
        "n_steps": obj.n_steps,
        "scenarios": list(obj.names),
        "n_gains": space.size,
        "rss_before_gb": rss0,
    }
    if variant != "loss":
        fn = {
            "reverse": obj.value_and_grad("reverse", checkpoint=False),
            "reverse_ckpt": obj.value_and_grad("reverse", checkpoint=True),
            "forward": obj.value_and_grad("forward"),
        }[variant]
        (loss, grad, _), tc, ts = bench(fn)
        res.update(compile_s=tc, run_s=ts, loss=float(loss), grad=np.asarray(grad).tolist(), peak_rss_gb=_rss_gb())
    (loss_f, _), tcf, tsf = bench(obj.loss)
    res.update(forward_compile_s=tcf, forward_run_s=tsf, forward_loss=float(loss_f))
    if variant == "loss":
        res["peak_rss_gb"] = _rss_gb()
    else:
        res["ratio"] = float(np.median(ts) / np.median(tsf))
    return res


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--controller", default="rdcal_ag", choices=dj.sim.controllers.NAMES)
    p.add_argument("--n-steps", type=cli.positive_int, default=None, help="truncate the tasks (default: full horizon)")
    p.add_argument("--repeats", type=cli.positive_int, default=5)
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--child", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    variants = a.variants.split(",")
    if any(v not in VARIANTS for v in variants):
        p.error(f"--variants must be among {', '.join(VARIANTS)}")
    if a.repeats < 1 or (a.n_steps is not None and a.n_steps < 1):
        p.error("--repeats and --n-steps must be >= 1")
    if a.child:
        print(json.dumps(run_variant(a.child, a.controller, a.n_steps, a.repeats)))
        return 0

    from .timing import machine

    info = machine()
    print("machine:", json.dumps(info))
    out = {"machine": info, "args": vars(a), "variants": {}}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for v in variants:
        cmd = [
            sys.executable,
            "-m",
            "benchmarks.gradients",
            "--child",
            v,
            "--controller",
            a.controller,
            "--repeats",
            str(a.repeats),
        ] + ([] if a.n_steps is None else ["--n-steps", str(a.n_steps)])
        r = subprocess.run(cmd, cwd=root, capture_output=True, text=True)
        if r.returncode:
            print(f"{v}: failed (exit {r.returncode})\n{r.stderr[-3000:]}")
            out["variants"][v] = {"failed": r.stderr[-3000:]}
            continue
        res = json.loads(r.stdout.strip().splitlines()[-1])
        out["variants"][v] = res
        med = lambda ts: sorted(ts)[len(ts) // 2]
        f = f"forward loss {med(res['forward_run_s']):.3f} s (compile {res['forward_compile_s']:.1f} s)"
        if v == "loss":
            print(f"{v:13s} {f}; peak RSS {res['peak_rss_gb']:.2f} GB")
        else:
            print(
                f"{v:13s} grad {med(res['run_s']):.3f} s (range {min(res['run_s']):.3f}-{max(res['run_s']):.3f}, "
                f"compile {res['compile_s']:.1f} s) = {res['ratio']:.2f}x {f}; peak RSS {res['peak_rss_gb']:.2f} GB"
            )
    g = {k: v for k, v in out["variants"].items() if "ratio" in v}
    if "reverse" in g and "reverse_ckpt" in g:
        d = max(abs(x - y) for x, y in zip(g["reverse"]["grad"], g["reverse_ckpt"]["grad"]))
        print(f"max |grad(reverse) - grad(reverse_ckpt)| = {d:.3e}")
    if "reverse_ckpt" in g and "forward" in g:
        import numpy as np

        gr, gf = np.array(g["reverse_ckpt"]["grad"]), np.array(g["forward"]["grad"])
        print(f"max |grad(reverse) - grad(forward)| / max |grad| = {np.max(np.abs(gr - gf)) / np.max(np.abs(gf)):.3e}")
    ok = True
    rev = [v for k, v in g.items() if k.startswith("reverse")]
    for v in g.values():
        good = v["ratio"] <= TARGET_RATIO and v["peak_rss_gb"] < TARGET_RSS_GB
        print(
            f"{'PASS' if good else 'MISS'}  {v['variant']}: {v['ratio']:.2f}x forward (target <= {TARGET_RATIO}), "
            f"peak {v['peak_rss_gb']:.2f} GB (target < {TARGET_RSS_GB})"
        )
    if rev:
        ok = any(v["ratio"] <= TARGET_RATIO and v["peak_rss_gb"] < TARGET_RSS_GB for v in rev)
    output.write_json(json_path, out, PROG)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
