"""The one loop every tuning method runs in: best point, history, rejected steps, stop rules,
checkpoints (resume), progress lines with rate and ETA.

    state = start(method, obj, u0, opts)       # loop state: a JSON-able dict
    state = run(method, obj, state, steps, opts=..., save=..., log=...)

The loop state holds the method's own state ("m"), the best point, one history row per step
and the rollouts spent. Save it (JSON) and `run` it again to resume: methods keep every random
number generator in their state, so a resumed run ends exactly where an uninterrupted one does.
"""

from __future__ import annotations

import logging
import math
import time

import numpy as np

from .methods import Eval, Method

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`

MAX_REJECTS = 12  # consecutive rejected steps before a run stops


def scalar_terms(terms, names) -> dict:
    """Per-scenario RMSE_Tc and the max peak motor torque of a terms dict, as floats."""
    if not terms or "rmse_tc" not in terms:
        return {}
    rm = np.asarray(terms["rmse_tc"], float)
    out = (
        {f"rmse_tc_{n}": float(v) for n, v in zip(names, rm)}
        if len(names) <= 4
        else {"rmse_tc_mean": float(np.mean(rm)), "rmse_tc_max": float(np.max(rm))}
    )
    out["pen_tau"] = float(np.mean(np.asarray(terms["pen_tau"], float)))
    out["pen_tv"] = float(np.mean(np.asarray(terms["pen_tv"], float)))
    out["peak_motor"] = float(np.max(np.asarray(terms["peak_motor"], float)))
    return out


def rescue_start(obj, u0, rng, log=_LOG.info):
    """A finite starting point near u0 for gains that diverge: first each gain alone scaled by
    0.1, 0.3, 3, 10, then random log-normal perturbations of growing size; the candidate with
    the lowest finite loss (one batch_loss call per round)."""
    u0 = np.asarray(u0, float)
    cands = []
    for i in range(u0.size):
        for f in (0.1, 0.3, 3.0, 10.0):
            c = u0.copy()
            c[i] += math.log(f)
            cands.append(c)
    rounds = [np.array(cands)] + [u0 + s * rng.standard_normal((16, u0.size)) for s in (0.5, 1.0, 2.0)]
    for U in rounds:
        L = np.asarray(obj.batch_loss(U), float)
        if np.isfinite(L).any():
            i = int(np.nanargmin(np.where(np.isfinite(L), L, np.nan)))
            log(f"stable start found: loss {L[i]:.5g} ({int(np.isfinite(L).sum())}/{len(L)} candidates finite)")
            return U[i]
    raise ValueError("no stable starting gains found near the initial gains")


def _row(step, ev: Eval, names, lr_like, elapsed, rollouts, jacobians):
    return dict(
        step=step,
        accepted=int(ev.accepted),
        rejected=int(ev.rejected),
        loss=ev.loss,
        **scalar_terms(ev.terms, names),
        rollouts=rollouts,
        jacobians=jacobians,
        info=ev.info,
        elapsed_s=elapsed,
        **lr_like,
    )


def why_not_finite(obj, terms) -> str:
    """Why a loss is not finite, from its per-scenario terms: the scenarios that diverged, else
    those over the objective's torque constraint (`tau_cap`: the loss is +inf there, stable runs
    or not), else "a non-finite term"."""
    names = list(getattr(obj, "names", ()))
    t = {k: np.atleast_1d(np.asarray(v, float)) for k, v in (terms or {}).items()}
    label = lambda i: names[i] if i < len(names) else f"scenario {i}"
    if "diverged" in t and t["diverged"].any():
        return "diverged on " + ", ".join(label(i) for i in np.flatnonzero(t["diverged"] > 0))
    cap, peak = getattr(obj, "tau_cap", None), t.get("peak_motor")
    if cap is not None and peak is not None and (peak > cap).any():
        over = ", ".join(f"{label(i)} {peak[i]:.3g} N m" for i in np.flatnonzero(peak > cap))
        return f"stable, but over the {cap:g} N m torque constraint of the training scenarios on {over}"
    return "a non-finite term"


def start(method_name: str, method: Method, obj, u0, opts: dict, *, rescue_seed: int = 0, log=_LOG.info) -> dict:
    """Loop state at u0 (step 0). If the loss at u0 is not finite, the reason is logged and kept
    (state["rescued_why"]: the scenarios that diverge, or those over the torque constraint) and a
    start with a finite loss is searched (`rescue_start`) and used instead; ValueError if none is found."""
    t0 = time.perf_counter()
    u0 = np.asarray(u0, np.float64)
    m, ev = method.init(obj, u0, opts)  # every init scores the loss at u0 (ev.loss)
    rescued = not np.isfinite(ev.loss)
    why = why_not_finite(obj, ev.terms) if rescued else None
    if rescued:
        log(
            f"the starting gains give an infinite loss ({why}); starting from the nearest of a few "
            "perturbations of them with a finite loss"
        )
        u0 = np.asarray(rescue_start(obj, u0, np.random.default_rng(rescue_seed), log), np.float64)
        m, ev = method.init(obj, u0, opts)
    if ev.rejected or not np.isfinite(ev.loss):
        raise ValueError("the loss or its gradient is not finite at the starting gains")
    el = time.perf_counter() - t0
    names = tuple(obj.names)
    return dict(
        method=method_name,
        step=0,
        m=m,
        init_u=u0.tolist(),
        best_u=m["u"],
        best_loss=ev.loss,
        best_step=0,
        n_rejected=0,
        consecutive_rejects=0,
        rollouts=ev.rollouts,
        jacobians=ev.jacobians,
        elapsed_s=el,
        compile_s=el,
        stopped=None,
        rescued=rescued,
        rescued_why=why,
        history=[_row(0, ev, names, _lr_like(m), 0.0, ev.rollouts, ev.jacobians)],
    )


def _lr_like(m) -> dict:
    return {k: m[k] for k in ("lr", "mu", "sigma") if k in m and isinstance(m[k], float)}


def _account(state: dict, m: dict, ev, names, t_start: float, steps: int, time_limit) -> None:
    """state after one step of the method (its new state m, its Eval ev): counts, the rejected-step
    stop rule, the best point, the time limit and the history row."""
    state["m"] = m
    state["step"] += 1
    state["rollouts"] += ev.rollouts
    state["jacobians"] += ev.jacobians
    if ev.rejected:
        state["n_rejected"] += 1
        state["consecutive_rejects"] += 1
        if state["consecutive_rejects"] >= MAX_REJECTS:
            state["stopped"] = f"{MAX_REJECTS} consecutive rejected steps"
    else:
        state["consecutive_rejects"] = 0
    if ev.accepted and ev.loss < state["best_loss"]:
        state.update(best_u=m["u"], best_loss=ev.loss, best_step=state["step"])
    state["elapsed_s"] = time.perf_counter() - t_start
    if time_limit is not None and state["elapsed_s"] >= time_limit and state["step"] < steps:
        state["stopped"] = f"time limit {time_limit:g} s"
    state["history"].append(
        _row(state["step"], ev, names, _lr_like(m), state["elapsed_s"], state["rollouts"], state["jacobians"])
    )


def _progress(ev, names) -> str:
    """The progress line's account of a step: loss, training RMSE_Tc, peak torque, the method's info."""
    t = scalar_terms(ev.terms, names)
    rm = " ".join(f"{k[8:]} {v:.4f}" for k, v in t.items() if k.startswith("rmse_tc_"))
    return (
        f"loss {ev.loss:.5g}"
        + (f" | RMSE_Tc mm {rm}" if rm else "")
        + (f" | peak {t['peak_motor']:.1f} N m" if "peak_motor" in t else "")
        + (f" | {ev.info}" if ev.info else "")
    )


def run(
    method: Method,
    obj,
    state: dict,
    steps: int,
    *,
    opts: dict,
    save=None,
    every: int = 1,
    log=_LOG.info,
    tag: str = "",
    halt_after: int | None = None,
    time_limit: float | None = None,
    should_stop=None,
) -> dict:
    """Steps of `method` until state["step"] == steps (or a stop rule); returns the new state.

    save(state) is called every `every` steps, at the end and when stopped (checkpoint).
    halt_after: stop after that step without saving, as a killed run would (tests of resume).
    time_limit: stop once the optimisation has run that many seconds (state["elapsed_s"]).
    should_stop(): polled between steps (e.g. a Ctrl-C flag); True saves and returns.
    """
    names = tuple(obj.names)
    t_start = time.perf_counter() - state["elapsed_s"]
    t_run, step_run = time.perf_counter(), state["step"]
    while state["step"] < steps and state["stopped"] is None and (halt_after is None or state["step"] < halt_after):
        if should_stop is not None and should_stop():
            break
        m, ev = method.step(obj, state["m"], opts)
        _account(state, m, ev, names, t_start, steps, time_limit)
        rate = (time.perf_counter() - t_run) / max(state["step"] - step_run, 1)
        log(
            f"{tag}step {state['step']}/{steps} {_progress(ev, names)} | {state['elapsed_s']:.0f} s, "
            f"{rate:.2f} s/step, ETA {rate * (steps - state['step']):.0f} s"
        )
        if save is not None and (state["step"] % every == 0 or state["step"] >= steps or state["stopped"]):
            save(state)
    if (
        save is not None
        and should_stop is not None
        and state["step"] < steps
        and state["stopped"] is None
        and should_stop()
    ):
        save(state)
    return state
