"""Held-out evaluation of tuned gains on a `dcaljax.tuning.Problem`: the held-out noise seeds,
the per-scenario statistics, the Monte Carlo of --monte-carlo, the hardware validation, and the
results of one law. Nothing here writes a file (tune/report.py does)."""

from __future__ import annotations

import logging

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.studies.montecarlo import monte_carlo
from dcaljax.studies.statistics import describe
from dcaljax.tuning import deployability
from dcaljax.tuning.objective import Objective, eval_keys
from dcaljax.tuning.parameterization import to_floats

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`
MC_SALT = 303  # the noise keys of --monte-carlo's held-out study


def train_text(cfg, pb) -> list:
    """The training scenarios in words."""
    if cfg.monte_carlo:
        return [f"{cfg.monte_carlo} Monte Carlo scenarios"]
    if pb.label is not None:
        around = cfg.draws and any(n.startswith("hw") for n in pb.train_names)
        return (
            [f"{pb.label} (scenario file {cfg.scenario_file})"]
            + ([f"{cfg.draws} hardware Monte Carlo training draws around it"] if around else [])
            + (["its unfavourable corner"] if cfg.corners else [])
        )
    corners = [f"the corners of {', '.join(cfg.scenarios)}"] if cfg.corners else []
    return list(cfg.scenarios) + ([f"{cfg.draws} hardware Monte Carlo training draws"] if cfg.draws else []) + corners


def stats(ev, names) -> dict:
    """Per scenario (over held-out seeds that did not diverge): mean/sd RMSE_Tc, RMSE_J, peak
    motor torque (max over seeds and joints), mean and max landing error, chattering, diverged count."""
    out = {}
    for i, s in enumerate(names):
        div = np.asarray(ev["diverged"][:, i], bool)
        sel = lambda k: np.asarray(ev[k][:, i], float)[~div]
        tc, j, land = (
            describe(sel("rmse_tc"), ("mean", "sd")),
            describe(sel("rmse_j"), ("mean", "sd")),
            describe(sel("landing"), ("mean", "max")),
        )
        out[s] = dict(
            rmse_tc=tc["mean"],
            rmse_tc_sd=tc["sd"],
            rmse_j=j["mean"],
            rmse_j_sd=j["sd"],
            peak_motor=describe(sel("peak_motor"), ("max",))["max"],
            landing=land["mean"],
            landing_max=land["max"],
            chatter=describe(sel("chatter"), ("mean",))["mean"],
            diverged=int(div.sum()),
            n=int(div.size),
        )
    return out


def gain_pct(b, a):
    """The reduction from b to a in percent (None where undefined)."""
    return None if b is None or a is None or b == 0 else 100.0 * (b - a) / b


def recorded(pb, gains, tasks, keys):
    """The recorded rollouts of pb's law with `gains` in each held-out scenario (for the figures)."""
    g = {k: jnp.asarray(v, float) for k, v in gains.items()}
    outs = []
    for i, s in enumerate(pb.held_out.scenarios):
        task = jax.tree_util.tree_map(lambda a: a[i], tasks)
        sc = dj.scenario(s) if isinstance(s, str) else s
        outs.append(dj.simulate(pb.robot, pb.controller, g, sc, keys[i], task, schedule=pb.space.schedule))
    return outs


def _mc(pb, before, after):
    key = jax.random.fold_in(jax.random.key(pb.seed), MC_SALT)
    res = {}
    for lab, g in (("before", before), ("tuned", after)):
        study = monte_carlo([pb.controller], {pb.controller: g}, pb.held_out.draws, key, chunk=32, n_steps=pb.n_steps)
        res[lab] = study.summary[pb.controller]
    return res


def noise_seeds(pb, obj):
    """(Objective, keys, starting gains) of the held-out noise seeds: the training Objective where
    the held-out scenarios are the training ones (and none is sampled), else one of their own."""
    h = pb.held_out
    same = tuple(obj.names) == h.names and h.draws is None
    ev = (
        obj
        if same
        else Objective(pb.space, list(h.scenarios), names=h.names, robot=pb.robot, n_steps=pb.n_steps, seed=pb.seed)
    )
    return ev, eval_keys(pb.seed, h.seeds, len(h.names)), to_floats(pb.space.base_gains())


def prepare(pb, obj, plots: bool) -> None:
    """Compile what `finish` runs (the held-out evaluation, the recorded rollouts of the figures)
    by running it once on the starting gains, for a background thread started with the
    optimisation: XLA compiles on one core, so the loop's own compilations leave the other idle,
    and a first run saves the time. Errors are left to `finish`, which runs the same again."""
    try:
        ev, keys, before = noise_seeds(pb, obj)
        ev.evaluate(before, keys)
        if plots:
            recorded(pb, before, ev.tasks, keys[0])
    except Exception:  # noqa: BLE001 -- finish repeats the work and reports it
        pass


def _never():
    return False


def finish(cfg, pb, obj, start, best, state, log=_LOG.info, should_stop=_never) -> dict | None:
    """Evaluate the starting (Table 2 / --init) and tuned gains on held-out noise seeds in the
    problem's held-out scenarios, on its held-out Monte Carlo draws (--monte-carlo) and its
    hardware validation; return the results of the law. None when should_stop() turns true
    between two evaluations."""
    names = pb.held_out.names
    ev, keys, before = noise_seeds(pb, obj)
    log(f"evaluating on {pb.held_out.seeds} held-out noise seeds x {', '.join(names)}")
    sb = stats(ev.evaluate(before, keys), names)
    if should_stop():
        return None
    sa = stats(ev.evaluate(best, keys), names)
    if should_stop():
        return None
    mc = _mc(pb, before, best) if pb.held_out.draws is not None else None
    if should_stop():
        return None
    res = _results(cfg, pb, state, start, best, before, sb, sa, mc)
    res["validation"] = res["targets"] = None
    if pb.validation is not None:
        log(f"validating on {pb.validation.n} held-out hardware Monte Carlo draws, then the margins")
        v = deployability.check(pb, before, best, log=log, should_stop=should_stop)
        if v is None:
            return None
        res["validation"], res["targets"] = v, deployability.verdict(v)
    return res


def _results(cfg, pb, state, start, best, before, sb, sa, mc) -> dict:
    """The results record of one law (results.json)."""
    names, tau_max = pb.held_out.names, float(pb.robot.tau_max)
    res = dict(
        controller=pb.controller,
        steps=state["step"],
        steps_requested=cfg.steps,
        tuned=list(pb.space.names),
        start_gains=before,
        rescued_start=start if state.get("rescued") else None,
        rescued_why=state.get("rescued_why"),
        tuned_gains=best,
        before=sb,
        after=sa,
        best_step=state["best_step"],
        best_loss=state["best_loss"],
        initial_loss=state["history"][0]["loss"],
        n_rejected=state["n_rejected"],
        stopped=state["stopped"],
        elapsed_s=state["elapsed_s"],
        compile_s=state.get("compile_s"),
        monte_carlo=mc,
        tau_max=tau_max,
        method=state.get("method", "adam"),
        per_joint=bool(cfg.per_joint),
        rollouts=state.get("rollouts"),
        jacobians=state.get("jacobians"),
    )
    res["improvement_rmse_tc_pct"] = {s: gain_pct(sb[s]["rmse_tc"], sa[s]["rmse_tc"]) for s in names}
    res["within_limit"] = all(sa[s]["peak_motor"] is not None and sa[s]["peak_motor"] <= tau_max for s in names)
    res["risk"], res["constrain_torque"] = pb.loss.risk, pb.loss.constrain_torque
    return res
