"""Where the time of one simulator step goes (the "Where the time goes" figures of RESULTS.md).

    python -m benchmarks.profile_step [--law dcal] [--steps 11586] [--repeats 5] [--json FILE]

1. Kernels per step: the operations of the compiled inner loop body (record=False rollout),
   by HLO opcode; each fusion is one kernel launched by XLA's CPU runtime.
2. The plant alone: a scan of `plant.rk4` on the Cartesian plant (4 evaluations of the
   platform acceleration per step, constant torque), per step.
3. The per-rollout precomputation (regressor W_u on every sample, noise samples, feedforward)
   against the whole rollout.
Each time is the median of --repeats runs of the compiled executable.
"""

from __future__ import annotations

import collections
import json
import re
import sys

import jax
import jax.numpy as jnp

import dcaljax as dj
from dcaljax import cli
from dcaljax.model.dynamics import cartesian_regressor
from dcaljax.sim.plant import rk4 as _rk4
from dcaljax.sim.simulation import CHUNK

from . import output
from .timing import machine, s1_task, stats, timed

PROG = "python -m benchmarks.profile_step"


def _rollout_fn(law):
    return jax.jit(lambda rb, g, sc, k, t: dj.simulate(rb, law, g, sc, k, t, record=False).summary)


def kernels_per_step(law, n_steps):
    """Opcode counts of the compiled inner loop body (the loop whose trip count is CHUNK)."""
    robot, sc, task = s1_task(n_steps=n_steps)
    txt = _rollout_fn(law).lower(robot, dj.paper_gains(law), sc, jax.random.key(0), task).compile().as_text()
    m = re.search(r"body=(%[\w.\-]+)[^\n]*\"known_trip_count\":\{\"n\":\"" + str(CHUNK) + r"\"\}", txt)
    if m is None:
        raise RuntimeError(f"no loop of trip count {CHUNK} in the compiled rollout")
    body = re.search(r"^" + re.escape(m.group(1)) + r" .*?\{\n(.*?)^\}", txt, re.M | re.S).group(1)
    ops = collections.Counter()
    for line in body.splitlines():
        if "=" in line:
            op = re.search(r"\s([a-z][\w-]*)\(", line.split("=", 1)[1])
            if op:
                ops[op.group(1)] += 1
    return dict(ops.most_common())


def plant_time(n_steps, repeats):
    """Seconds per step of RK4 on the Cartesian plant alone (zero-order-hold torque)."""
    robot, sc, task = s1_task(n_steps=n_steps)
    m = float(robot.m_ip0)

    @jax.jit
    def run(X0, Xd0, tau):
        f = lambda X, Xd: dj.cartesian_forward_dynamics(robot, X, Xd, tau, m)
        (X, Xd), _ = jax.lax.scan(lambda c, _: (_rk4(f, *c, task.dt), None), (X0, Xd0), None, length=n_steps)
        return X, Xd

    tau = dj.inverse_dynamics(robot, task.q[0], jnp.zeros(4), jnp.zeros(4), m)  # holds the start pose
    run(task.X[0], task.Xd[0], tau)
    return stats([t / n_steps for t in timed(run, task.X[0], task.Xd[0], tau, repeats=repeats)])


def precompute_time(n_steps, repeats):
    """Seconds of the per-rollout precomputation (regressor on every sample, noise, feedforward)."""
    robot, sc, task = s1_task(n_steps=n_steps)

    @jax.jit
    def pre(task, key):
        W = jax.vmap(lambda x, xdd: cartesian_regressor(robot, x, xdd))(task.X, task.Xdd)
        ff = robot.I_arm * task.qdd + robot.g * robot.m_req * jnp.cos(task.q)
        return W, ff, sc.noise_std * jax.random.normal(key, (n_steps, 4))

    pre(task, jax.random.key(0))
    return stats(timed(pre, task, jax.random.key(0), repeats=repeats))


def rollout_time(law, n_steps, repeats):
    robot, sc, task = s1_task(n_steps=n_steps)
    args = (robot, dj.paper_gains(law), sc, jax.random.key(0), task)
    exe = _rollout_fn(law).lower(*args).compile()
    return stats(timed(exe, *args, repeats=repeats))


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--law", default="dcal")
    p.add_argument("--steps", type=cli.positive_int, default=dj.model.trajectory.default_horizon())
    p.add_argument("--repeats", type=cli.positive_int, default=5)
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    if a.steps < CHUNK or a.repeats < 1:
        p.error(f"--steps must be >= {CHUNK} and --repeats >= 1")
    R = {"machine": machine(), "args": vars(a)}
    print("machine:", json.dumps(R["machine"]))
    R["kernels"] = k = kernels_per_step(a.law, a.steps)
    print(f"inner loop body: {k.get('fusion', 0)} fusions (kernels) per step; all ops: {k}")
    R["rollout_s"] = ro = rollout_time(a.law, a.steps, a.repeats)
    print(
        f"rollout ({a.law}, record=False, {a.steps} steps): {ro['median'] * 1e3:.1f} ms = "
        f"{ro['median'] / a.steps * 1e6:.2f} us per step"
    )
    R["plant_s_per_step"] = pl = plant_time(a.steps, a.repeats)
    print(
        f"RK4 on the plant alone: {pl['median'] * 1e6:.2f} us per step (range {pl['min'] * 1e6:.2f}-"
        f"{pl['max'] * 1e6:.2f})"
    )
    R["precompute_s"] = pc = precompute_time(a.steps, a.repeats)
    print(f"precomputation: {pc['median'] * 1e3:.2f} ms of the rollout's {ro['median'] * 1e3:.1f} ms")
    output.write_json(json_path, R, PROG)
    return 0


if __name__ == "__main__":
    sys.exit(main())
