"""Reproduce the paper's Table 3 and Figs. 2-11: `python -m dcaljax.paper`.

Runs the four laws on S1 and S2 over several noise seeds (mean ± std), prints Table 3
beside the paper's values, writes it as JSON and draws the figures as PNGs.
Diverged runs are reported as such, never averaged into a number.
"""
from __future__ import annotations

import argparse
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from . import controllers as ctl
from . import plots
from .gainsio import check_out_folder, load_gains, write_json
from .metrics import landing_error, peak_torque, rmse_cartesian, rmse_joint
from .robot import T3KR
from .scenarios import NAMES as SCENARIOS
from .scenarios import scenario
from .simulation import simulate
from .trajectory import default_horizon, pick_and_throw

LAWS = ("dcal", "arise", "rdcal_ag", "dcal_sliding")
LABELS = {"dcal": "Standard DCAL", "arise": "Adaptive RISE", "rdcal_ag": "Proposed RDCAL-AG",
          "dcal_sliding": "DCAL + sliding"}
# Table 3 of the paper: RMSE_Tc (mm) and RMSE_J (deg) for S1, S2.
PAPER = {"dcal": {"tc": (0.0981, 0.1252), "j": (0.0136, 0.0149)},
         "arise": {"tc": (0.0888, 0.0877), "j": (0.0090, 0.0101)},
         "rdcal_ag": {"tc": (0.0545, 0.0629), "j": (0.0073, 0.0074)}}
SEED0 = 1000  # evaluation noise seeds SEED0, SEED0+1, ... (the tests use small seeds)


def study_gains(laws, gains=None, k_scale=1.0):
    """Gains of each law: from `gains` (tuned files) or Table 2, with the adaptation gain K times k_scale."""
    out = {}
    for law in laws:
        g = dict((gains or {}).get(law, ctl.paper_gains(law)))
        g["K"] = g["K"] * k_scale
        out[law] = g
    return out


def run_study(robot, laws, scen_names, n_seeds, gains, log=print, record=True):
    """Simulate every (law, scenario) on n_seeds noise seeds with gains[law]; return (results,
    the recorded rollouts of the first seed for the figures, empty unless `record`)."""
    results, rollouts = {}, {}
    n = default_horizon()
    keys = jax.random.split(jax.random.key(SEED0), n_seeds)
    for sn in scen_names:
        sc = scenario(sn)
        task = pick_and_throw(sc.a_max, robot, n_steps=n)
        for law in laws:
            g = gains[law]
            t0 = time.time()
            lean = jax.vmap(lambda k: simulate(robot, law, g, sc, k, task, record=False))(keys)
            tc, tj = np.asarray(rmse_cartesian(lean)), np.asarray(rmse_joint(lean))
            div = np.asarray(lean.diverged)
            pk = np.asarray(jax.vmap(peak_torque)(lean))
            land = np.asarray(jax.vmap(landing_error)(lean))
            ok = ~div
            stat = lambda a: ([float(np.mean(a[ok])), float(np.std(a[ok]))] if ok.any() else None)
            results.setdefault(law, {})[sn] = {
                "rmse_tc_mm": stat(tc), "rmse_j_deg": stat(tj), "diverged": int(div.sum()), "seeds": n_seeds,
                "peak_motor_torque_Nm": float(np.max(pk[ok])) if ok.any() else None,
                "landing_error_mm": stat(land.mean(1)) if ok.any() else None}
            if record:
                rollouts[(law, sn)] = simulate(robot, law, g, sc, keys[0], task)
            log(f"  {sn} {law:13s} {time.time() - t0:6.1f} s  " + _fmt(results[law][sn], "rmse_tc_mm") + " mm")
    return results, rollouts


def _fmt(r, key, digits=4):
    if r[key] is None:
        return f"diverged ({r['diverged']}/{r['seeds']})"
    m, s = r[key]
    extra = f" [{r['diverged']} diverged]" if r["diverged"] else ""
    return f"{m:.{digits}f} ± {s:.{digits}f}{extra}"


