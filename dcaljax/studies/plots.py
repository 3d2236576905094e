"""Every figure of the project: the paper's (Figs. 2-11) and the Monte Carlo study's.

No pyplot state: each function builds its own matplotlib Figure and saves it to the path it
is given (the command-line programs choose the paths)."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from ..sim.controllers import PAPER_LAWS
from ..model.robot import G0
from ..model.trajectory import TaskGeometry, Task, ballistic_flight, default_geometry

CARRY, EMPTY, FLIGHT, ORANGE = "tab:red", "tab:green", "tab:blue", "tab:orange"


def release_states(task: Task):
    """Reference platform position and velocity (8, 3) each at the exact release times t_ri,
    by a Taylor step back from the first sample after each release (error <= j_max dt^3 / 6)."""
    k = np.asarray(task.release_index)
    d = (np.asarray(task.t)[k] - np.asarray(task.release_times))[:, None]
    X, Xd, Xdd = (np.asarray(x)[k, :3] for x in (task.X, task.Xd, task.Xdd))
    return X - Xd * d + Xdd * d**2 / 2, Xd - Xdd * d


def _runs(flag):
    """(start, stop) index pairs of the maximal runs of equal values in a boolean array."""
    cut = np.flatnonzero(np.diff(flag.astype(int))) + 1
    edges = np.concatenate([[0], cut, [len(flag)]])
    return list(zip(edges[:-1], edges[1:]))


def _task_legend():
    """Fig. 2's legend entries."""
    return [
        Line2D([], [], color=CARRY, lw=2, label="object carried"),
        Line2D([], [], color=EMPTY, lw=2, label="no payload"),
        Line2D([], [], color=FLIGHT, lw=1, ls="--", label="ballistic flight"),
        Line2D([], [], color="k", marker="o", ls="", label="picks $P_1..P_8$"),
        Line2D([], [], color=ORANGE, marker="^", ls="", label="releases $P_{r1}..P_{r8}$"),
        Line2D([], [], color="tab:purple", marker="*", ms=12, ls="", label="target $P_f$"),
        Line2D([], [], color="k", marker="s", ls="", label="home $P_0$"),
    ]


def _name_points(ax3, ax2, geo, P_r, target):
    """Fig. 2's labels: in 3D the picks at the rows' ends, P0 and P_f; the top view names every point."""
    for i in (0, 3, 4, 7):
        ax3.text(*geo.picks[i] + [0, 0, -0.035], f"P{i + 1}", fontsize=7, ha="center", va="top")
    ax3.text(*geo.P0 + [0, 0, 0.03], "P0", fontsize=8, ha="center")
    ax3.text(*target + [0, 0, 0.05], r"$P_f$", fontsize=11, ha="center")
    for i, (p, r) in enumerate(zip(geo.picks, P_r)):
        ax2.annotate(f"P{i + 1}", p[:2], xytext=(-16, 5), textcoords="offset points", fontsize=8)
        ax2.annotate(
            f"Pr{i + 1}",
            r[:2],
            xytext=(-8, 7 if (r[1] > 0) == (i >= 4) else -13),
            textcoords="offset points",
            fontsize=8,
            color=ORANGE,
        )
    ax2.annotate("P0", geo.P0[:2], xytext=(6, -4), textcoords="offset points", fontsize=8)


