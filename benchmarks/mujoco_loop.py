"""The closed loop on the MuJoCo robot, timed (docs/MODEL.md, *The closed loop on it*): one
whole-task rollout on one thread (the law's own step, one compiled call per period) beside
dcaljax's own `simulate` of the same run, and a batch of held-out hardware draws stepped together
(`run_batch(mujoco=...)`, a thread per core) — the cost of the tuner's `--validate-mujoco` — with
its seconds per draw and the extrapolation to 256 draws. RDCAL-AG with Table 2 and K x 0.1, the
`full` mass model, S1-hw; each timing after a first, compiling call.

    python -m benchmarks.mujoco_loop [--draws N] [--n-steps N] [--json FILE [--overwrite]]
"""

from __future__ import annotations

import os
import sys
import time

from benchmarks import output

PROG = "python -m benchmarks.mujoco_loop"


def _timed(fn):
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def one_rollout(robot, g, sc, n_steps) -> dict:
    """Seconds of one rollout on MuJoCo (threads=1) and on dcaljax, each after a compiling call."""
    import jax

    import dcaljax as dj
    from dcaljax.mujoco.loop import simulate_mujoco

    key = jax.random.key(0)
    task = dj.pick_and_throw(sc.a_max, dj.T3KR(), n_steps=n_steps)
    mj = lambda: simulate_mujoco(robot, "rdcal_ag", g, sc, key, masses="full", n_steps=n_steps, record=False)
    ours = lambda: jax.block_until_ready(dj.simulate(robot, "rdcal_ag", g, sc, key, task, record=False))
    first = {"mujoco": _timed(mj), "dcaljax": _timed(ours)}
    warm = {"mujoco": _timed(mj), "dcaljax": _timed(ours)}
    return dict(first_s=first, warm_s=warm, us_per_period=1e6 * warm["mujoco"] / n_steps)


def batch(robot, g, draws, n_steps) -> dict:
    """Seconds of `draws` held-out hardware draws on the MuJoCo robot (the validation's path)."""
    from dcaljax.tuning import families
    from dcaljax.tuning.validation import held_out

    scs, key = families.validation_draws(0, draws)
    run = lambda: held_out(robot, "rdcal_ag", g, scs, key, n_steps=n_steps, mujoco="full")
    t = _timed(run)
    return dict(draws=draws, seconds=t, s_per_draw=t / draws, est_256_s=256 * t / draws)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--draws", type=int, default=64, metavar="N", help="held-out draws of the batch (default 64)")
    p.add_argument("--n-steps", type=int, default=None, metavar="N", help="task horizon (default: the whole task)")
    a = p.parse_args(argv)
    from dcaljax import cli

    if a.draws < 1 or (a.n_steps is not None and a.n_steps < 2):
        raise cli.UsageError("--draws must be >= 1 and --n-steps >= 2")
    json_path = output.check_json(a, PROG)
    cli.use_float64()
    import dcaljax as dj
    from dcaljax.model.trajectory import default_horizon

    robot, n = dj.T3KR(), a.n_steps or default_horizon()
    g = dj.paper_gains("rdcal_ag")
    g = {**g, "K": 0.1 * g["K"]}
    R = dict(n_steps=n, cores=os.cpu_count(), load=os.getloadavg()[0])
    R["one"] = one_rollout(robot, g, dj.scenario("S1-hw"), n)
    R["batch"] = batch(robot, g, a.draws, n)
    o, b = R["one"], R["batch"]
    print(f"{PROG}: {n} periods, {R['cores']} cores, load {R['load']:.1f}")
    print(
        f"  one rollout: MuJoCo {o['warm_s']['mujoco']:.2f} s ({o['us_per_period']:.0f} us/period; first call "
        f"{o['first_s']['mujoco']:.1f} s), dcaljax {o['warm_s']['dcaljax']:.2f} s: "
        f"{o['warm_s']['mujoco'] / o['warm_s']['dcaljax']:.1f}x"
    )
    print(
        f"  {b['draws']} held-out draws on MuJoCo: {b['seconds']:.1f} s ({b['s_per_draw']:.2f} s/draw, compilation "
        f"included); 256 draws: ~{b['est_256_s']:.0f} s"
    )
    output.write_json(json_path, R, PROG)
    return 0


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
