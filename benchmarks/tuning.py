"""Tuning methods head to head: best training loss and held-out RMSE_Tc against wall time.

    python -m benchmarks.tuning [--time 30,45] [--methods lm,adam,cmaes,random] [--starts 4]
                                [--sizes 8,32] [--eval-seeds 4] [--json FILE] [--fig FILE]

RDCAL-AG, a problem of `python -m tune.optimize` (`--plant hw`, its default: S1-hw, S2-hw and
`--draws` hardware training draws, risk `--risk`, the torque limit as a constraint on every
training scenario; `--plant rigid`, this benchmark's default: the S1+S2 loss, its mean, no constraint), every method run by the same
loop (dcaljax/tuning/loop.py) in this one process on the same cores, each for the same wall time
(`--time`: seconds per run, one value per size). Problems (`--sizes`): the 8 shared log-gains,
the 32 per-joint ones (`--per-joint`), and each scheduled over the task's two phases
(`--schedule carry`: 16 and 64). Starts: the tuner's default start (Table 2; on the hardware
plant Table 2 with K x 0.1, where Table 2 diverges) and `--starts - 1` others, that start scaled by
log-normal factors (sigma 0.5 in log-gain units, seeds 1, 2, ...). Judged held out: on the
hardware plant the final gains of each run on `--validate` draws of the held-out hardware Monte
Carlo (dcaljax/tuning/validation.py: mean RMSE_Tc, diverged, fraction within the torque limit); on the rigid
plant on `--eval-seeds` noise seeds of S1 and S2. Every jitted function a method
uses is compiled before its timed run (compilation is reported separately). Wall time
counts everything the method does after that: its rollouts, Jacobians and bookkeeping.
Prints a markdown section for benchmarks/RESULTS.md, writes the traces (--json: {"program",
"traces": [...]}) and a plot of loss against wall time (--fig); an existing file is replaced only
with --overwrite (a --json file only if this benchmark wrote it), and never through a link.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

from dcaljax import cli

from . import output

PROG = "python -m benchmarks.tuning"
HERE = os.path.dirname(os.path.abspath(__file__))


SIZES = {8: {}, 32: dict(per_joint=True), 16: dict(phases=2), 64: dict(per_joint=True, phases=2)}


def _kind(size):
    k = SIZES[size]
    return ("per joint" if k.get("per_joint") else "shared") + (", 2 phases" if k.get("phases") else "")


def _ints(s):
    return [int(x) for x in s.split(",") if x.strip()]


def first_reaching(t, best, target):
    """First time at which `best` drops to <= target (None if never)."""
    i = np.flatnonzero(np.asarray(best) <= target * (1 + 1e-12))
    return None if i.size == 0 else float(np.asarray(t)[i[0]])


def _compile(obj, method, opts, u0):
    """Compile what `method` will call (timed), so that its run is timed without compilation."""
    import jax
    import jax.numpy as jnp

    t = time.perf_counter()
    jax.block_until_ready(obj.loss(jnp.asarray(u0)))
    if method == "lm":
        jax.block_until_ready(obj.batch_loss(np.tile(u0, (opts["popsize"], 1))))
        jax.block_until_ready(obj.gauss_newton(u0))
    elif method == "adam":
        jax.block_until_ready(obj.value_and_grad(opts["grad"])(u0))
    elif method == "cmaes":
        P = opts["popsize"] or 4 + int(3 * np.log(len(u0)))
        jax.block_until_ready(obj.batch_loss(np.tile(u0, (P, 1))))
    else:
        jax.block_until_ready(obj.batch_loss(np.tile(u0, (opts["popsize"], 1))))
    return time.perf_counter() - t


VARIANTS = {"lm-nowarmup": ("lm", {"warmup": 0})}  # the default lm without its smooth start


def run_one(obj, label, u0, seconds, seed):
    """One timed run of method `label` (a method or a VARIANTS name) from u0: (trace dict, best u,
    snapshots: (elapsed s, best u so far) after every step, the first at step 0)."""
    from dcaljax.tuning import loop
    from dcaljax.tuning.methods import get

    name, extra = VARIANTS.get(label, (label, {}))
    m = get(name)
    opts = {**m.defaults, **extra}
    if "seed" in opts:
        opts["seed"] = seed
    compile_s = _compile(obj, name, opts, u0)
    st = loop.start(name, m, obj, u0, opts, log=lambda s: None)
    snaps = [(0.0, np.asarray(st["best_u"], float))]
    keep = lambda s: snaps.append((s["elapsed_s"], np.asarray(s["best_u"], float)))
    st = loop.run(m, obj, st, 10**6, opts=opts, log=lambda s: None, time_limit=seconds, save=keep)
    h = st["history"]
    loss = np.array([r["loss"] for r in h], float)
    best = np.minimum.accumulate(np.where(np.isfinite(loss), loss, np.inf))
    t = np.array([r["elapsed_s"] for r in h], float)
    return (
        dict(
            method=label,
            t=t.tolist(),
            best=best.tolist(),
            rollouts=[r["rollouts"] for r in h],
            steps=st["step"],
            compile_s=compile_s,
            init_s=st["compile_s"],
            final=float(best[-1]),
        ),
        np.asarray(st["best_u"]),
        snaps,
    )


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)  # one-line errors (exit 2), signals


def _main(argv) -> int:
    p = cli.Parser(prog=PROG, description=__doc__.split("\n\n")[0])  # its errors: UsageError, one line
    p.add_argument("--time", default="30,45", help="seconds per run, one per size (default 30,45)")
    p.add_argument(
        "--methods",
        default="lm,adam,cmaes,random",
        help="methods of dcaljax.tuning.methods, and lm-nowarmup (lm without its warm-up)",
    )
    p.add_argument("--starts", type=int, default=4, help="Table 2 and STARTS-1 perturbed starts (default 4)")
    p.add_argument(
        "--sizes",
        default="8,32",
        help="from 8 (shared gains), 32 (per joint), 16 and 64 (the same scheduled over the task's two phases)",
    )
    p.add_argument("--eval-seeds", type=int, default=4, help="held-out noise seeds for the final gains")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--plant",
        default="rigid",
        choices=("hw", "rigid"),
        help="rigid (default: the runs below in benchmarks/RESULTS.md) or hw, the robust problem",
    )
    p.add_argument("--draws", type=int, default=None, help="hw: training draws besides S1-hw, S2-hw (default 6)")
    p.add_argument("--risk", default=None, help="hw: mean, cvar:ALPHA or max (default: the tuner's)")
    p.add_argument(
        "--corners",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="hw: train on the corners of S1-hw, S2-hw too (default: the tuner's)",
    )
    p.add_argument("--validate", type=int, default=64, help="hw: held-out Monte Carlo draws per final (default 64)")
    p.add_argument("--json", default=None, help="write every trace to this JSON file")
    p.add_argument("--fig", default=os.path.join(HERE, "figures", "tuning.png"))
    p.add_argument(
        "--overwrite", action="store_true", help="replace an existing --fig file (and a --json file of this benchmark)"
    )
    p.add_argument("--n-steps", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument(
        "--devices",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="host devices each loss's scenarios and batches are sharded over (default: one per core)",
    )
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)  # before any work: nothing replaced without --overwrite
    fig_path = cli.check_output_file(a.fig, a.overwrite, "--fig", create_folder=True)
    cli.use_devices(a.devices, a.devices is not None)  # before any JAX computation
    sizes, times = _ints(a.sizes), [float(x) for x in a.time.split(",")]
    if len(times) == 1:
        times *= len(sizes)
    methods = [m.strip() for m in a.methods.split(",") if m.strip()]
    if a.starts < 1 or len(times) != len(sizes) or any(s not in SIZES for s in sizes) or min(times) <= 0:
        p.error("--starts >= 1; --sizes from 8, 16, 32, 64; --time positive, one value or one per size")

    import jax
    from dcaljax.tuning import eval_keys, from_params, to_params
    from dcaljax.tuning.methods import NAMES

    bad = [m for m in methods if m not in NAMES and m not in VARIANTS]
    if bad:
        p.error(f"unknown method(s) {', '.join(bad)}")
    log = lambda s: print(s, file=sys.stderr, flush=True)
    keys = eval_keys(a.seed, a.eval_seeds, 2)
    results = []
    for size, seconds in zip(sizes, times):
        pb = _problem(a, size)
        obj, space = pb.objective(), pb.space
        ev = None if a.plant == "hw" else pb_eval(pb)
        u_t2 = to_params(space, space.base_gains())
        rng = np.random.default_rng(a.seed + 1)
        starts = [("Table 2", u_t2)] + [
            (f"perturbed {i}", u_t2 + 0.5 * rng.standard_normal(u_t2.size)) for i in range(1, a.starts)
        ]
        for sname, u0 in starts:
            for m in methods:
                tr, ub, snaps = run_one(obj, m, u0, seconds, a.seed)
                if a.plant == "hw":
                    tr.update(size=size, start=sname, seconds=seconds, **_validate(pb, ub))
                    tr["heldout_t"] = _held_out_trace(pb, snaps, seconds, tr["validation"])
                    results.append(tr)
                    log(
                        f"{size} gains, {sname}, {m}: best loss {tr['final']:.5g} after {tr['steps']} steps in "
                        f"{tr['t'][-1]:.0f} s (compile {tr['compile_s']:.0f} s); validation {tr['validation']}; "
                        f"held out over time {tr['heldout_t']}"
                    )
                    continue
                e = ev.evaluate(from_params(space, ub), keys)
                ok = ~np.asarray(e["diverged"], bool)
                tr.update(
                    size=size,
                    start=sname,
                    seconds=seconds,
                    heldout_rmse_tc=[
                        float(np.mean(np.asarray(e["rmse_tc"])[:, j][ok[:, j]])) if ok[:, j].any() else None
                        for j in range(2)
                    ],
                    peak_motor=float(np.max(e["peak_motor"])),
                    chatter=np.mean(e["chatter"], 0).tolist(),
                    diverged=int((~ok).sum()),
                )
                results.append(tr)
                log(
                    f"{size} gains, {sname}, {m}: best loss {tr['final']:.5g} after {tr['steps']} steps in "
                    f"{tr['t'][-1]:.0f} s (compile {tr['compile_s']:.0f} s); held-out RMSE_Tc "
                    f"{tr['heldout_rmse_tc']} mm, peak {tr['peak_motor']:.1f} N m"
                )
    output.write_json(json_path, {"traces": results}, PROG)
    _plot(results, sizes, fig_path)
    print(_markdown(results, sizes, methods, a, jax))
    return 0


def _problem(a, size):
    """The tuner's own Problem (`tune.setup.problem`) of --plant at `size` parameters: the
    options of `python -m tune.optimize` with this benchmark's plant, seed, horizon, draws,
    corners, risk and held-out draws."""
    from tune import optimize as opt
    from tune.setup import problem

    k = SIZES[size]
    argv = ["--plant", a.plant, "--seed", str(a.seed), "--validate", str(a.validate if a.plant == "hw" else 0)]
    argv += ["--per-joint"] * bool(k.get("per_joint")) + ["--schedule", "carry"] * bool(k.get("phases"))
    argv += [] if a.n_steps is None else ["--n-steps", str(a.n_steps)]
    if a.plant == "hw":
        argv += [] if a.draws is None else ["--draws", str(a.draws)]
        argv += [] if a.corners is None else ["--corners" if a.corners else "--no-corners"]
        argv += [] if a.risk is None else ["--risk", a.risk]
    cfg = opt.config_from_args(opt.parser().parse_args(argv), len(__import__("jax").devices()))
    return problem(cfg, "rdcal_ag", None)


def pb_eval(pb):
    """The held-out noise seeds' Objective of a rigid-plant Problem (S1, S2, the loss's own terms)."""
    from dcaljax.tuning import Objective

    h = pb.held_out
    return Objective(pb.space, list(h.scenarios), names=h.names, n_steps=pb.n_steps, seed=pb.seed)


def _validate(pb, u):
    """The held-out hardware Monte Carlo summary of the gains at u (`dcaljax.tuning.validation`)."""
    from dcaljax.tuning import from_params
    from dcaljax.tuning import validation

    v = pb.validation
    g = {k: np.asarray(v, float) for k, v in from_params(pb.space, u).items()}
    runs = validation.held_out(
        pb.robot, pb.controller, g, v.scenarios, v.key, n_steps=pb.n_steps, schedule=pb.space.schedule
    )
    s = validation.summarize(runs, float(pb.robot.tau_max))
    return dict(
        validation=s,
        heldout_rmse_tc=[s["rmse_tc_mean"]],
        diverged=s["n_diverged"],
        peak_motor=s["peak_motor_max"] or float("nan"),
        chatter=[float("nan")] * 2,
    )


FRACTIONS = (0.1, 0.25, 0.5, 0.75)  # of a run's time, where its best-so-far gains are also validated


def _held_out_trace(pb, snaps, seconds, final):
    """[(t, mean RMSE_Tc, diverged)] of the best-so-far gains at FRACTIONS of the run's time and
    at its end (`final`, already validated), on the same held-out draws; a point whose gains did
    not change since the previous one reuses its result."""
    out, last_u, last = [], None, None
    for f in FRACTIONS:
        t, u = [(t, u) for t, u in snaps if t <= f * seconds][-1]
        if last_u is None or not np.array_equal(u, last_u):
            v = _validate(pb, u)["validation"]
            last_u, last = u, (v["rmse_tc_mean"], v["n_diverged"])
        out.append((f * seconds, *last))
    return out + [(seconds, final["rmse_tc_mean"], final["n_diverged"])]


def reaching_held_out(trace, target, tol: float = 1e-12):
    """First time of a held-out trace at which the gains are at least as good as target
    (mean RMSE_Tc, diverged): no more draws diverged and a mean no higher than target x (1 + tol)
    (None if never)."""
    for t, mean, div in trace:
        if mean is not None and div <= target[1] and mean <= target[0] * (1 + tol):
            return t
    return None


HELD_OUT_TOL = ((1e-12, ""), (0.01, " within 1 %"))  # the held-out criterion: strict, and a mean 1 % higher


def _held_out_ratios(rs, m, n_start, tol, what) -> str:
    """The summary line of method m: from how many starts, and how soon against CMA-ES, it
    reached CMA-ES's final held-out result (`reaching_held_out` at tolerance tol)."""
    hr = []
    for start in dict.fromkeys(r["start"] for r in rs):
        g = {r["method"]: r for r in rs if r["start"] == start}
        if m not in g or "cmaes" not in g:
            continue
        c = g["cmaes"]["validation"]
        target = (c["rmse_tc_mean"], c["n_diverged"])
        t_m, t_c = (reaching_held_out(g[k]["heldout_t"], target, tol) for k in (m, "cmaes"))
        if t_m is not None:
            hr.append(t_m / max(t_c, 1e-9))
    return (
        f"- {m}: reached CMA-ES's final held-out result{what} (mean RMSE_Tc, no more diverged) from "
        f"{len(hr)}/{n_start} starts"
        + (f", in {np.median(hr):.2f}x CMA-ES's time to it (median; {min(hr):.2f}-{max(hr):.2f})" if hr else "")
        + f" (held out at {', '.join(f'{f:g}' for f in FRACTIONS)} and 1 of the run's time)."
    )


