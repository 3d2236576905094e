"""What a tuning run writes about a law: report.md (Table 3 style), gains.json, results.json,
and comparison.md across laws. Nothing is computed here (tune/evaluate.py does): files are
written through `files(name) -> path` (the output folder's `path_of`, which records them in its
manifest); `cfg` is a `tune.config.Config`."""

from __future__ import annotations

import math

import numpy as np

from dcaljax.files.gains_file import atomic_open, save_gains, write_json
from dcaljax.sim.step import knots_of

from .evaluate import gain_pct


def _and(names) -> str:
    """'S1 and S2', 'S1, S2, S1-hw and S2-hw'; a single name alone."""
    return names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]


def _fmt(v, nd=4):
    return "n/a" if v is None or not np.isfinite(v) else f"{v:.{nd}g}"


def write_law(cfg, res, files, train_names, schedule=None):
    """report.md, gains.json (the tuned gains, with their `schedule`) and results.json of one law."""
    with atomic_open(files("report.md")) as f:
        f.write(_report_md(cfg, res, train_names))
    save_gains(files("gains.json"), res["controller"], res["tuned_gains"], schedule=schedule)
    write_json(files("results.json"), res)


def result_lines(res) -> list:
    """One line per held-out scenario: RMSE_Tc and peak torque before -> after; then, after a
    hardware run, the held-out Monte Carlo of the tuned gains against Table 2 with K x 0.1."""
    sb, sa, imp = res["before"], res["after"], res["improvement_rmse_tc_pct"]
    lines = [
        f"{res['controller']} {s}: RMSE_Tc {_fmt(sb[s]['rmse_tc'])} -> {_fmt(sa[s]['rmse_tc'])} mm "
        f"({_fmt(imp[s], 3)} %), peak motor torque {_fmt(sb[s]['peak_motor'])} -> {_fmt(sa[s]['peak_motor'])} N m"
        for s in sb
    ]
    v = res.get("validation")
    if v:
        t, ref = v["sets"]["tuned"], v["sets"]["table2_k01"]
        lines.append(
            f"{res['controller']}: {t['n']} held-out hardware draws: {t['n_diverged']} diverged, "
            f"{100 * t['within_limit']:.1f} % within the torque limit, RMSE_Tc mean {_fmt(t['rmse_tc_mean'])} mm "
            f"(Table 2 with K x 0.1: {_fmt(ref['rmse_tc_mean'])} mm); report.md has the margins"
        )
    mj = (v or {}).get("mujoco")
    if mj:
        t, ref = mj["sets"]["tuned"], mj["sets"]["table2_k01"]
        lines.append(
            f"{res['controller']}: the same draws on the MuJoCo robot ({mj['masses']} masses): {t['n_diverged']} "
            f"diverged, {100 * t['within_limit']:.1f} % within the torque limit, RMSE_Tc mean {_fmt(t['rmse_tc_mean'])} "
            f"mm (Table 2 with K x 0.1: {_fmt(ref['rmse_tc_mean'])} mm)"
        )
    return lines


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
    sched = {"carry": ", scheduled over the task's two phases (empty / carrying)", None: ""}
    pj = (", per joint" if cfg.per_joint else "") + sched.get(
        cfg.schedule, f", scheduled in time through {knots_of(cfg.schedule)} knots over the task"
    )
    if m == "adam":
        return (
            f"Gradient descent (Adam on log-gains{pj}, {cfg.grad}-mode gradients, lr {cfg.lr:g}, "
            f"{n} steps, gradient clipped to norm {cfg.clip:g})"
        )
    if m == "lm":
        return (
            f"Levenberg-Marquardt on log-gains{pj} (Gauss-Newton curvature from forward-mode Jacobians, "
            f"after a batched random warm-up; {n} iterations)"
        )
    return {
        "cmaes": f"CMA-ES on log-gains{pj} ({n} generations)",
        "random": f"Random search on log-gains{pj} ({n} batches)",
    }[m]


def _report_md(cfg, r, train_names) -> str:
    L = _summary_md(cfg, r, train_names) + _before_after_md(cfg, r) + _monte_carlo_md(r)
    if r.get("validation"):
        L += _validation_md(r["validation"], r["targets"], r["tau_max"], list(r["before"]))
    return "\n".join(L + _gains_md(cfg, r))


