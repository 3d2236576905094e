"""Held-out evaluation of tuned gains, report.md (Table 3 style), plots and the law comparison.

Files are written through `files(name) -> path` (the output folder's `path_of`, which records
them in its manifest); `cfg` is a `tune.optimize.Config`."""
from __future__ import annotations

import math

import numpy as np

EVAL = ("S1", "S2")  # the paper's scenarios: the held-out evaluation of gains tuned on the rigid plant
EVAL_HW = ("S1-hw", "S2-hw")  # their hardware twins: that of gains tuned on the hardware plant


def eval_names(cfg) -> tuple:
    """The held-out scenarios of a run, the family of its training scenarios: EVAL when they are
    all rigid (and with --monte-carlo), EVAL_HW when they are all hardware scenarios, both when mixed."""
    if cfg.monte_carlo:
        return EVAL
    import dcaljax as dj
    from dcaljax.scenarios import HW_FIELDS
    hw = {any(getattr(dj.scenario(s), f) is not None for f in HW_FIELDS) for s in cfg.scenarios}
    return (EVAL if False in hw else ()) + (EVAL_HW if True in hw else ())


def _and(names) -> str:
    """'S1 and S2', 'S1, S2, S1-hw and S2-hw'."""
    return ", ".join(names[:-1]) + " and " + names[-1]


def _fmt(v, nd=4):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}g}"


def _stats(ev, names=EVAL) -> dict:
    """Per scenario (over held-out seeds that did not diverge): mean/sd RMSE_Tc, RMSE_J, peak
    motor torque (max over seeds and joints), mean landing error, diverged count."""
    out = {}
    for i, s in enumerate(names):
        div = np.asarray(ev["diverged"][:, i], bool)
        ok = ~div
        sel = lambda k: np.asarray(ev[k][:, i], float)[ok]
        land = sel("landing")
        land = land[np.isfinite(land)]
        f = lambda x, op: float(op(x)) if x.size else None
        out[s] = dict(rmse_tc=f(sel("rmse_tc"), np.mean), rmse_tc_sd=f(sel("rmse_tc"), np.std),
                      rmse_j=f(sel("rmse_j"), np.mean), rmse_j_sd=f(sel("rmse_j"), np.std),
                      peak_motor=f(sel("peak_motor"), np.max), landing=f(land, np.mean),
                      landing_max=f(land, np.max), chatter=f(sel("chatter"), np.mean),
                      diverged=int(div.sum()), n=int(div.size))
    return out


def _gain(b, a):
    return None if b is None or a is None or b == 0 else 100.0 * (b - a) / b


def _recorded(name, gains, sc_names, tasks, keys, schedule=None):
    import jax
    import jax.numpy as jnp
    import dcaljax as dj
    robot = dj.T3KR()
    g = {k: jnp.asarray(v, float) for k, v in gains.items()}
    outs = []
    for i, s in enumerate(sc_names):
        task = jax.tree_util.tree_map(lambda a: a[i], tasks)
        outs.append(dj.simulate(robot, name, g, dj.scenario(s), keys[i], task, schedule=schedule))
    return outs


def mc_scenarios(cfg):
    """(training scenarios as a list, held-out batch) of --monte-carlo: sampled from cfg.seed."""
    import jax
    from dcaljax.montecarlo import sample_scenarios
    root = jax.random.key(cfg.seed)
    train = sample_scenarios(jax.random.fold_in(root, 101), cfg.monte_carlo)
    held = sample_scenarios(jax.random.fold_in(root, 202), max(cfg.monte_carlo, 32))
    unstack = lambda sc, n: [jax.tree_util.tree_map(lambda a: a[i], sc) for i in range(n)]
    return unstack(train, cfg.monte_carlo), held