def plot_task(task: Task, path, geo: TaskGeometry | None = None):
    """Fig. 2: the P&T reference path in 3D (red: object carried, task.obj >= 0; green: empty),
    picks P_1..P_8, release points P_r1..P_r8, target P_f and the eight ballistic flights from the
    reference release states to P_f, with a top view (x-y) beside it. Saves to `path`; returns
    the Figure."""
    geo = geo or default_geometry()
    m = np.asarray(task.mask) > 0
    X = np.asarray(task.X)[m, :3]
    carried = np.asarray(task.obj)[m] >= 0
    P_r, V_r = release_states(task)
    target = np.asarray(task.target)
    flights = [np.asarray(ballistic_flight(P_r[i], V_r[i], target[2], n=80)[1]) for i in range(8)]

    fig = Figure(figsize=(15, 6.5), layout="constrained")
    gs = fig.add_gridspec(1, 2, width_ratios=[1.7, 1])
    ax3 = fig.add_subplot(gs[0], projection="3d")
    ax2 = fig.add_subplot(gs[1])
    for a, b in _runs(carried):
        seg = X[a : min(b + 1, len(X))]  # overlap one sample so the path has no gaps
        c = CARRY if carried[a] else EMPTY
        ax3.plot(*seg.T, color=c, lw=1.6)
        ax2.plot(*seg[:, :2].T, color=c, lw=1.8)
    for f in flights:
        ax3.plot(*f.T, color=FLIGHT, lw=0.9, ls="--")
        ax2.plot(*f[:, :2].T, color=FLIGHT, lw=0.9, ls="--")
    for pts, c, mk, size in [
        (geo.P0[None], "k", "s", 40),
        (geo.picks, "k", "o", 30),
        (P_r, ORANGE, "^", 40),
        (target[None], "tab:purple", "*", 220),
    ]:
        ax3.scatter(*pts.T, color=c, marker=mk, s=size, depthshade=False, zorder=5)
        ax2.scatter(*pts[:, :2].T, color=c, marker=mk, s=size, zorder=5)

    _name_points(ax3, ax2, geo, P_r, target)
    lo, hi = np.concatenate([X] + flights).min(0), np.concatenate([X] + flights).max(0)
    ax3.set_box_aspect((hi - lo) * [1, 2, 2.5])  # y and z stretched so the workspace part is legible
    ax3.set(xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax3.view_init(elev=24, azim=-70)
    ax3.set_title("P&T reference and ballistic flights to $P_f$")
    # Top view of the workspace part; the flights leave it towards P_f.
    pad = 0.06
    ax2.set_xlim(X[:, 0].min() - pad, X[:, 0].max() + pad)
    ax2.set_ylim(X[:, 1].min() - pad, X[:, 1].max() + pad)
    ax2.set_aspect("equal")
    ax2.set(xlabel="x (m)", ylabel="y (m)", title=f"Top view (x-y); flights continue to $P_f$ at x = {target[0]:.2f} m")
    ax2.grid(alpha=0.3)
    fig.legend(handles=_task_legend(), loc="outside lower center", ncol=7, fontsize=9, frameon=False)
    fig.suptitle(
        f"Fig. 2 - pick-and-throw reference, a_max = {_a_max_of(task) / G0:.1f} G, "
        f"duration {float(task.duration):.2f} s"
    )
    fig.savefig(path, dpi=150)
    return fig


def _a_max_of(task: Task):
    """The task's a_max: the largest reference acceleration norm (the S-curves reach it)."""
    return float(np.max(np.linalg.norm(np.asarray(task.Xdd)[:, :3], axis=1)))


def _masked(out, a):
    """Samples of `a` (N, ...) within the task's mask, and their times."""
    m = np.asarray(out.mask) > 0
    return np.asarray(out.t)[m], np.asarray(a)[m]


def _finite_runs(runs: dict, title: str):
    """Runs that did not diverge, and the title naming those left out (they would swamp the axes)."""
    bad = [k for k, o in runs.items() if bool(np.asarray(o.diverged))]
    keep = {k: o for k, o in runs.items() if k not in bad}
    return keep, title + (f" ({', '.join(bad)}: diverged, not drawn)" if bad else "")


def _save(fig, path):
    fig.savefig(path, dpi=130)
    return path


def plot_cartesian_errors(runs: dict, path, title: str):
    """Figs. 3, 7, 11: e_x, e_y, e_z (mm) of each labelled Rollout against time."""
    runs, title = _finite_runs(runs, title)
    fig = Figure(figsize=(9, 7), layout="constrained")
    axes = fig.subplots(3, 1, sharex=True)
    for label, out in runs.items():
        t, e = _masked(out, 1e3 * (np.asarray(out.X) - np.asarray(out.X_d))[:, :3])
        for i, ax in enumerate(axes):
            ax.plot(t, e[:, i], lw=0.7, label=label)
    for ax, c in zip(axes, "xyz"):
        ax.set_ylabel(f"e_{c} (mm)")
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    axes[0].legend(fontsize=8, ncol=len(runs))
    fig.suptitle(title)
    return _save(fig, path)


def plot_mass(runs: dict, path, title: str):
    """Figs. 4, 8: estimated platform mass m_hat(t) of each law beside the true m_tp(t)."""
    runs, title = _finite_runs(runs, title)
    fig = Figure(figsize=(9, 4), layout="constrained")
    ax = fig.subplots()
    for out in list(runs.values())[:1]:
        ax.plot(*_masked(out, out.m_tp), "k--", lw=1.2, label="true m_tp")
    for label, out in runs.items():
        t, mh = _masked(out, out.m_hat)
        ax.plot(t, mh, lw=0.8, label=label)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("mass (kg)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.suptitle(title)
    return _save(fig, path)


def plot_gains(out, path, title: str):
    """Figs. 5, 9: the adaptive gains Lambda_p(t), Lambda_v(t) of RDCAL-AG, per joint."""
    fig = Figure(figsize=(9, 6), layout="constrained")
    axes = fig.subplots(2, 1, sharex=True)
    for ax, name in zip(axes, ("Lambda_p", "Lambda_v")):
        t, v = _masked(out, getattr(out, name))
        for i in range(v.shape[1]):
            ax.plot(t, v[:, i], lw=0.7, label=f"joint {i + 1}")
        ax.set_ylabel(name)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=4)
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title)
    return _save(fig, path)


