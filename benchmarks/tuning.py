"""Gradient tuning vs CMA-ES vs random search: best training loss against rollouts spent.

    python -m benchmarks.tuning [--budget 2000] [--grad-steps 150] [--seed 0]

Same law (RDCAL-AG), loss, training scenarios and keys, start (Table 2) and log-gain space as
`python -m tune.optimize`. CMA-ES and random search spend rollouts directly (a candidate
costs one rollout per training scenario, scored in vmapped batches). A gradient step is
counted as the rollouts it costs in time: S x t(value and gradient) / t(loss over the S
scenarios), both timed in this process on the same machine. Writes a plot into
benchmarks/figures/ and prints a markdown section for benchmarks/RESULTS.md.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def _median_time(f, *a, reps=5):
    import jax
    jax.block_until_ready(f(*a))  # compile
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(f(*a))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))


def first_reaching(rollouts, best, target):
    """Rollouts at which `best` first drops to <= target (None if never)."""
    i = np.flatnonzero(np.asarray(best) <= target)
    return None if i.size == 0 else float(np.asarray(rollouts)[i[0]])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.tuning", description=__doc__.split("\n\n")[0])
    p.add_argument("--budget", type=int, default=2000, help="rollouts for CMA-ES and for random search")
    p.add_argument("--grad-steps", type=int, default=None, help="gradient steps (default: tune.optimize's)")
    p.add_argument("--lr", type=float, default=None)
    p.add_argument("--popsize", type=int, default=None, help="CMA-ES population (default 4 + 3 ln n)")
    p.add_argument("--sigma", type=float, default=0.5, help="initial CMA-ES / random-search spread (log units)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--grad", default="forward", choices=("forward", "reverse"))
    p.add_argument("--fig", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "figures", "tuning.png"))
    p.add_argument("--n-steps", type=int, default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.budget <= 0 or (a.grad_steps is not None and a.grad_steps <= 0):
        p.error("--budget and --grad-steps must be positive")

    import jax
    import jax.numpy as jnp
    from tune import Objective, make_space, to_params
    from tune import optimize as opt
    from tune.baselines import cma_es, random_search
    D = opt.DEFAULTS
    steps, lr = a.grad_steps or D["steps"], a.lr or D["lr"]
    space = make_space("rdcal_ag", tune=opt.default_tuned("rdcal_ag"))
    scen = D["scenarios"].split(",")
    obj = Objective(space, scen, n_steps=a.n_steps, seed=a.seed, w_tau=D["w_tau"], w_tv=D["w_tv"],
                    tau_margin=D["tau_margin"])
    S = len(scen)
    u0 = np.asarray(to_params(space, space.base_gains()))
    log = lambda s: print(s, file=sys.stderr, flush=True)

    vg = obj.value_and_grad(a.grad)
    t_loss = _median_time(obj.loss, jnp.asarray(u0))
    t_vg = _median_time(vg, jnp.asarray(u0), reps=3)
    cost = S * t_vg / t_loss
    log(f"loss over {S} scenarios {t_loss:.3f} s, value+gradient ({a.grad}) {t_vg:.3f} s: "
        f"one gradient step = {cost:.1f} rollouts")

    # gradient descent, exactly as tune.optimize runs it
    t0 = time.perf_counter()
    state = opt.init_state(vg, u0, lr=lr, clip=D["clip"], names=tuple(scen))
    state = opt.run_loop(vg, state, steps, names=tuple(scen), log=lambda s: None)
    g_wall = time.perf_counter() - t0
    h = [r for r in state["history"]]
    g_loss = np.array([r["loss"] if r["accepted"] else np.inf for r in h])
    g_best = np.minimum.accumulate(g_loss)
    g_roll = cost * (np.arange(len(h)) + 1)
    g_time = np.array([r["elapsed_s"] for r in h])
    log(f"gradient: {steps} steps, best {g_best[-1]:.5g}, {g_wall:.0f} s")

    pop = a.popsize or 4 + int(3 * np.log(space.size))  # CMA-ES's default population
    for P in (pop, 16):  # compile the batched losses outside the timed runs
        jax.block_until_ready(obj.batch_loss(np.tile(u0, (P, 1))))
    cm = cma_es(obj, u0, a.budget, sigma0=a.sigma, popsize=pop, seed=a.seed, log=None)
    log(f"cma-es: {cm.rollouts[-1]} rollouts, best {cm.best[-1]:.5g}, {cm.wall_s[-1]:.0f} s")
    rs = random_search(obj, u0, a.budget, sigma=a.sigma, seed=a.seed)
    log(f"random search: {rs.rollouts[-1]} rollouts, best {rs.best[-1]:.5g}, {rs.wall_s[-1]:.0f} s")

    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    series = ((f"gradient ({a.grad} mode)", g_roll, g_best, g_time), ("CMA-ES", cm.rollouts, cm.best, cm.wall_s),
              ("random search", rs.rollouts, rs.best, rs.wall_s))
    for lab, r, b, t in series:
        axs[0].loglog(r, b, label=lab)
        axs[1].semilogy(t, b, label=lab)
    axs[0].set_xlabel("rollouts (gradient steps counted by their time cost)")
    axs[1].set_xlabel("wall time (s)")
    for ax in axs:
        ax.set_ylabel("best training loss")
        ax.legend()
    fig.suptitle("RDCAL-AG gain tuning on S1+S2 from Table 2")
    fig.tight_layout()
    os.makedirs(os.path.dirname(a.fig), exist_ok=True)
    fig.savefig(a.fig, dpi=110)
    plt.close(fig)

    target = float(cm.best[-1])
    reach = first_reaching(g_roll, g_best, target)
    ratio = None if reach is None else cm.rollouts[-1] / reach
    rs_reach = first_reaching(rs.rollouts, rs.best, target)
    L = ["## Gain tuning: gradient vs CMA-ES vs random search", "",
         f"RDCAL-AG, default loss of `tune.optimize` (mean RMSE_Tc + {D['w_tau']:g} x torque penalty + "
         f"{D['w_tv']:g} x chattering penalty) on {'+'.join(scen)}"
         + (f" (task truncated to {a.n_steps} samples)" if a.n_steps else "") + f", {space.size} log-gains, "
         f"start Table 2 (loss {g_loss[0]:.4g}), {jax.devices()[0].platform.upper()}, machine shared.", "",
         f"Counting: a CMA-ES or random-search candidate costs {S} rollouts (one per scenario). A {a.grad}-mode "
         f"gradient step (value + gradient over {space.size} gains) took {t_vg:.3f} s against {t_loss:.3f} s for "
         f"the loss alone, so it is counted as {S} x {t_vg:.3f}/{t_loss:.3f} = {cost:.1f} rollouts.", "",
         "| method | rollouts | wall time (s) | best loss |", "|---|---|---|---|",
         f"| gradient, {steps} steps (lr {lr:g}) | {g_roll[-1]:.0f} | {g_wall:.0f} | {g_best[-1]:.4g} |",
         f"| CMA-ES (popsize {cm.rollouts[0] // S}, sigma0 {a.sigma:g}) | {cm.rollouts[-1]} | {cm.wall_s[-1]:.0f} "
         f"| {cm.best[-1]:.4g} |",
         f"| random search (sigma {a.sigma:g}) | {rs.rollouts[-1]} | {rs.wall_s[-1]:.0f} | {rs.best[-1]:.4g} |", ""]
    if reach is None:
        L.append(f"The gradient run did **not** reach CMA-ES's final loss {target:.4g} within {steps} steps.")
    else:
        L.append(f"The gradient run reached CMA-ES's final loss {target:.4g} after {reach:.0f} rollout-equivalents, "
                 f"{ratio:.1f}x fewer than CMA-ES's {cm.rollouts[-1]}: the >= 5x claim "
                 f"**{'holds' if ratio >= 5 else 'does not hold'}** here.")
    L.append("Random search " + ("never reached it." if rs_reach is None else f"reached it after {rs_reach:.0f} rollouts."))
    back = first_reaching(cm.rollouts, cm.best, float(g_best[-1]))
    L.append(f"CMA-ES reached the gradient run's final loss {g_best[-1]:.4g} "
             + ("never." if back is None else f"after {back:.0f} rollouts (gradient: {g_roll[-1]:.0f})."))
    L.append("Wall time excludes compilation (about 10-15 s per method).")
    L += ["", f"![tuning]({os.path.relpath(a.fig, os.path.dirname(os.path.abspath(__file__)))})", ""]
    print("\n".join(L))
    return 0


if __name__ == "__main__":
    sys.exit(main())