def _plot(results, sizes, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axs = plt.subplots(1, len(sizes), figsize=(6 * len(sizes), 4.2), squeeze=False)
    colors = {
        "lm": "tab:blue",
        "adam": "tab:orange",
        "cmaes": "tab:green",
        "random": "tab:gray",
        "lm-nowarmup": "tab:purple",
    }
    for ax, size in zip(axs[0], sizes):
        seen = set()
        for r in (r for r in results if r["size"] == size):
            lab = r["method"] if r["method"] not in seen else None
            seen.add(r["method"])
            ax.semilogy(
                r["t"], r["best"], color=colors.get(r["method"]), lw=1.6 if r["start"] == "Table 2" else 0.7, label=lab
            )
        ax.set_xlabel("wall time after compilation (s)")
        ax.set_ylabel("best training loss")
        ax.set_title(f"{size} log-gains ({_kind(size)}); thick: Table 2 start")
        ax.legend()
    fig.suptitle("RDCAL-AG tuning: every method for the same wall time, same cores")
    fig.tight_layout()
    cli.make_folder(path)
    with cli.atomic_open(path, "wb") as f:
        fig.savefig(f, dpi=110, format=os.path.splitext(path)[1][1:] or "png")
    plt.close(fig)


def _markdown(results, sizes, methods, a, jax):
    L = [
        "## Tuning: methods head to head",
        "",
        f"`python -m benchmarks.tuning --time {a.time} --methods {a.methods} --starts {a.starts} --sizes {a.sizes}`"
        + (f" (task truncated to {a.n_steps} samples)" if a.n_steps else "")
        + f" --plant {a.plant}"
        + ("" if a.corners is None else (" --corners" if a.corners else " --no-corners"))
        + (
            f" — RDCAL-AG, the robust problem of `tune.optimize` (S1-hw, S2-hw + hardware draws, risk "
            f"{a.risk or 'default'}, torque constraint), {jax.devices()[0].platform.upper()}, "
            f"{len(jax.devices())} device(s), load {os.getloadavg()[0]:.1f} at the end. Held out: {a.validate} draws "
            "of the hardware Monte Carlo the tuner never saw."
            if a.plant == "hw"
            else f" — RDCAL-AG, the default loss of `tune.optimize` on S1+S2, {jax.devices()[0].platform.upper()}, "
            f"{len(jax.devices())} device(s), load {os.getloadavg()[0]:.1f} at the end. Held-out RMSE_Tc on "
            f"{a.eval_seeds} noise seeds the tuner never saw."
        ),
        "",
    ]
    fmt = lambda v, d=4: "—" if v is None else f"{v:.{d}g}"
    for size in sizes:
        rs = [r for r in results if r["size"] == size]
        L += [f"### {size} log-gains ({_kind(size)}), {rs[0]['seconds']:g} s per run", ""]
        L += (
            [
                "| start | method | steps | best training loss | time to CMA-ES's best loss (s) | held-out MC RMSE_Tc "
                "mean / p95 (mm) | diverged | within the torque limit | time to CMA-ES's held-out result (s) "
                "| compile (s) |",
                "|---|---|---:|---:|---:|---|---:|---:|---:|---:|",
            ]
            if a.plant == "hw"
            else [
                "| start | method | steps | best loss | time to CMA-ES's best (s) | held-out RMSE_Tc S1 / S2 (mm) "
                "| peak motor torque (N m) | chattering S1 / S2 (N m) | compile (s) |",
                "|---|---|---:|---:|---:|---|---:|---|---:|",
            ]
        )
        for start in dict.fromkeys(r["start"] for r in rs):
            grp = [r for r in rs if r["start"] == start]
            cm = [r for r in grp if r["method"] == "cmaes"]
            target = cm[0]["final"] if cm else None
            held = (
                (cm[0]["validation"]["rmse_tc_mean"], cm[0]["validation"]["n_diverged"])
                if cm and "validation" in cm[0]
                else None
            )
            for r in grp:
                reach = first_reaching(r["t"], r["best"], target) if target is not None else None
                r["reach_cmaes_best_s"] = reach
                if held is not None:
                    r["reach_cmaes_heldout_s"] = reaching_held_out(r["heldout_t"], held)
                h = r["heldout_rmse_tc"]
                if "validation" in r:  # the hardware plant: judged on the held-out Monte Carlo
                    v = r["validation"]
                    L.append(
                        f"| {start} | {r['method']} | {r['steps']} | {r['final']:.5g} | {fmt(reach, 3)} "
                        f"| {fmt(v['rmse_tc_mean'])} / {fmt(v['rmse_tc_p95'])} | {v['n_diverged']}/{v['n']} "
                        f"| {100 * v['within_limit']:.1f} % | {fmt(r.get('reach_cmaes_heldout_s'), 3)} "
                        f"| {r['compile_s']:.0f} |"
                    )
                    continue
                L.append(
                    f"| {start} | {r['method']} | {r['steps']} | {r['final']:.5g} | {fmt(reach, 3)} "
                    f"| {fmt(h[0])} / {fmt(h[1])} | {r['peak_motor']:.1f} | "
                    f"{r['chatter'][0]:.2f} / {r['chatter'][1]:.2f} | {r['compile_s']:.0f} |"
                )
        L.append("")
        for m in methods:
            ratios = []
            for start in dict.fromkeys(r["start"] for r in rs):
                g = {r["method"]: r for r in rs if r["start"] == start}
                if m in g and "cmaes" in g and g[m]["reach_cmaes_best_s"] is not None:
                    ratios.append(g[m]["reach_cmaes_best_s"] / max(g["cmaes"]["reach_cmaes_best_s"], 1e-9))
            n_start = len(dict.fromkeys(r["start"] for r in rs))
            if m != "cmaes":
                L.append(
                    f"- {m}: reached CMA-ES's best loss from {len(ratios)}/{n_start} starts"
                    + (
                        f", in {np.median(ratios):.2f}x CMA-ES's time to it (median; "
                        f"{min(ratios):.2f}-{max(ratios):.2f})"
                        if ratios
                        else ""
                    )
                    + "."
                )
            if m != "cmaes" and a.plant == "hw":
                L += [_held_out_ratios(rs, m, n_start, tol, what) for tol, what in HELD_OUT_TOL]
        L.append("")
    L += [f"![tuning]({os.path.relpath(a.fig, HERE)})", ""]
    return "\n".join(L)


if __name__ == "__main__":
    sys.exit(main())