def _plots(cfg, name, state, before, after, ev_obj, keys, files, tau_max, train_names, names=EVAL):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    h = state["history"]
    st = np.array([r["step"] for r in h])
    acc = np.array([r["accepted"] for r in h], bool)
    loss = np.array([r["loss"] for r in h], float)
    fig, axs = plt.subplots(1, 2, figsize=(11, 4))
    axs[0].semilogy(st[acc], loss[acc], "-", label="loss (accepted steps)")
    if (~acc).any():
        axs[0].plot(st[~acc], np.full((~acc).sum(), np.nanmin(loss[acc])), "rx", label="rejected step")
    axs[0].axvline(state["best_step"], color="k", ls=":", label=f"best (step {state['best_step']})")
    axs[0].set_xlabel("step")
    axs[0].set_ylabel("training loss")
    axs[0].legend()
    for k in h[0]:
        if k.startswith("rmse_tc_"):  # rows without it: steps that scored no terms (warm-up, CMA-ES)
            rows = [(r["step"], r[k]) for r, a in zip(h, acc) if a and isinstance(r.get(k), float)]
            axs[1].semilogy([x for x, _ in rows], [y for _, y in rows], ".-", label=k[8:])
    axs[1].set_xlabel("step")
    axs[1].set_ylabel("training RMSE$_{Tc}$ (mm)")
    axs[1].legend()
    fig.suptitle(f"{name}: {cfg.method} on log-gains, trained on {', '.join(train_names)}")
    fig.tight_layout()
    fig.savefig(files("loss.png"), dpi=110)
    plt.close(fig)

    runs = {lab: _recorded(name, g, names, ev_obj.tasks, keys[0], ev_obj.space.schedule)
            for lab, g in (("before", before), ("tuned", after))}
    fig, axs = plt.subplots(2, len(names), figsize=(6 * len(names), 6.5), sharex="col")
    for j, s in enumerate(names):
        for lab, c in (("before", "tab:red"), ("tuned", "tab:blue")):
            o = runs[lab][j]
            m = np.asarray(o.mask) > 0
            t = np.asarray(o.t)[m]
            e = 1e3 * np.linalg.norm(np.asarray(o.X - o.X_d)[m, :3], axis=1)
            tq = np.max(np.abs(np.asarray(o.tau)[m]), 1) / float(o.gear_ratio)
            axs[0, j].plot(t, e, c, lw=0.6, label=lab)
            axs[1, j].plot(t, tq, c, lw=0.6, label=lab)
        axs[1, j].axhline(tau_max, color="k", ls="--", lw=1, label=f"limit {tau_max:g} N m")
        axs[0, j].set_title(f"{s} (held-out noise seed)")
        axs[0, j].set_ylabel("|e$_{xyz}$| (mm)")
        axs[0, j].set_yscale("log")
        axs[1, j].set_ylabel("max$_i$ |motor torque| (N m)")
        axs[1, j].set_xlabel("t (s)")
        axs[0, j].legend()
        axs[1, j].legend()
    fig.suptitle(f"{name}: Cartesian error and torque, starting vs tuned gains")
    fig.tight_layout()
    fig.savefig(files("errors.png"), dpi=110)
    plt.close(fig)


def _mc(cfg, name, before, after):
    import jax
    from dcaljax.montecarlo import monte_carlo
    _, held = mc_scenarios(cfg)
    key = jax.random.fold_in(jax.random.key(cfg.seed), 303)
    res = {}
    for lab, g in (("before", before), ("tuned", after)):
        res[lab] = monte_carlo([name], {name: g}, held, key, chunk=32, n_steps=cfg.n_steps).summary[name]
    return res


def _never():
    return False


def _held_out(cfg, space, obj):
    """(scenario names, Objective, keys, starting gains) of the held-out evaluation."""
    from .objective import Objective, eval_keys
    from .parameterization import to_floats
    names = eval_names(cfg)
    ev = obj if tuple(obj.names) == names and not cfg.monte_carlo else \
        Objective(space, names, n_steps=cfg.n_steps, seed=cfg.seed)
    return names, ev, eval_keys(cfg.seed, cfg.eval_seeds, len(names)), to_floats(space.base_gains())


