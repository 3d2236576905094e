"""The outputs of `python -m tune.identify`: the identified scenario file, results.json, report.md."""

from __future__ import annotations

import time

import numpy as np

from dcaljax.studies import identification as idf

CORR_SHOWN = 0.9  # report.md lists the pairs correlated beyond this (results.json has the whole matrix)
MISFIT = 3.0  # a residual beyond this x the noise floor: the model does not reproduce the logs (fits of its own plant: 1.2-1.4)


def forward_time(pr, repeats=2) -> float:
    """Seconds of one compiled forward rollout of `pr`'s closed loop (the best of `repeats`): the
    unit the fit's time is measured in, under the same load."""
    p = {
        k: v
        for k, v in idf.from_x(
            idf.to_x(idf.initial(list(idf.spec(pr.sc))), list(idf.spec(pr.sc))), list(idf.spec(pr.sc))
        ).items()
    }
    d = 1 if pr.sc.delay_steps is not None else None
    idf.simulate_measured(pr, p, d).block_until_ready()
    best = np.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        idf.simulate_measured(pr, p, d).block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return best


def identified_plant(logs, prs, fit, names, stats):
    """(robot, scenario, not identified): the first log's robot and scenario with the fitted
    values; an unidentified parameter keeps the nominal value (`identify.initial`); the
    controller-side fields stay the log's, I_arm_error re-expressed on the fitted plant so that
    `simulate` runs the log's controller model on it; noise_std the estimated level."""
    import jax.numpy as jnp

    from dcaljax.studies.closed_loop import plant_inertia

    pf = {k: np.array(v) for k, v in idf.from_x(fit.x, names).items()}
    nominal = idf.initial(names)
    lost = []
    for lab, s in stats["params"].items():
        if not s["identified"]:
            lost.append(lab)
            k, _, i = lab.partition("[")
            if i:
                pf[k][int(i[:-1])] = nominal[k][int(i[:-1])]
            else:
                pf[k] = nominal[k]
    sc_log = logs[0][2]
    robot, sc = idf.plant(prs[0].robot, sc_log, {k: jnp.asarray(v) for k, v in pf.items()}, fit.delay)
    sc = sc._replace(
        noise_std=jnp.asarray(stats["noise_std_rad"]),
        I_arm_error=jnp.asarray(prs[0].I_hat / float(plant_inertia(robot, sc)) - 1),
    )
    robot = robot.replace(I_r=float(robot.I_r))
    return robot, sc, lost


def _fmt(v):
    return f"{v:.6g}"


def misfit_note(ratio: float) -> str:
    """The warning report.md adds where the residual is over MISFIT x the noise floor ("" below)."""
    if not ratio > MISFIT:
        return ""
    return (
        f" **The model does not reproduce these logs** (over {MISFIT:g} x the noise floor; a fit of the"
        " model's own plant reaches 1.2-1.4 x): its structure lacks some of the robot's dynamics and the"
        " fitted values stand in for them, so they may be far from the robot's. It can still predict these"
        " runs; gains tuned on it must be judged on the robot (docs/RESULTS.md section 11: on the MuJoCo"
        " robot, at 12.9 x, they were worse than the default's)."
    )


def report_md(logs, fit, profile, times, stats, lost) -> str:
    """report.md: the table of parameters, the delay profile, the residual against the noise floor."""
    L = [
        "# Plant identification (`python -m tune.identify`)",
        "",
        "Logs: " + ", ".join(f"`{p}` ({lg.header['controller']}, {lg.t.shape[0]} samples)" for p, lg, _ in logs),
        "",
        "| parameter | fitted | 95 % interval |",
        "|---|---:|---|",
    ]
    for lab, s in stats["params"].items():
        if s["identified"]:
            L.append(f"| {lab} | {_fmt(s['value'])} | [{_fmt(s['ci95'][0])}, {_fmt(s['ci95'][1])}] |")
        else:
            L.append(
                f"| {lab} | not identified | the logs do not determine it (the scenario file keeps its nominal value) |"
            )
    if profile:
        L += [
            "",
            "Delay (control periods), chosen by the lowest cost of a short fit on the logs' first samples:",
            "",
            "| delay | cost |",
            "|---:|---:|",
        ]
        L += [f"| {d}{' (chosen)' if d == fit.delay else ''} | {_fmt(c)} |" for d, c in profile.items()]
    L += [
        "",
        f"Residual RMS {stats['residual_rms_rad']:.4g} rad against the noise floor "
        f"{stats['noise_std_rad']:.4g} rad (the residual's white part): "
        f"ratio {stats['residual_over_noise']:.4f}." + misfit_note(stats["residual_over_noise"]),
        f"Cost {stats['cost']:.6g} over {stats['n_residuals']} residuals, {stats['iterations']} iterations.",
        f"Time: compilation {times['compile_s']:.1f} s; fit {times['fit_s']:.1f} s = "
        f"{times['fit_over_forward']:.0f} forward rollouts of {times['forward_s']:.3f} s each.",
        "",
    ]
    labs, C = stats["correlation"]["labels"], stats["correlation"]["matrix"]
    pairs = [
        (labs[i], labs[j], C[i][j])
        for i in range(len(labs))
        for j in range(i)
        if C[i][j] is not None and abs(C[i][j]) > CORR_SHOWN
    ]
    L.append(
        f"Correlations beyond {CORR_SHOWN} (results.json has the whole matrix): "
        + (", ".join(f"{a} ~ {b} {c:+.3f}" for a, b, c in pairs) if pairs else "none")
        + "."
    )
    if lost:
        L.append(f"Not identified: {', '.join(lost)}.")
    return "\n".join(L) + "\n"


def outputs(out, a, logs, prs, fit, names, profile, times, stats) -> str:
    """Write scenario.json, results.json, report.md into the output folder; return report.md's text.
    Both JSON files hold the run's provenance (versions, commit, devices, the options)."""
    from dcaljax import cli
    from dcaljax.files.scenario_file import save_scenario

    robot, sc, lost = identified_plant(logs, prs, fit, names, stats)
    options = dict(starts=a.starts, iters=a.iters, delays=a.delays, prefix=a.prefix, seed=a.seed)
    prov = cli.provenance(dict(logs=list(a.log), **options))
    save_scenario(
        out.path_of("scenario.json"),
        sc,
        robot,
        source={"program": "tune.identify", "logs": list(a.log)},
        not_identified=lost,
        provenance=prov,
    )
    out.write_json(
        "results.json",
        dict(
            stats,
            delay=fit.delay,
            delay_profile={str(k): v for k, v in profile.items()},
            times=times,
            logs=list(a.log),
            not_identified=lost,
            options=options,
            provenance=prov,
        ),
    )
    text = report_md(logs, fit, profile, times, stats, lost)
    with out.open("report.md") as f:
        f.write(text)
    return text