def _improvement(res, a, b, key, sn):
    ra, rb = res.get(a, {}).get(sn), res.get(b, {}).get(sn)
    if not ra or not rb or ra[key] is None or rb[key] is None:
        return "n/a"
    return f"{100 * (1 - ra[key][0] / rb[key][0]):.1f} %"


def table3(res, scen_names) -> str:
    """Markdown Table 3: ours (mean ± std over seeds) beside the paper's values."""
    cols = [f"RMSE_Tc {s} [mm]" for s in scen_names] + [f"RMSE_J {s} [deg]" for s in scen_names]
    lines = ["| law | " + " | ".join(f"{c} ours | paper" for c in cols) + " |",
             "|---|" + "---|---|" * len(cols)]
    idx = {"S1": 0, "S2": 1}
    for law in res:
        cells = []
        for key, pk in (("rmse_tc_mm", "tc"), ("rmse_j_deg", "j")):
            for sn in scen_names:
                paper = PAPER.get(law, {}).get(pk)
                cells.append(_fmt(res[law][sn], key) + " | " + (f"{paper[idx[sn]]:.4f}" if paper else "—"))
        lines.append(f"| {LABELS[law]} | " + " | ".join(cells) + " |")
    paper_imp = {("rdcal_ag", "dcal"): {"tc": (44.4, 49.7), "j": (46.3, 50.3)},
                 ("rdcal_ag", "arise"): {"tc": (38.6, 28.3), "j": (18.8, 26.7)}}
    for (a, b), pv in paper_imp.items():
        cells = []
        for key, pk in (("rmse_tc_mm", "tc"), ("rmse_j_deg", "j")):
            for sn in scen_names:
                cells.append(_improvement(res, a, b, key, sn) + f" | {pv[pk][idx[sn]]:.1f} %")
        lines.append(f"| Improvement w.r.t. {LABELS[b].split()[-1]} | " + " | ".join(cells) + " |")
    if "dcal_sliding" in res:
        for sn in scen_names:
            lines.append(f"\nFig. 11 ({sn}): DCAL + sliding improves DCAL by "
                         f"{_improvement(res, 'dcal_sliding', 'dcal', 'rmse_tc_mm', sn)} (paper, S2: 8 %); RDCAL-AG "
                         f"improves DCAL + sliding by {_improvement(res, 'rdcal_ag', 'dcal_sliding', 'rmse_tc_mm', sn)}"
                         " (paper, S2: 46 %).")
    return "\n".join(lines)


def torque_table(res, scen_names, limit=T3KR.tau_max) -> str:
    """Markdown table of peak motor torques (against the motor-side `limit`, N m) and landing errors."""
    lines = ["| law | " + " | ".join(f"peak motor torque {s} [N m]" for s in scen_names) + " | landing error "
             + " | ".join(scen_names) + " [mm] |", "|---|" + "---|" * (2 * len(scen_names))]
    for law in res:
        pk = [res[law][s]["peak_motor_torque_Nm"] for s in scen_names]
        ld = [res[law][s]["landing_error_mm"] for s in scen_names]
        lines.append(f"| {LABELS[law]} | " + " | ".join("diverged" if p is None else
                                                          f"{p:.1f} ({'within' if p <= limit else 'ABOVE'} {limit:g})"
                                                          for p in pk)
                     + " | " + " | ".join("—" if d is None else f"{d[0]:.1f}" for d in ld) + " |")
    return "\n".join(lines)