def prepare(cfg, name, space, obj) -> None:
    """Compile what `finish` runs (the held-out evaluation, the recorded rollouts of the figures)
    by running it once on the starting gains, for a background thread started with the
    optimisation: XLA compiles on one core, so the loop's own compilations leave the other idle,
    and a first run saves the time. Errors are left to `finish`, which runs the same again."""
    try:
        names, ev, keys, before = _held_out(cfg, space, obj)
        ev.evaluate(before, keys)
        if cfg.plots:
            _recorded(name, before, names, ev.tasks, keys[0], space.schedule)
    except Exception:  # noqa: BLE001 -- finish repeats the work and reports it
        pass


def finish(cfg, name, space, obj, start, best, state, files, log=print, should_stop=_never) -> dict | None:
    """Evaluate the starting (Table 2 / --init) and tuned gains on held-out noise seeds in S1
    and S2, or S1-hw and S2-hw when trained on those (`eval_names`), and on held-out Monte Carlo
    scenarios with --monte-carlo; write results.json,
    report.md, gains.json and the plots through `files`; return the results. None, with
    nothing written, when should_stop() turns true between two evaluations."""
    import dcaljax as dj
    from dcaljax.gainsio import atomic_open, save_gains, write_json
    train_names = list(cfg.scenarios) if not cfg.monte_carlo else [f"{cfg.monte_carlo} Monte Carlo scenarios"]
    names, ev, keys, before = _held_out(cfg, space, obj)
    log(f"evaluating on {cfg.eval_seeds} held-out noise seeds x {', '.join(names)}")
    sb = _stats(ev.evaluate(before, keys), names)
    if should_stop():
        return None
    sa = _stats(ev.evaluate(best, keys), names)
    if should_stop():
        return None
    tau_max = float(dj.T3KR().tau_max)
    mc = _mc(cfg, name, before, best) if cfg.monte_carlo else None
    if should_stop():
        return None
    res = dict(controller=name, steps=cfg.steps, tuned=list(space.names), start_gains=before,
               rescued_start=start if state.get("rescued") else None, tuned_gains=best, before=sb, after=sa,
               best_step=state["best_step"], best_loss=state["best_loss"], initial_loss=state["history"][0]["loss"],
               n_rejected=state["n_rejected"], stopped=state["stopped"], elapsed_s=state["elapsed_s"],
               compile_s=state.get("compile_s"), monte_carlo=mc, tau_max=tau_max, method=state.get("method", "adam"),
               per_joint=bool(cfg.per_joint), rollouts=state.get("rollouts"), jacobians=state.get("jacobians"))
    imp = {s: _gain(sb[s]["rmse_tc"], sa[s]["rmse_tc"]) for s in names}
    res["improvement_rmse_tc_pct"] = imp
    res["within_limit"] = all(sa[s]["peak_motor"] is not None and sa[s]["peak_motor"] <= tau_max for s in names)
    if cfg.plots:
        _plots(cfg, name, state, before, best, ev, keys, files, tau_max, train_names, names)
    with atomic_open(files("report.md")) as f:
        f.write(_report_md(cfg, res, train_names))
    save_gains(files("gains.json"), name, best, schedule=space.schedule)
    write_json(files("results.json"), res)
    for s in names:
        log(f"{name} {s}: RMSE_Tc {_fmt(sb[s]['rmse_tc'])} -> {_fmt(sa[s]['rmse_tc'])} mm "
            f"({_fmt(imp[s], 3)} %), peak motor torque {_fmt(sb[s]['peak_motor'])} -> {_fmt(sa[s]['peak_motor'])} N m")
    return res


def _cell(st, k, sd=None):
    if st["diverged"] == st["n"]:
        return "diverged"
    v = _fmt(st[k])
    if sd and st.get(sd) is not None:
        v += f" ± {st[sd]:.2g}"
    if st["diverged"]:
        v += f" ({st['diverged']}/{st['n']} diverged)"
    return v


