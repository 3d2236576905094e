"""The two-level time loop: rollout rate against the chunk size, and checkpointing per chunk.

    python -m benchmarks.chunk_sweep [--steps 11586] [--chunks 0,4,8,16,32,64] [--repeats 5]
                                     [--grad-steps 2000] [--no-grad] [--json FILE]

1. One S1 DCAL rollout (record=False) with `simulation.chunked_scan` at each chunk size
   (0: one lax.scan over all steps, no chunking); everything else as in `simulate`.
2. Reverse-mode gradient of the S1 RMSE_Tc of RDCAL-AG w.r.t. its 8 default-tuned log-gains
   on --grad-steps steps, each as a multiple of the forward pass: `checkpoint=True`
   (jax.checkpoint per step, the default) with the chunked loop and with one scan, and
   jax.checkpoint around each 16-step inner scan instead of each step.
The chunk size is swapped by replacing `simulation.chunked_scan` in this process (compiled
functions are cleared in between); the library is not changed.
"""

from __future__ import annotations

import json
import sys
from functools import partial

import jax
import jax.numpy as jnp

import dcaljax as dj
from dcaljax import cli
from dcaljax.sim import simulation

from . import output
from .timing import machine, rate, s1_task, stats, timed

PROG = "python -m benchmarks.chunk_sweep"


_ORIGINAL = simulation.chunked_scan


def _one_scan(body, carry, xs, n, unroll=1, chunk=None):
    return jax.lax.scan(body, carry, xs, unroll=unroll)


def _checkpointed_chunks(body, carry, xs, n, unroll=1, chunk=simulation.CHUNK):
    """`chunked_scan` with jax.checkpoint around each inner scan (not around each step)."""
    return _ORIGINAL(body, carry, xs, n, unroll, chunk, wrap=jax.checkpoint)


def _use(loop):
    simulation.chunked_scan = loop
    jax.clear_caches()


def rollout_rate(chunk, n_steps, repeats):
    _use(_one_scan if chunk == 0 else partial(_ORIGINAL, chunk=chunk))
    robot, sc, task = s1_task(n_steps=n_steps)
    f = jax.jit(lambda g, k: dj.simulate(robot, "dcal", g, sc, k, task, record=False).summary.se_cart)
    ts = timed(f, dj.paper_gains("dcal"), jax.random.key(0), repeats=repeats)
    return {"chunk": chunk, "run_s": stats(ts), "steps_per_s": rate(n_steps, ts)}


GRAD_MODES = {"per step": _ORIGINAL, "per step, one scan": _one_scan, "per chunk": _checkpointed_chunks}


def gradient_cost(mode, n_steps, repeats):
    """Reverse-mode gradient time / forward time for a GRAD_MODES loop."""
    per_chunk = mode == "per chunk"
    _use(GRAD_MODES[mode])
    robot, sc, task = s1_task(n_steps=n_steps)
    law = "rdcal_ag"
    g0 = dj.paper_gains(law)
    names = tuple(k for k in g0 if k != "eps")

    def loss(u):
        g = {**g0, **{k: g0[k] * jnp.exp(u[i]) for i, k in enumerate(names)}}
        out = dj.simulate(robot, law, g, sc, jax.random.key(0), task, record=False, checkpoint=not per_chunk)
        return dj.rmse_cartesian(out)

    u = jnp.zeros(len(names))
    fwd = timed(jax.jit(loss), u, repeats=repeats)
    grd = timed(jax.jit(jax.grad(loss)), u, repeats=repeats)
    return {
        "checkpoint": mode,
        "forward_s": stats(fwd),
        "grad_s": stats(grd),
        "ratio": stats(grd)["median"] / stats(fwd)["median"],
    }


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--steps", type=cli.positive_int, default=dj.model.trajectory.default_horizon())
    p.add_argument("--chunks", default="0,4,8,16,32,64")
    p.add_argument("--repeats", type=cli.positive_int, default=5)
    p.add_argument("--grad-steps", type=cli.positive_int, default=2000)
    p.add_argument("--no-grad", action="store_true")
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    try:
        chunks = [int(c) for c in a.chunks.split(",")]
    except ValueError:
        p.error(f"--chunks must be comma-separated integers, got {a.chunks!r}")
    if any(c < 0 for c in chunks) or a.steps < 1 or a.repeats < 1 or a.grad_steps < 1:
        p.error("--chunks must be >= 0, --steps, --repeats and --grad-steps >= 1")
    R = {"machine": machine(), "args": vars(a), "chunks": [], "gradient": []}
    print("machine:", json.dumps(R["machine"]))
    try:
        for c in chunks:
            r = rollout_rate(c, a.steps, a.repeats)
            R["chunks"].append(r)
            s = r["steps_per_s"]
            print(
                f"chunk {c if c else 'none (one scan)'}: {s['median'] / 1e3:.0f} k steps/s "
                f"(range {s['min'] / 1e3:.0f}-{s['max'] / 1e3:.0f} k)",
                flush=True,
            )
        if not a.no_grad:
            for mode in GRAD_MODES:
                r = gradient_cost(mode, a.grad_steps, a.repeats)
                R["gradient"].append(r)
                print(
                    f"reverse gradient, checkpoint {r['checkpoint']}: {r['grad_s']['median']:.3f} s, forward "
                    f"{r['forward_s']['median']:.4f} s: {r['ratio']:.1f}x",
                    flush=True,
                )
    finally:
        _use(_ORIGINAL)
    output.write_json(json_path, R, PROG)
    return 0


if __name__ == "__main__":
    sys.exit(main())
