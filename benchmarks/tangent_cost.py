"""Where a tuning gradient's time goes: cost of forward-mode tangents against the forward pass.

    python -m benchmarks.tangent_cost [--devices N] [--reps 3]

The tuner's S1+S2 loss (RDCAL-AG, full task, record=False) as a forward pass, one jvp, and
jacfwd over the first k log-gains (k = 1, 2, 4, 8; 32 per-joint), plus the Levenberg-Marquardt
model (`Objective.gauss_newton`: jacfwd through recorded rollouts) and a 16-candidate batch.
Each median of --reps calls after compilation, as a multiple of the (8-gain) forward pass, in one process.
"""

from __future__ import annotations

import os
import sys
import time

import numpy as np

from dcaljax import cli

from . import output

PROG = "python -m benchmarks.tangent_cost"


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__, json=False)
    p.add_argument(
        "--devices",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="host devices the scenarios are sharded over (default: one per core)",
    )
    p.add_argument("--reps", type=cli.positive_int, default=3)
    a = p.parse_args(argv)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    try:
        nd = cli.use_devices(a.devices, a.devices is not None)  # before any JAX computation
    except cli.UsageError as e:
        p.error(str(e))
    import jax
    import jax.numpy as jnp

    from dcaljax.tuning import Objective, make_space, to_params
    from tune import optimize as opt

    from . import timing

    D = opt.DEFAULTS

    def timed(f, *x):
        """(median seconds of a.reps calls, seconds of the first call: compilation included)."""
        t = time.perf_counter()
        jax.block_until_ready(f(*x))
        c = time.perf_counter() - t
        return float(np.median(timing.timed(f, *x, repeats=a.reps))), c

    rows = []
    for pj in (False, True):
        space = make_space("rdcal_ag", tune=opt.default_tuned("rdcal_ag"), per_joint=pj)
        obj = Objective(space, ["S1", "S2"], w_tau=D["w_tau"], w_tv=D["w_tv"], tau_margin=D["tau_margin"])
        u = jnp.asarray(to_params(space, space.base_gains()))
        f = lambda v: obj.loss(v)[0]
        if not pj:  # the unit: one forward pass of the 8-gain loss (the 32-gain one is the same rollouts)
            base, c0 = timed(jax.jit(f), u)
            rows.append(("forward pass (loss)", base, c0))
            e = jnp.zeros_like(u).at[0].set(1.0)
            rows.append(("jvp, 1 tangent", *timed(jax.jit(lambda v: jax.jvp(f, (v,), (e,))), u)))
            for k in (1, 2, 4, 8):
                g = jax.jit(lambda w, k=k: jax.jacfwd(lambda x: f(jnp.concatenate([x, w[k:]])))(w[:k]))
                rows.append((f"jacfwd, {k} tangents", *timed(g, u)))
            rows.append(("gauss_newton (8, recorded)", *timed(obj.gauss_newton, u)))
            rows.append(("batch_loss, 16 candidates", *timed(obj.batch_loss, jnp.tile(u, (16, 1)))))
        else:
            rows.append(("jacfwd, 32 tangents (per joint)", *timed(obj.value_and_grad("forward"), u)))
            rows.append(("gauss_newton (32, recorded)", *timed(obj.gauss_newton, u)))
    print(
        f"`python -m benchmarks.tangent_cost --devices {nd}` ({len(jax.devices())} device(s), "
        f"load {os.getloadavg()[0]:.1f}):\n"
    )
    print("| computation | time (s) | × forward pass | compile (s) |\n|---|---:|---:|---:|")
    for n, t, c in rows:
        print(f"| {n} | {t:.3f} | {t / base:.1f} | {c:.1f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
