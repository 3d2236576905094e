"""Why LM stalls on the robust problem at 32 per-joint gains (issue 30): each suspect alone.

    python -m benchmarks.lm_stall --n-steps 1500 --draws 2 --iters 10 [--json out.json]

The tuner's own hardware Problem (`tune.setup.problem`: S1-hw, S2-hw, `--draws` training draws,
the two corners, CVaR of the worst quarter, the torque limit as a +inf constraint), per joint
(32 log-gains), from Table 2 with K x 0.1, on a short horizon. Each variant changes one thing:

    default        the hardware default's LM (3 warm-up iterations, popsize 8)
    no-warmup      LM from the start, no random warm-up
    popsize-16     step acceptance: 8 dampings x (1x, 2x) instead of 4
    softcvar       the risk smooth (softcvar:0.25:TAU), the barrier kept
    residual       the torque limit as residuals (--torque-residual W), no barrier
    soft+residual  both
    cmaes          CMA-ES for the default LM's wall time (the reference)

and reports, after --iters iterations (compiled beforehand, not timed): the best training loss,
rejected iterations, the share of LM candidates scored +inf or NaN (the barrier or a divergence),
the median gain ratio rho = actual / predicted decrease of the accepted LM steps (1: the
Gauss-Newton model holds), how often the risk's worst set changed between accepted points, and
whether every training scenario ends within the torque limit.
"""

from __future__ import annotations

import sys
import time

import numpy as np

from benchmarks import output

PROG = "python -m benchmarks.lm_stall"
VARIANTS = {
    "default": ([], {}),
    "no-warmup": ([], {"warmup": 0}),
    "popsize-16": ([], {"popsize": 16}),
    "softcvar": (["--risk", "softcvar:0.25:{tau}"], {}),
    "residual": (["--torque-residual", "{w}"], {}),
    "soft+residual": (["--risk", "softcvar:0.25:{tau}", "--torque-residual", "{w}"], {}),
}


class Recorder:
    """The Objective, with every batch of candidate losses it scores kept (`calls`)."""

    def __init__(self, obj):
        self.obj, self.calls = obj, []

    def __getattr__(self, k):
        return getattr(self.obj, k)

    def batch_loss(self, U):
        L = np.asarray(self.obj.batch_loss(U), float)
        self.calls.append(L)
        return L


def problem(a, extra):
    from tune import optimize as opt
    from tune.config import method_options
    from tune.setup import problem as build

    argv = ["--plant", "hw", "--per-joint", "--validate", "0", "--n-steps", str(a.n_steps), "--draws", str(a.draws)]
    argv += [x.format(tau=a.tau, w=a.w) for x in extra]
    cfg = opt.config_from_args(opt.parser().parse_args(argv), len(__import__("jax").devices()))
    return build(cfg, "rdcal_ag", None), method_options(cfg)


def _worst(obj, terms):
    """The scenarios carrying the risk's weight (hard CVaR: its support; smooth: weight > 1 %)."""
    from dcaljax.tuning import risk

    t = np.asarray(terms["total"], float)
    sm = obj.cfg.smooth
    w = np.asarray(risk.weights(t, obj.alpha) if sm is None else risk.smooth_weights(t, sm))
    return frozenset(np.flatnonzero(w > 0.01).tolist())


def run_lm(obj, u0, opts, iters):
    from dcaljax.tuning.methods import get

    m, rec = get("lm"), Recorder(obj)
    st, _ = m.init(rec, u0, opts)
    rho, lost, changes, rejected, worst = [], [], 0, 0, None
    t0 = time.perf_counter()
    for _ in range(iters):
        before, rec.calls = dict(st), []
        try:
            st, ev = m.step(rec, st, opts)
        except ValueError as e:  # the model not finite where LM must start: the run cannot go on
            diag = _not_finite(obj, st)
            return (
                st,
                time.perf_counter() - t0,
                dict(rho=rho, lost=lost, changes=changes, rejected=rejected, failed=f"{e}: {diag}"),
            )
        rejected += bool(ev.rejected)
        if before["warmup_left"] == 0:  # an LM iteration: its candidates and its model's prediction
            L = np.concatenate(rec.calls)
            lost.append(float(np.mean(~np.isfinite(L))))
            if ev.accepted:
                d = np.asarray(st["u"]) - np.asarray(before["u"])
                g, H = np.asarray(before["g"]), np.asarray(before["H"])
                rho.append((before["loss"] - st["loss"]) / -(g @ d + 0.5 * d @ H @ d))
        if ev.accepted and st.get("terms", {}).get("total") is not None:
            w = _worst(obj, st["terms"])
            changes += worst is not None and w != worst
            worst = w
    return st, time.perf_counter() - t0, dict(rho=rho, lost=lost, changes=changes, rejected=rejected, failed=None)


