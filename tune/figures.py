"""The tuner's figures: loss.png (training loss and RMSE per step) and errors.png (Cartesian
error and torque of the starting and tuned gains on a held-out noise seed). No pyplot state:
each figure is a matplotlib Figure saved to the path `files(name)` gives."""

from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .evaluate import recorded


def _loss_figure(cfg, name, state, train_names, path):
    h = state["history"]
    st = np.array([r["step"] for r in h])
    acc = np.array([r["accepted"] for r in h], bool)
    loss = np.array([r["loss"] for r in h], float)
    fig = Figure(figsize=(11, 4))
    axs = fig.subplots(1, 2)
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
    fig.savefig(path, dpi=110)


def _error_figure(name, runs, names, tau_max, path):
    fig = Figure(figsize=(6 * len(names), 6.5))
    axs = fig.subplots(2, len(names), sharex="col", squeeze=False)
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
    fig.savefig(path, dpi=110)


def draw(cfg, pb, state, before, after, ev_obj, keys, files, tau_max, train_names):
    """loss.png and errors.png of Problem pb's law (the rollouts of `before` and `after` gains on
    the first held-out key of each held-out scenario)."""
    _loss_figure(cfg, pb.controller, state, train_names, files("loss.png"))
    runs = {lab: recorded(pb, g, ev_obj.tasks, keys[0]) for lab, g in (("before", before), ("tuned", after))}
    _error_figure(pb.controller, runs, pb.held_out.names, tau_max, files("errors.png"))


def validation(v: dict, path: str, tau_max: float) -> None:
    """validation.png: held-out hardware Monte Carlo RMSE_Tc (histogram, margins in the legend) and
    peak motor torque against RMSE_Tc per gain set (`dcaljax.tuning.deployability.check`)."""
    fig = Figure(figsize=(11, 4))
    axs = fig.subplots(1, 2)
    f = lambda x: "n/a" if x is None else f"{x:.2f}"
    for lab, r in v["runs"].items():
        rm, pk = np.asarray(r["rmse_tc"], float), np.asarray(r["peak_motor"], float)
        s, m = v["sets"][lab], v["margins"][lab]
        axs[0].hist(
            rm[np.isfinite(rm)],
            bins=30,
            alpha=0.55,
            label=f"{lab}: {s['n_diverged']} diverged; delay {m['delay']}, k x {f(m['stiffness'])}, "
            f"alpha [{f(m['alpha_lo'])}, {f(m['alpha_hi'])}]",
        )
        axs[1].plot(rm, pk, ".", ms=3, label=lab)
    axs[0].set_xlabel("held-out RMSE_Tc [mm]")
    axs[0].set_ylabel("draws")
    axs[0].legend(fontsize=7)
    axs[1].axhline(tau_max, color="k", ls=":", label=f"limit {tau_max:g} N m")
    axs[1].set_xlabel("RMSE_Tc [mm]")
    axs[1].set_ylabel("peak motor torque [N m]")
    axs[1].legend(fontsize=7)
    fig.suptitle(f"held-out hardware Monte Carlo, {v['n']} draws")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