def plot_torques(runs: dict, path, title: str, limit: float):
    """Figs. 6, 10: motor-side torques tau_i / N (N m) per joint and law, with the limit."""
    runs, title = _finite_runs(runs, title)
    fig = Figure(figsize=(10, 8), layout="constrained")
    axes = fig.subplots(4, 1, sharex=True)
    for label, out in runs.items():
        t, tau = _masked(out, np.asarray(out.tau) / float(out.gear_ratio))
        for i, ax in enumerate(axes):
            ax.plot(t, tau[:, i], lw=0.6, label=label)
    for i, ax in enumerate(axes):
        for s in (-1, 1):
            ax.axhline(s * limit, color="k", ls=":", lw=0.8)
        ax.set_ylabel(f"tau_{i + 1} (N m)")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, ncol=len(runs))
    axes[-1].set_xlabel("time (s)")
    fig.suptitle(title + f" (limit {limit} N m dotted)")
    return _save(fig, path)


def paper_figures(robot, task, rollouts, scen_names, laws, labels, path_of):
    """Figs. 2-11 of the paper from the recorded rollouts {(law, scenario): Rollout} of the
    first seed; task: the P&T reference of the first scenario (Fig. 2); labels: {law: legend};
    path_of(file name) -> the path to save it at. Returns the paths written."""
    paths = [path_of("fig2_task.png")]
    plot_task(task, paths[0])
    fig = {"S1": (3, 4, 5, 6), "S2": (7, 8, 9, 10)}
    main = [law for law in PAPER_LAWS if law in laws]
    for sn in scen_names:
        e, m, g, t = fig[sn]
        runs = {labels[law]: rollouts[(law, sn)] for law in main}
        paths.append(
            plot_cartesian_errors(runs, path_of(f"fig{e}_errors_{sn}.png"), f"{sn}: Cartesian tracking errors")
        )
        paths.append(plot_mass(runs, path_of(f"fig{m}_mass_{sn}.png"), f"{sn}: estimated mass"))
        if "rdcal_ag" in laws:
            paths.append(
                plot_gains(
                    rollouts[("rdcal_ag", sn)], path_of(f"fig{g}_gains_{sn}.png"), f"{sn}: adaptive gains of RDCAL-AG"
                )
            )
        paths.append(
            plot_torques(runs, path_of(f"fig{t}_torques_{sn}.png"), f"{sn}: motor torques", float(robot.tau_max))
        )
    if "S2" in scen_names and {"dcal", "dcal_sliding", "rdcal_ag"} <= set(laws):
        runs = {labels[law]: rollouts[(law, "S2")] for law in ("dcal", "dcal_sliding", "rdcal_ag")}
        paths.append(
            plot_cartesian_errors(runs, path_of("fig11_sliding_S2.png"), "S2: DCAL, DCAL + sliding term, RDCAL-AG")
        )
    return paths