def method_text(cfg) -> str:
    """How the gains were tuned, in words."""
    m, n = cfg.method, cfg.steps
    pj = (", per joint" if cfg.per_joint else "") + (
        ", scheduled over the task's two phases (empty / carrying)" if getattr(cfg, "schedule", None) else "")
    if m == "adam":
        return (f"Gradient descent (Adam on log-gains{pj}, {cfg.grad}-mode gradients, lr {cfg.lr:g}, "
                f"{n} steps, gradient clipped to norm {cfg.clip:g})")
    if m == "lm":
        return (f"Levenberg-Marquardt on log-gains{pj} (Gauss-Newton curvature from forward-mode Jacobians, "
                f"after a batched random warm-up; {n} iterations)")
    return {"cmaes": f"CMA-ES on log-gains{pj} ({n} generations)",
            "random": f"Random search on log-gains{pj} ({n} batches)"}[m]


def _report_md(cfg, r, train_names) -> str:
    name, sb, sa, tm = r["controller"], r["before"], r["after"], r["tau_max"]
    L = [f"# Tuned gains of {name}", ""]
    L.append(f"{method_text(cfg)} on {', '.join(train_names)}; "
             f"training noise seed {cfg.seed} (common random numbers). Loss = mean RMSE_Tc (mm) + "
             f"{cfg.w_tau:g} x torque-over-limit penalty (limit x (1 - {cfg.tau_margin:g}))"
             + (f" + {cfg.w_tv:g} x chattering penalty" if cfg.w_tv else "") + ".")
    L.append(f"Training loss {r['initial_loss']:.5g} -> {r['best_loss']:.5g} (best step {r['best_step']}); "
             f"{r['n_rejected']} rejected steps; {r.get('rollouts')} rollouts and {r.get('jacobians')} Jacobian passes; "
             f"optimisation {r['elapsed_s']:.0f} s"
             + (f" (first evaluation with compilation {r['compile_s']:.0f} s)" if r.get("compile_s") else "") + ".")
    if r["stopped"]:
        L.append(f"Stopped early: {r['stopped']}.")
    if r["rescued_start"]:
        L.append("The starting gains diverge, so the run started from the most stable of a few perturbations "
                 "of them (see results.json, rescued_start).")
    names = list(sb)  # the held-out scenarios (`eval_names`)
    both = "both" if len(names) == 2 else "all"
    cols = ([f"RMSE_Tc {s} (mm)" for s in names] + [f"RMSE_J {s} (deg)" for s in names]
            + [f"peak torque {s} (N m)" for s in names] + [f"landing {s} (mm)" for s in names])
    L += ["", f"## Before / after on {sb[names[0]]['n']} held-out noise seeds (Table 3 style)", "",
          "Mean ± sd over seeds; peak torque is the maximum over seeds and joints (motor side, "
          f"limit {tm:g} N m); landing error is the mean over throws and seeds.", "",
          "| gains | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for lab, st in (("Table 2" if not cfg.init else "--init", sb), ("tuned", sa)):
        L.append(f"| {lab} | " + " | ".join([_cell(st[s], "rmse_tc", "rmse_tc_sd") for s in names]
                                            + [_cell(st[s], "rmse_j", "rmse_j_sd") for s in names]
                                            + [_cell(st[s], "peak_motor") for s in names]
                                            + [_cell(st[s], "landing") for s in names]) + " |")
    pct = lambda k, s: _fmt(_gain(sb[s][k], sa[s][k]), 3)
    L.append("| improvement (%) | " + " | ".join([pct("rmse_tc", s) for s in names]
                                                 + [pct("rmse_j", s) for s in names] + [""] * (2 * len(names))) + " |")
    ch = lambda st: " / ".join(_cell(st[s], "chatter") for s in names)
    L += ["", f"Chattering (mean |tau_k - tau_k-1| per 0.4 ms step, motor side, N m, {' / '.join(names)}): "
          f"start {ch(sb)}, tuned {ch(sa)}."]
    imp = r["improvement_rmse_tc_pct"]
    ok30 = all(v is not None and v >= 30 for v in imp.values())
    L += ["", f"RMSE_Tc reduced by >= 30 % in {both} {_and(names)}: **{'yes' if ok30 else 'no'}**; tuned peak motor "
          f"torque within {tm:g} N m in {both}: **{'yes' if r['within_limit'] else 'no'}**."]
    if r["monte_carlo"]:
        L += ["", "## Held-out Monte Carlo scenarios", "",
              "| gains | runs | diverged | RMSE_Tc mean / median / p95 (mm) | peak torque p95 / max (N m) |",
              "|---|---|---|---|---|"]
        for lab, s in r["monte_carlo"].items():
            c, p = s["rmse_cartesian_mm"], s["peak_motor_torque_Nm"]
            L.append(f"| {lab} | {s['n_runs']} | {s['n_diverged']} | {_fmt(c['mean'])} / {_fmt(c['median'])} / "
                     f"{_fmt(c['p95'])} | {_fmt(p['p95'])} / {_fmt(p['max'])} |")
    L += ["", "## Gains", "", "| gain | start | tuned | ratio |", "|---|---|---|---|"]
    fmt = lambda x: ", ".join(f"{y:.6g}" for y in np.ravel(x)) if isinstance(x, list) else f"{x:.6g}"
    for k, v in r["start_gains"].items():
        t = r["tuned_gains"][k]
        ratio = np.asarray(t, float) / np.where(np.asarray(v, float) != 0, np.asarray(v, float), math.nan)
        L.append(f"| {k}{'' if k in r['tuned'] else ' (fixed)'} | {fmt(v)} | {fmt(t)} | "
                 f"{', '.join(f'{x:.3g}' for x in np.ravel(ratio))} |")
    load = "load_schedule" if getattr(cfg, "schedule", None) else "load_gains"
    L += ["", f"Files: gains.json (load with dcaljax.gainsio.{load}), history.csv, results.json"
          + (", loss.png, errors.png" if cfg.plots else "") + ".", ""]
    return "\n".join(L)


def write_comparison(cfg, results: dict, files):
    """comparison.md: every law before / after tuning; which law wins once all are tuned."""
    names = eval_names(cfg)
    sl = " / ".join(names)
    L = ["# Every law tuned the same way", "",
         f"{method_text(cfg)} each, same loss, training and held-out seeds.", "",
         "RMSE_Tc in mm (mean over held-out seeds); chattering = mean |tau_k - tau_k-1| per step (motor side, "
         "N m), which the loss also penalises, so the training loss is the tuner's own ranking.", "",
         "| law | " + " | ".join([f"RMSE_Tc {s} Table 2" for s in names] + [f"RMSE_Tc {s} tuned" for s in names])
         + f" | peak torque tuned {sl} (N m) | chattering tuned {sl} | training loss tuned | within limit |",
         "|---" * (2 * len(names) + 5) + "|"]
    score = {}
    for name, r in results.items():
        b, a = r["before"], r["after"]
        L.append(f"| {name} | " + " | ".join([_cell(b[s], "rmse_tc") for s in names] + [_cell(a[s], "rmse_tc")
                                                                                       for s in names])
                 + f" | {' / '.join(_fmt(a[s]['peak_motor']) for s in names)} "
                 f"| {' / '.join(_fmt(a[s].get('chatter'), 3) for s in names)} | {_fmt(r['best_loss'])} "
                 f"| {'yes' if r['within_limit'] else 'no'} |")
        vals = [a[s]["rmse_tc"] for s in names]
        if r["within_limit"] and all(v is not None for v in vals):
            score[name] = float(np.mean(vals))
    L.append("")
    if score:
        win = min(score, key=score.get)
        order = ", ".join(f"{k} {v:.4g} mm" for k, v in sorted(score.items(), key=lambda kv: kv[1]))
        L.append(f"Mean tuned RMSE_Tc over {_and(names)} (laws within the torque limit): {order}.")
        L.append(f"Once every law is tuned, **{win}** has the lowest error"
                 + (" (RDCAL-AG still wins)." if win == "rdcal_ag" else " (RDCAL-AG does not win)."))
        loss = {k: r["best_loss"] for k, r in results.items() if k in score}
        L.append(f"Lowest training loss (RMSE_Tc + penalties): **{min(loss, key=loss.get)}**.")
    else:
        L.append(f"No tuned law stays within the torque limit in {'both' if len(names) == 2 else 'all'} scenarios.")
    from dcaljax.gainsio import atomic_open
    with atomic_open(files("comparison.md")) as f:
        f.write("\n".join(L) + "\n")