def _not_finite(obj, st) -> str:
    """What is not finite in the Gauss-Newton model at the state's point (after a warm-up's move)."""
    loss, g, H, t = obj.gauss_newton(np.asarray(st["u"]))
    bad = lambda x: int(np.sum(~np.isfinite(np.asarray(x, float))))
    tot = np.asarray(t["total"], float)
    return f"loss {float(loss):.4g}, scenario losses {np.round(tot, 4).tolist()}, non-finite g {bad(g)}, H {bad(H)}"


def within(obj, u) -> bool:
    peaks = np.asarray(obj.loss(u)[1]["peak_motor"], float)
    return bool(np.all(peaks <= float(obj.robot.tau_max)))


def _compile(obj, opts, u0):
    import jax

    jax.block_until_ready(obj.loss(u0))
    jax.block_until_ready(obj.batch_loss(np.tile(u0, (opts["popsize"], 1))))
    jax.block_until_ready(obj.gauss_newton(u0))


def _row(name, loss, s, t, ok, diag=None):
    if diag is None:
        return f"| {name} | {loss:.4f} | {s} | {t:.0f} | — | — | — | — | {'yes' if ok else 'no'} |"
    med = f"{np.median(diag['rho']):.2f}" if diag["rho"] else "—"
    lost = f"{100 * np.mean(diag['lost']):.0f} %" if diag["lost"] else "—"
    return (
        f"| {name} | {loss:.4f} | {s} | {t:.0f} | {diag['rejected']} | {lost} | {med} ({len(diag['rho'])}) | "
        f"{diag['changes']} | {'yes' if ok else 'no'} |"
    )


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--n-steps", type=int, default=1500)
    p.add_argument("--draws", type=int, default=2)
    p.add_argument("--iters", type=int, default=10)
    p.add_argument("--tau", type=float, default=0.02, help="the soft CVaR's scale (mm)")
    p.add_argument("--w", type=float, default=1e3, help="the torque residual's weight")
    p.add_argument("--variants", default=",".join(list(VARIANTS) + ["cmaes"]))
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    import dcaljax as dj

    dj.use_x64()
    from dcaljax.tuning import loop, to_params
    from dcaljax.tuning.methods import get

    rows, out, t_default = [], {}, None
    for name in a.variants.split(","):
        if name == "cmaes":
            pb, _ = problem(a, [])
            obj = pb.objective()
            u0 = to_params(pb.space, pb.space.base_gains())
            m = get("cmaes")
            opts = {**m.defaults, "seed": 0}
            from benchmarks.tuning import _compile as compile_for

            compile_for(obj, "cmaes", opts, u0)
            st = loop.start("cmaes", m, obj, u0, opts, log=lambda s: None)
            t = time.perf_counter()
            st = loop.run(m, obj, st, 10**6, opts=opts, log=lambda s: None, time_limit=t_default or 60.0)
            t = time.perf_counter() - t
            best = np.asarray(st["best_u"])
            rows.append(_row(name, st["best_loss"], st["step"], t, within(obj, best)))
            out[name] = dict(loss=st["best_loss"], steps=st["step"], s=t)
            continue
        extra, o = VARIANTS[name]
        pb, opts = problem(a, extra)
        opts = {**opts, **o}
        obj = pb.objective()
        u0 = to_params(pb.space, pb.space.base_gains())
        _compile(obj, opts, u0)
        st, t, diag = run_lm(obj, u0, opts, a.iters)
        t_default = t if name == "default" else t_default
        u = np.asarray(st["u"])
        hard = float(loop_loss_hard(pb, u))
        label = f"{name} (hard loss {hard:.4f})" + (f" FAILED: {diag['failed']}" if diag["failed"] else "")
        rows.append(_row(label, st["loss"], a.iters, t, within(obj, u), diag))
        out[name] = dict(loss=st["loss"], hard=hard, s=t, **diag)
        print(rows[-1], flush=True)
    head = (
        "| variant | training loss | iterations | wall s | rejected | LM candidates +inf/NaN | median rho "
        "(accepted LM steps) | worst-set changes | within the limit |\n|---|---:|---:|---:|---:|---:|---:|---:|---|"
    )
    print("\n".join([head] + rows))
    output.write_json(json_path, dict(args=vars(a), variants=out), PROG)
    return 0


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def loop_loss_hard(pb, u):
    """The default's own loss (hard CVaR, +inf barrier) at u: variants compared on one scale."""
    import dataclasses

    hard = pb.loss._replace(risk="cvar:0.25", constrain_torque=True, torque_residual=0.0)
    return dataclasses.replace(pb, loss=hard).objective().loss(u)[0]


if __name__ == "__main__":
    sys.exit(main())
