"""Reproduce the paper's Table 3 and Figs. 2-11: `python -m dcaljax.cli.paper`.

Runs the four laws on S1 and S2 over several noise seeds (mean ± std), prints Table 3
beside the paper's values, writes it as JSON and draws the figures as PNGs (the command
line lives in `dcaljax.cli.paper`; this module computes and formats, `plots.paper_figures`
draws). Diverged runs are reported as such, never averaged into a number.
"""

from __future__ import annotations


import logging
import time

import jax
import numpy as np

from ..sim import controllers as ctl
from ..devices import shard_batch
from ..mujoco.loop import rollout_of, run_mujoco, simulate_mujoco
from ..sim.metrics import landing_error, peak_torque, rmse_cartesian, rmse_cartesian_measured, rmse_joint
from ..model.robot import T3KR
from ..sim.scenarios import scenario
from ..sim.simulation import simulate
from ..model.trajectory import default_horizon, pick_and_throw

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`

LAWS = ctl.PAPER  # the paper's three laws and the Fig. 11 ablation
LABELS = {
    "dcal": "Standard DCAL",
    "arise": "Adaptive RISE",
    "rdcal_ag": "Proposed RDCAL-AG",
    "dcal_sliding": "DCAL + sliding",
}
# Table 3 of the paper: RMSE_Tc (mm) and RMSE_J (deg) for S1, S2.
PAPER = {
    "dcal": {"tc": (0.0981, 0.1252), "j": (0.0136, 0.0149)},
    "arise": {"tc": (0.0888, 0.0877), "j": (0.0090, 0.0101)},
    "rdcal_ag": {"tc": (0.0545, 0.0629), "j": (0.0073, 0.0074)},
}
SEED0 = 1000  # evaluation noise seeds SEED0, SEED0+1, ... (the tests use small seeds)


def study_gains(laws, gains=None, k_scale=1.0):
    """Gains of each law: from `gains` (tuned files) or Table 2, with the adaptation gain K times k_scale."""
    out = {}
    for law in laws:
        g = dict((gains or {}).get(law, ctl.paper_gains(law)))
        g["K"] = g["K"] * k_scale
        out[law] = g
    return out


def run_study(
    robot,
    laws,
    scen_names,
    n_seeds,
    gains,
    log=_LOG.info,
    record=True,
    progress=None,
    stop=None,
    scenarios=None,
    controllers=None,
    schedules=None,
    mujoco=None,
):
    """Simulate every (law, scenario) on n_seeds noise seeds with gains[law]; return (results,
    the recorded rollouts of the first seed for the figures, empty unless `record`).
    scenarios: {name: Scenario} in place of `scenario(name)`; controllers: {law: controller
    name simulating it} (e.g. a RISE variant; `dj.paper_fit()` gives both); schedules: {law:
    `simulate` gain schedule} for gains scheduled over the task's phases (e.g. "carry").
    mujoco: the runs on the MuJoCo robot of that mass model ("paper", "full"; `dcaljax.mujoco.loop`).
    RMSE_Tc of the true platform (rmse_tc_mm, what Table 3 is compared to: the paper's simulation
    had the true platform) and through FK of the measured joints (rmse_tc_measured_mm, what a
    real robot reports). A run with a NaN or infinite RMSE counts as diverged.
    progress(done, total) is called after each (law, scenario); when stop() is then True the
    study ends early and returns the finished ones (results[law][scenario] holds only those)."""
    results, rollouts = {}, {}
    total, k = len(scen_names) * len(laws), 0
    n = default_horizon()
    keys = shard_batch(jax.random.split(jax.random.key(SEED0), n_seeds), n_seeds)  # over the devices dividing n_seeds
    for sn in scen_names:
        sc = scenarios[sn] if scenarios else scenario(sn)
        task = pick_and_throw(sc.a_max, robot, n_steps=n)
        for law in laws:
            g, name, sched = gains[law], (controllers or {}).get(law, law), (schedules or {}).get(law)
            t0 = time.time()
            lean = _lean(robot, name, g, sc, keys, task, sched, mujoco)
            results.setdefault(law, {})[sn] = _stats(lean, n_seeds)
            if record and mujoco is not None:
                rollouts[(law, sn)] = simulate_mujoco(robot, name, g, sc, keys[0], masses=mujoco, schedule=sched)
            elif record:
                rollouts[(law, sn)] = simulate(robot, name, g, sc, keys[0], task, schedule=sched)
            log(f"  {sn} {law:13s} {time.time() - t0:6.1f} s  " + _fmt(results[law][sn], "rmse_tc_mm") + " mm")
            k += 1
            if progress is not None:
                progress(k, total)
            if stop is not None and k < total and stop():
                return results, rollouts
    return results, rollouts


def _stats(lean, n_seeds) -> dict:
    """Table 3's numbers of one (law, scenario) from its batched record=False Rollouts: mean and
    std over the seeds that did not diverge (None if every one did), the diverged count."""
    tc, tj = np.asarray(rmse_cartesian(lean)), np.asarray(rmse_joint(lean))
    div = np.asarray(lean.diverged) | ~np.isfinite(tc) | ~np.isfinite(tj)
    pk = np.asarray(jax.vmap(peak_torque)(lean))
    land = np.asarray(jax.vmap(landing_error)(lean))
    ok = ~div
    stat = lambda a: [float(np.mean(a[ok])), float(np.std(a[ok]))] if ok.any() else None
    return {
        "rmse_tc_mm": stat(tc),
        "rmse_tc_measured_mm": stat(np.asarray(rmse_cartesian_measured(lean))),
        "rmse_j_deg": stat(tj),
        "diverged": int(div.sum()),
        "seeds": n_seeds,
        "peak_motor_torque_Nm": float(np.max(pk[ok])) if ok.any() else None,
        "landing_error_mm": stat(land.mean(1)) if ok.any() else None,
    }


def _lean(robot, name, g, sc, keys, task, sched, mujoco):
    """The record=False Rollouts (batched) of law `name` on scenario sc under noise keys: on the
    library's plant (vmapped) or on the MuJoCo robot of mass model `mujoco`."""
    if mujoco is None:
        return jax.vmap(lambda k: simulate(robot, name, g, sc, k, task, record=False, schedule=sched))(keys)
    n = int(keys.shape[0])
    scs = jax.tree_util.tree_map(lambda a: np.broadcast_to(np.asarray(a), (n, *np.shape(a))), sc)
    end, _, _ = run_mujoco(robot, name, g, scs, keys, n, masses=mujoco, n_steps=int(task.t.shape[0]), schedule=sched)
    return jax.vmap(lambda s: rollout_of(robot, task, sc, s))(end.summary)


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
    lines = ["| law | " + " | ".join(f"{c} ours | paper" for c in cols) + " |", "|---|" + "---|---|" * len(cols)]
    idx = {"S1": 0, "S2": 1}
    for law in res:
        cells = []
        for key, pk in (("rmse_tc_mm", "tc"), ("rmse_j_deg", "j")):
            for sn in scen_names:
                paper = PAPER.get(law, {}).get(pk)
                cells.append(_fmt(res[law][sn], key) + " | " + (f"{paper[idx[sn]]:.4f}" if paper else "—"))
        lines.append(f"| {LABELS[law]} | " + " | ".join(cells) + " |")
    paper_imp = {
        ("rdcal_ag", "dcal"): {"tc": (44.4, 49.7), "j": (46.3, 50.3)},
        ("rdcal_ag", "arise"): {"tc": (38.6, 28.3), "j": (18.8, 26.7)},
    }
    for (a, b), pv in paper_imp.items():
        cells = []
        for key, pk in (("rmse_tc_mm", "tc"), ("rmse_j_deg", "j")):
            for sn in scen_names:
                cells.append(_improvement(res, a, b, key, sn) + f" | {pv[pk][idx[sn]]:.1f} %")
        lines.append(f"| Improvement w.r.t. {LABELS[b].split()[-1]} | " + " | ".join(cells) + " |")
    if "dcal_sliding" in res:
        for sn in scen_names:
            lines.append(
                f"\nFig. 11 ({sn}): DCAL + sliding improves DCAL by "
                f"{_improvement(res, 'dcal_sliding', 'dcal', 'rmse_tc_mm', sn)} (paper, S2: 8 %); RDCAL-AG "
                f"improves DCAL + sliding by {_improvement(res, 'rdcal_ag', 'dcal_sliding', 'rmse_tc_mm', sn)}"
                " (paper, S2: 46 %)."
            )
    return "\n".join(lines)


def torque_table(res, scen_names, limit=T3KR.tau_max) -> str:
    """Markdown table of peak motor torques (against the motor-side `limit`, N m) and landing errors."""
    lines = [
        "| law | "
        + " | ".join(f"peak motor torque {s} [N m]" for s in scen_names)
        + " | landing error "
        + " | ".join(scen_names)
        + " [mm] |",
        "|---|" + "---|" * (2 * len(scen_names)),
    ]
    for law in res:
        pk = [res[law][s]["peak_motor_torque_Nm"] for s in scen_names]
        ld = [res[law][s]["landing_error_mm"] for s in scen_names]
        lines.append(
            f"| {LABELS[law]} | "
            + " | ".join(
                "diverged" if p is None else f"{p:.1f} ({'within' if p <= limit else 'ABOVE'} {limit:g})" for p in pk
            )
            + " | "
            + " | ".join("—" if d is None else f"{d[0]:.1f}" for d in ld)
            + " |"
        )
    return "\n".join(lines)