def _summary_md(cfg, r, train_names) -> list:
    """The title, the method and loss, the training run."""
    L = [f"# Tuned gains of {r['controller']}", ""]
    L.append(
        f"{method_text(cfg)} on {', '.join(train_names)}; "
        f"training noise seed {cfg.seed} (common random numbers). Loss = {_risk_text(cfg)} of RMSE_Tc (mm) + "
        f"{cfg.w_tau:g} x torque-over-limit penalty (limit x (1 - {cfg.tau_margin:g}))"
        + (f" + {cfg.w_tv:g} x chattering penalty" if cfg.w_tv else "")
        + " over the scenarios"
        + (
            "; the peak motor torque of every training scenario within the limit (a constraint: a step that "
            "leaves it is refused)"
            if cfg.constrain_torque and not cfg.torque_residual
            else ""
        )
        + (
            f"; the torque limit as residuals: {cfg.torque_residual:g} x sum over every training scenario and "
            "joint of ((peak - 0.98 limit)+ / limit)^2"
            if cfg.torque_residual
            else ""
        )
        + "."
    )
    L.append(
        f"Training loss {r['initial_loss']:.5g} -> {r['best_loss']:.5g} (best step {r['best_step']}); "
        f"{r['n_rejected']} rejected steps; {r.get('rollouts')} rollouts and {r.get('jacobians')} Jacobian passes; "
        f"optimisation {r['elapsed_s']:.0f} s"
        + (f" (first evaluation with compilation {r['compile_s']:.0f} s)" if r.get("compile_s") else "")
        + "."
    )
    if r["stopped"]:
        L.append(f"Stopped early: {r['stopped']}.")
    if r["rescued_start"]:
        why = f" ({r['rescued_why']})" if r.get("rescued_why") else ""
        L.append(
            f"The starting gains give an infinite loss{why}, so the run started from the nearest of a few "
            'perturbations of them with a finite loss (the "start" below; results.json, rescued_start).'
        )
    return L


def _start_label(cfg, r) -> str:
    """The start's row label: --init, Table 2 (K x 0.1 on the hardware plant), or the rescued start."""
    base = "--init" if cfg.init else ("Table 2, K x 0.1" if cfg.plant == "hw" else "Table 2")
    if r["rescued_start"]:  # the gains of the row are the rescued start's, not those named
        return f"start (rescued from {base})"
    return "--init" if cfg.init else f"start ({base})" if cfg.plant == "hw" else base


def _before_after_md(cfg, r) -> list:
    """Table 3 style: the start and tuned gains on the held-out noise seeds."""
    sb, sa, tm = r["before"], r["after"], r["tau_max"]
    L = []
    names = list(sb)  # the held-out scenarios (`setup.eval_names`)
    both = "both" if len(names) == 2 else "all" if len(names) > 2 else ""
    cols = (
        [f"RMSE_Tc {s} (mm)" for s in names]
        + [f"RMSE_J {s} (deg)" for s in names]
        + [f"peak torque {s} (N m)" for s in names]
        + [f"landing {s} (mm)" for s in names]
    )
    L += [
        "",
        f"## Before / after on {sb[names[0]]['n']} held-out noise seeds (Table 3 style)",
        "",
        "Mean ± sd over seeds; peak torque is the maximum over seeds and joints (motor side, "
        f"limit {tm:g} N m); landing error is the mean over throws and seeds.",
        "",
        "| gains | " + " | ".join(cols) + " |",
        "|---" * (len(cols) + 1) + "|",
    ]
    start = _start_label(cfg, r)
    for lab, st in ((start, sb), ("tuned", sa)):
        L.append(
            f"| {lab} | "
            + " | ".join(
                [_cell(st[s], "rmse_tc", "rmse_tc_sd") for s in names]
                + [_cell(st[s], "rmse_j", "rmse_j_sd") for s in names]
                + [_cell(st[s], "peak_motor") for s in names]
                + [_cell(st[s], "landing") for s in names]
            )
            + " |"
        )
    pct = lambda k, s: _fmt(gain_pct(sb[s][k], sa[s][k]), 3)
    L.append(
        "| improvement (%) | "
        + " | ".join([pct("rmse_tc", s) for s in names] + [pct("rmse_j", s) for s in names] + [""] * (2 * len(names)))
        + " |"
    )
    ch = lambda st: " / ".join(_cell(st[s], "chatter") for s in names)
    L += [
        "",
        f"Chattering (mean |tau_k - tau_k-1| per 0.4 ms step, motor side, N m, {' / '.join(names)}): "
        f"start {ch(sb)}, tuned {ch(sa)}.",
    ]
    imp = r["improvement_rmse_tc_pct"]
    ok30 = all(v is not None and v >= 30 for v in imp.values())
    L += [
        "",
        f"RMSE_Tc reduced by >= 30 % in {f'{both} ' if both else ''}{_and(names)}: **{'yes' if ok30 else 'no'}**; "
        f"tuned peak motor torque within {tm:g} N m in {both or names[0]}: "
        f"**{'yes' if r['within_limit'] else 'no'}**.",
    ]
    return L