def draw_figures(robot, rollouts, scen_names, out_dir, laws):
    paths = [os.path.join(out_dir, "fig2_task.png")]
    plots.plot_task(pick_and_throw(scenario(scen_names[0]).a_max, robot, n_steps=default_horizon()), paths[0])
    fig = {"S1": (3, 4, 5, 6), "S2": (7, 8, 9, 10)}
    main = [law for law in ("dcal", "arise", "rdcal_ag") if law in laws]
    for sn in scen_names:
        e, m, g, t = fig[sn]
        runs = {LABELS[law]: rollouts[(law, sn)] for law in main}
        paths.append(plots.plot_cartesian_errors(runs, os.path.join(out_dir, f"fig{e}_errors_{sn}.png"),
                                                 f"{sn}: Cartesian tracking errors"))
        paths.append(plots.plot_mass(runs, os.path.join(out_dir, f"fig{m}_mass_{sn}.png"), f"{sn}: estimated mass"))
        if "rdcal_ag" in laws:
            paths.append(plots.plot_gains(rollouts[("rdcal_ag", sn)], os.path.join(out_dir, f"fig{g}_gains_{sn}.png"),
                                          f"{sn}: adaptive gains of RDCAL-AG"))
        paths.append(plots.plot_torques(runs, os.path.join(out_dir, f"fig{t}_torques_{sn}.png"),
                                        f"{sn}: motor torques", float(robot.tau_max)))
    if "S2" in scen_names and {"dcal", "dcal_sliding", "rdcal_ag"} <= set(laws):
        runs = {LABELS[law]: rollouts[(law, "S2")] for law in ("dcal", "dcal_sliding", "rdcal_ag")}
        paths.append(plots.plot_cartesian_errors(runs, os.path.join(out_dir, "fig11_sliding_S2.png"),
                                                 "S2: DCAL, DCAL + sliding term, RDCAL-AG"))
    return paths


def _fail(msg):
    print(f"error: {msg}", file=sys.stderr)
    raise SystemExit(2)


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m dcaljax.paper", description=__doc__.splitlines()[0])
    p.add_argument("--scenarios", default="S1,S2")
    p.add_argument("--controllers", default=",".join(LAWS))
    p.add_argument("--seeds", type=int, default=3, help="noise seeds per (law, scenario)")
    p.add_argument("--out", default="out/paper", help="folder for the figures and the JSON")
    p.add_argument("--json", default=None, help="Table 3 as JSON (default OUT/table3.json)")
    p.add_argument("--gains", action="append", default=[], help="gains.json from tune.optimize (repeatable)")
    p.add_argument("--k-scale", type=float, default=1.0,
                   help="multiply every law's adaptation gain K (a deviation from Table 2; docs/RESULTS.md)")
    p.add_argument("--no-figures", action="store_true")
    a = p.parse_args(argv)
    scen = [s.strip() for s in a.scenarios.split(",") if s.strip()]
    laws = [c.strip() for c in a.controllers.split(",") if c.strip()]
    for s in scen:
        if s not in SCENARIOS:
            _fail(f"unknown scenario {s!r}; choose from {', '.join(SCENARIOS)}")
    for c in laws:
        if c not in ctl.NAMES:
            _fail(f"unknown controller {c!r}; choose from {', '.join(ctl.NAMES)}")
    if not scen or not laws:
        _fail("empty scenario or controller list")
    if a.seeds < 1:
        _fail("--seeds must be >= 1")
    if not (np.isfinite(a.k_scale) and a.k_scale > 0):
        _fail(f"--k-scale must be finite and positive, got {a.k_scale}")
    gains = {}
    for path in a.gains:
        try:
            name, g = load_gains(path)
        except ValueError as e:  # it names the file
            _fail(str(e))
        gains[name] = g
    try:
        check_out_folder(a.out)
    except ValueError as e:
        _fail(str(e))
    os.makedirs(a.out, exist_ok=True)

    robot = T3KR()
    print(f"dcaljax paper reproduction: {', '.join(laws)} on {', '.join(scen)}, {a.seeds} noise seed(s) each "
          f"(jax {jax.__version__}, {jnp.zeros(()).dtype})" + (f", K x {a.k_scale:g}" if a.k_scale != 1 else ""))
    gains = study_gains(laws, gains, a.k_scale)
    res, rollouts = run_study(robot, laws, scen, a.seeds, gains, record=not a.no_figures)
    t3, tq = table3(res, scen), torque_table(res, scen, float(robot.tau_max))
    print("\nTable 3 (ours: mean ± std over noise seeds; paper beside)\n" + t3 + "\n\n" + tq)
    path = a.json or os.path.join(a.out, "table3.json")
    write_json(path, {"results": res, "paper": PAPER, "seeds": a.seeds, "k_scale": a.k_scale, "gains": gains},
               indent=2)
    print(f"\nwrote {path}")
    if not a.no_figures:
        for fp in draw_figures(robot, rollouts, scen, a.out, laws):
            print(f"wrote {fp}")


if __name__ == "__main__":
    main()
