"""The tuner's figures: loss.png (training loss and RMSE per step) and errors.png (Cartesian
error and torque of the starting and tuned gains on a held-out noise seed). No pyplot state:
each figure is a matplotlib Figure saved to the path `files(name)` gives."""
from __future__ import annotations

import numpy as np
from matplotlib.figure import Figure

from .evaluate import EVAL, recorded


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


def draw(cfg, name, state, before, after, ev_obj, keys, files, tau_max, train_names, names=EVAL):
    """loss.png and errors.png of law `name` (the rollouts of `before` and `after` gains on the
    first held-out key of each scenario of `names`)."""
    _loss_figure(cfg, name, state, train_names, files("loss.png"))
    runs = {lab: recorded(name, g, names, ev_obj.tasks, keys[0], ev_obj.space.schedule)
            for lab, g in (("before", before), ("tuned", after))}
    _error_figure(name, runs, names, tau_max, files("errors.png"))