def _monte_carlo_md(r) -> list:
    """The held-out Monte Carlo scenarios of --monte-carlo (none: [])."""
    L = []
    if r["monte_carlo"]:
        L += [
            "",
            "## Held-out Monte Carlo scenarios",
            "",
            "| gains | runs | diverged | RMSE_Tc mean / median / p95 (mm) | peak torque p95 / max (N m) |",
            "|---|---|---|---|---|",
        ]
        for lab, s in r["monte_carlo"].items():
            c, p = s["rmse_cartesian_mm"], s["peak_motor_torque_Nm"]
            L.append(
                f"| {lab} | {s['n_runs']} | {s['n_diverged']} | {_fmt(c['mean'])} / {_fmt(c['median'])} / "
                f"{_fmt(c['p95'])} | {_fmt(p['p95'])} / {_fmt(p['max'])} |"
            )
    return L


def _gains_md(cfg, r) -> list:
    """The gains, start and tuned, and the files of the folder."""
    L = []
    L += ["", "## Gains", "", "| gain | start | tuned | ratio |", "|---|---|---|---|"]
    fmt = lambda x: ", ".join(f"{y:.6g}" for y in np.ravel(x)) if isinstance(x, list) else f"{x:.6g}"
    for k, v in r["start_gains"].items():
        t = r["tuned_gains"][k]
        ratio = np.asarray(t, float) / np.where(np.asarray(v, float) != 0, np.asarray(v, float), math.nan)
        L.append(
            f"| {k}{'' if k in r['tuned'] else ' (fixed)'} | {fmt(v)} | {fmt(t)} | "
            f"{', '.join(f'{x:.3g}' for x in np.ravel(ratio))} |"
        )
    load = "load_schedule" if cfg.schedule else "load_gains"
    L += [
        "",
        f"Files: gains.json (load with dcaljax.files.gains_file.{load}), history.csv, results.json"
        + (", loss.png, errors.png" if cfg.plots else "")
        + ".",
        "",
    ]
    return L


def _risk_text(cfg) -> str:
    r = cfg.risk
    return "mean" if r == "mean" else "max" if r == "max" else f"CVaR (mean of the worst {r.split(':')[1]} fraction)"


def _nominal_delay(v) -> str:
    """', nominal D' (or 'D1 / D2') of the validated nominal scenarios ('' for a results file without it)."""
    d = v.get("nominal_delay")
    return f", nominal {' / '.join(map(str, d))}" if d else ""


def _validation_md(v, targets, tm, nominal) -> list:
    """The held-out hardware Monte Carlo and margins table of report.md (margins about the
    `nominal` scenarios: S1-hw and S2-hw, or a scenario file's)."""
    f = lambda x, d=4: "n/a" if x is None else f"{x:.{d}g}"
    L = [
        "",
        f"## Held-out hardware Monte Carlo ({v['n']} draws, seed {v['seed']}, a stream training never sees)",
        "",
        "RMSE_Tc over the draws that did not diverge (measured: through FK of the measured joints, what a real robot "
        "reports); within the limit: draws stable with the peak motor torque "
        f"<= {tm:g} N m. Margins by bisection on {_and(nominal)}, one change at a time: the largest delay "
        f"(samples{_nominal_delay(v)}), the lowest joint-stiffness ratio, the scale interval of every feedback gain "
        "(0.05, 1/16 and 16 are the ends of the search: stable there).",
        "",
        "| gains | diverged | RMSE_Tc mean / p95 / max (mm) | measured mean (mm) | p95 / mean | within the limit "
        "| peak max (N m) | delay margin | stiffness ratio | feedback scale |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---|",
    ]
    for lab, s in v["sets"].items():
        m = v["margins"][lab]
        L.append(
            f"| {lab} | {s['n_diverged']}/{s['n']} | {f(s['rmse_tc_mean'])} / {f(s['rmse_tc_p95'])} / "
            f"{f(s['rmse_tc_max'])} | {f(s.get('rmse_tc_measured_mean'))} | {f(s['p95_over_mean'], 3)} | "
            f"{100 * s['within_limit']:.1f} % | "
            f"{f(s['peak_motor_max'], 3)} | {m['delay']} | {f(m['stiffness'], 3)} | "
            f"[{f(m['alpha_lo'], 3)}, {f(m['alpha_hi'], 3)}] |"
        )
    L += ["", "Targets: " + "; ".join(f"{k} **{'yes' if ok else 'no'}**" for k, ok in targets.items()) + "."]
    return L + _mujoco_md(v, tm)


