"""Matplotlib figures of the paper (no pyplot state: each function builds and saves its own Figure)."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

from .robot import G0
from .trajectory import TaskGeometry, Task, ballistic_flight, default_geometry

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
        seg = X[a:min(b + 1, len(X))]  # overlap one sample so the path has no gaps
        c = CARRY if carried[a] else EMPTY
        ax3.plot(*seg.T, color=c, lw=1.6)
        ax2.plot(*seg[:, :2].T, color=c, lw=1.8)
    for f in flights:
        ax3.plot(*f.T, color=FLIGHT, lw=0.9, ls="--")
        ax2.plot(*f[:, :2].T, color=FLIGHT, lw=0.9, ls="--")
    for pts, c, mk, size in [(geo.P0[None], "k", "s", 40), (geo.picks, "k", "o", 30), (P_r, ORANGE, "^", 40),
                             (target[None], "tab:purple", "*", 220)]:
        ax3.scatter(*pts.T, color=c, marker=mk, s=size, depthshade=False, zorder=5)
        ax2.scatter(*pts[:, :2].T, color=c, marker=mk, s=size, zorder=5)

    # 3D: name the picks at the rows' ends, P0 and P_f; the top view names every point.
    for i in (0, 3, 4, 7):
        ax3.text(*geo.picks[i] + [0, 0, -0.035], f"P{i + 1}", fontsize=7, ha="center", va="top")
    ax3.text(*geo.P0 + [0, 0, 0.03], "P0", fontsize=8, ha="center")
    ax3.text(*target + [0, 0, 0.05], r"$P_f$", fontsize=11, ha="center")
    for i, (p, r) in enumerate(zip(geo.picks, P_r)):
        ax2.annotate(f"P{i + 1}", p[:2], xytext=(-16, 5), textcoords="offset points", fontsize=8)
        ax2.annotate(f"Pr{i + 1}", r[:2], xytext=(-8, 7 if (r[1] > 0) == (i >= 4) else -13), textcoords="offset points",
                     fontsize=8, color=ORANGE)
    ax2.annotate("P0", geo.P0[:2], xytext=(6, -4), textcoords="offset points", fontsize=8)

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
    handles = [Line2D([], [], color=CARRY, lw=2, label="object carried"),
               Line2D([], [], color=EMPTY, lw=2, label="no payload"),
               Line2D([], [], color=FLIGHT, lw=1, ls="--", label="ballistic flight"),
               Line2D([], [], color="k", marker="o", ls="", label="picks $P_1..P_8$"),
               Line2D([], [], color=ORANGE, marker="^", ls="", label="releases $P_{r1}..P_{r8}$"),
               Line2D([], [], color="tab:purple", marker="*", ms=12, ls="", label="target $P_f$"),
               Line2D([], [], color="k", marker="s", ls="", label="home $P_0$")]
    fig.legend(handles=handles, loc="outside lower center", ncol=7, fontsize=9, frameon=False)
    fig.suptitle(f"Fig. 2 - pick-and-throw reference, a_max = {_a_max_of(task) / G0:.1f} G, "
                 f"duration {float(task.duration):.2f} s")
    fig.savefig(path, dpi=150)
    return fig


def _a_max_of(task: Task):
    """The task's a_max: the largest reference acceleration norm (the S-curves reach it)."""
    return float(np.max(np.linalg.norm(np.asarray(task.Xdd)[:, :3], axis=1)))


__all__ = ["plot_task", "release_states"]