# ----------------------------------------------------------------------- Monte Carlo

_MC_METRICS = (("rmse_cartesian", "RMSE$_{Tc}$ (mm)"), ("rmse_joint", "RMSE$_J$ (deg)"))


def plot_mc_box(sc, runs: dict, path):
    """Violin and box plots of RMSE_Tc and RMSE_J per law of a Monte Carlo study (runs:
    {law: per-run metrics}, diverged runs left out and counted in the labels)."""
    names = list(runs)
    ok = {c: ~np.asarray(runs[c]["diverged"], bool) for c in names}
    labels = [f"{c}\n({int((~ok[c]).sum())} diverged)" for c in names]
    fig = Figure(figsize=(10, 4))
    axs = fig.subplots(1, 2)
    for ax, (m, lab) in zip(axs, _MC_METRICS):
        data = [np.asarray(runs[c][m])[ok[c]] for c in names]
        pos = [i + 1 for i, d in enumerate(data) if d.size]
        if pos:
            ax.violinplot([data[i - 1] for i in pos], pos, showextrema=False)
            ax.boxplot([data[i - 1] for i in pos], positions=pos, widths=0.15, showfliers=False)
        ax.set_xticks(range(1, len(names) + 1), labels)
        ax.set_ylabel(lab)
        ax.set_yscale("log")
    fig.suptitle(f"Monte Carlo, {len(sc.a_max)} runs per law (diverged runs excluded)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def plot_mc_scatter(x, xlabel: str, runs: dict, path):
    """RMSE_Tc and RMSE_J of every non-diverged run of each law against a sampled factor x (n,)."""
    fig = Figure(figsize=(10, 4))
    axs = fig.subplots(1, 2)
    for ax, (m, lab) in zip(axs, _MC_METRICS):
        for c, r in runs.items():
            ok = ~np.asarray(r["diverged"], bool)
            ax.scatter(np.asarray(x)[ok], np.asarray(r[m])[ok], s=6, alpha=0.6, label=c)
        ax.set_xlabel(xlabel)
        ax.set_ylabel(lab)
        ax.set_yscale("log")
    axs[0].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path


def mc_figures(sc, runs: dict, path_of):
    """The Monte Carlo figures rmse_box.png, rmse_vs_payload.png, rmse_vs_amax.png of a study
    on the batched Scenario sc; path_of(file name) -> the path to save it at. Returns the paths."""
    return [
        plot_mc_box(sc, runs, path_of("rmse_box.png")),
        plot_mc_scatter(
            np.mean(np.asarray(sc.payloads), 1), "mean payload per object (kg)", runs, path_of("rmse_vs_payload.png")
        ),
        plot_mc_scatter(np.asarray(sc.a_max) / G0, "a$_{max}$ (G)", runs, path_of("rmse_vs_amax.png")),
    ]


__all__ = [
    "plot_task",
    "release_states",
    "plot_cartesian_errors",
    "plot_mass",
    "plot_gains",
    "plot_torques",
    "paper_figures",
    "plot_mc_box",
    "plot_mc_scatter",
    "mc_figures",
]