def _mujoco_md(v, tm) -> list:
    """The validation's draws on the MuJoCo robot beside dcaljax's plant ([] without them)."""
    mj = v.get("mujoco")
    if not mj:
        return []
    f = lambda x, d=4: "n/a" if x is None else f"{x:.{d}g}"
    ratio = lambda a, b: "n/a" if a is None or not b else f"{a / b:.3f}"
    L = [
        "",
        f"## The same draws on the MuJoCo robot ({mj['masses']} masses)",
        "",
        "An engine nobody here wrote (docs/MODEL.md, *MuJoCo plant*): the same laws, reference, sensor, delay and "
        "current loop, MuJoCo's multibody and elastic-joint dynamics. RMSE_Tc of the true platform and through FK of "
        "the measured joints (what a real robot reports); ratio: MuJoCo's mean over dcaljax's on the same draws.",
        "",
        "| gains | diverged | RMSE_Tc mean / p95 / max (mm) | measured mean (mm) | within the limit | peak max (N m) "
        "| MuJoCo / dcaljax mean |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for lab, s in mj["sets"].items():
        ref = v["sets"][lab]["rmse_tc_mean"]
        L.append(
            f"| {lab} | {s['n_diverged']}/{s['n']} | {f(s['rmse_tc_mean'])} / {f(s['rmse_tc_p95'])} / "
            f"{f(s['rmse_tc_max'])} | {f(s.get('rmse_tc_measured_mean'))} | {100 * s['within_limit']:.1f} % | "
            f"{f(s['peak_motor_max'], 3)} | {ratio(s['rmse_tc_mean'], ref)} |"
        )
    return L + ["", f"Within the limit: stable with the peak motor torque <= {tm:g} N m."]


def write_comparison(cfg, results: dict, files):
    """comparison.md: every law before / after tuning; which law wins once all are tuned."""
    names = list(next(iter(results.values()))["before"])  # the held-out scenarios, the same for every law
    sl = " / ".join(names)
    L = [
        "# Every law tuned the same way",
        "",
        f"{method_text(cfg)} each, same loss, training and held-out seeds.",
        "",
        "RMSE_Tc in mm (mean over held-out seeds); chattering = mean |tau_k - tau_k-1| per step (motor side, "
        "N m), which the loss also penalises, so the training loss is the tuner's own ranking.",
        "",
        "| law | "
        + " | ".join([f"RMSE_Tc {s} Table 2" for s in names] + [f"RMSE_Tc {s} tuned" for s in names])
        + f" | peak torque tuned {sl} (N m) | chattering tuned {sl} | training loss tuned | within limit |",
        "|---" * (2 * len(names) + 5) + "|",
    ]
    score = {}
    for name, r in results.items():
        b, a = r["before"], r["after"]
        L.append(
            f"| {name} | "
            + " | ".join([_cell(b[s], "rmse_tc") for s in names] + [_cell(a[s], "rmse_tc") for s in names])
            + f" | {' / '.join(_fmt(a[s]['peak_motor']) for s in names)} "
            f"| {' / '.join(_fmt(a[s].get('chatter'), 3) for s in names)} | {_fmt(r['best_loss'])} "
            f"| {'yes' if r['within_limit'] else 'no'} |"
        )
        vals = [a[s]["rmse_tc"] for s in names]
        if r["within_limit"] and all(v is not None for v in vals):
            score[name] = float(np.mean(vals))
    L.append("")
    if score:
        win = min(score, key=score.get)
        order = ", ".join(f"{k} {v:.4g} mm" for k, v in sorted(score.items(), key=lambda kv: kv[1]))
        L.append(f"Mean tuned RMSE_Tc over {_and(names)} (laws within the torque limit): {order}.")
        L.append(
            f"Once every law is tuned, **{win}** has the lowest error"
            + (" (RDCAL-AG still wins)." if win == "rdcal_ag" else " (RDCAL-AG does not win).")
        )
        loss = {k: r["best_loss"] for k, r in results.items() if k in score}
        L.append(f"Lowest training loss (RMSE_Tc + penalties): **{min(loss, key=loss.get)}**.")
    else:
        L.append(f"No tuned law stays within the torque limit in {'both' if len(names) == 2 else 'all'} scenarios.")
    with atomic_open(files("comparison.md")) as f:
        f.write("\n".join(L) + "\n")
