"""Held-out evaluation of tuned gains: the held-out scenarios and noise keys, the Monte Carlo
scenarios of --monte-carlo, the per-scenario statistics, and the results of one law.

`cfg` is a `tune.config.Config`; nothing here writes a file (tune/report.py does)."""

from __future__ import annotations

import logging
import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.montecarlo import monte_carlo, sample_scenarios
from dcaljax.scenarios import HW_FIELDS

from .objective import Objective, eval_keys
from .parameterization import to_floats

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`

EVAL = ("S1", "S2")  # the paper's scenarios: the held-out evaluation of gains tuned on the rigid plant
EVAL_HW = ("S1-hw", "S2-hw")  # their hardware twins: that of gains tuned on the hardware plant


def eval_names(cfg) -> tuple:
    """The held-out scenarios of a run, the family of its training scenarios: EVAL when they are
    all rigid (and with --monte-carlo), EVAL_HW when they are all hardware scenarios, both when mixed."""
    if cfg.monte_carlo:
        return EVAL
    if getattr(cfg, "scenario_file", None) is not None:
        from .robust import file_label

        return (file_label(cfg),)
    hw = {any(getattr(dj.scenario(s), f) is not None for f in HW_FIELDS) for s in cfg.scenarios}
    return (EVAL if False in hw else ()) + (EVAL_HW if True in hw else ())


def train_names(cfg) -> list:
    """The training scenarios in words."""
    if cfg.monte_carlo:
        return [f"{cfg.monte_carlo} Monte Carlo scenarios"]
    draws = getattr(cfg, "draws", 0)
    if getattr(cfg, "scenario_file", None) is not None:
        from . import plant, robust

        around = draws and plant.is_hardware(robust.file_scenario(cfg))
        return (
            [f"{robust.file_label(cfg)} (scenario file {cfg.scenario_file})"]
            + ([f"{draws} hardware Monte Carlo training draws around it"] if around else [])
            + (["its unfavourable corner"] if getattr(cfg, "corners", False) else [])
        )
    corners = [f"the corners of {', '.join(cfg.scenarios)}"] if getattr(cfg, "corners", False) else []
    return list(cfg.scenarios) + ([f"{draws} hardware Monte Carlo training draws"] if draws else []) + corners


def mc_scenarios(cfg):
    """(training scenarios as a list, held-out batch) of --monte-carlo: sampled from cfg.seed."""
    root = jax.random.key(cfg.seed)
    train = sample_scenarios(jax.random.fold_in(root, 101), cfg.monte_carlo)
    held = sample_scenarios(jax.random.fold_in(root, 202), max(cfg.monte_carlo, 32))
    unstack = lambda sc, n: [jax.tree_util.tree_map(lambda a: a[i], sc) for i in range(n)]
    return unstack(train, cfg.monte_carlo), held


def stats(ev, names=EVAL) -> dict:
    """Per scenario (over held-out seeds that did not diverge): mean/sd RMSE_Tc, RMSE_J, peak
    motor torque (max over seeds and joints), mean landing error, diverged count."""
    out = {}
    for i, s in enumerate(names):
        div = np.asarray(ev["diverged"][:, i], bool)
        ok = ~div
        sel = lambda k: np.asarray(ev[k][:, i], float)[ok]
        land = sel("landing")
        land = land[np.isfinite(land)]
        f = lambda x, op: float(op(x)) if x.size else None
        out[s] = dict(
            rmse_tc=f(sel("rmse_tc"), np.mean),
            rmse_tc_sd=f(sel("rmse_tc"), np.std),
            rmse_j=f(sel("rmse_j"), np.mean),
            rmse_j_sd=f(sel("rmse_j"), np.std),
            peak_motor=f(sel("peak_motor"), np.max),
            landing=f(land, np.mean),
            landing_max=f(land, np.max),
            chatter=f(sel("chatter"), np.mean),
            diverged=int(div.sum()),
            n=int(div.size),
        )
    return out


def gain_pct(b, a):
    """The reduction from b to a in percent (None where undefined)."""
    return None if b is None or a is None or b == 0 else 100.0 * (b - a) / b


def recorded(name, gains, sc_names, tasks, keys, schedule=None, robot=None, scenarios=None):
    """The recorded rollouts of law `name` with `gains` in each scenario (for the figures):
    those named `sc_names`, or the Scenario objects `scenarios` when given, on `robot` (T3KR())."""
    robot = robot or dj.T3KR()
    g = {k: jnp.asarray(v, float) for k, v in gains.items()}
    outs = []
    for i, s in enumerate(sc_names):
        task = jax.tree_util.tree_map(lambda a: a[i], tasks)
        sc = dj.scenario(s) if scenarios is None else scenarios[i]
        outs.append(dj.simulate(robot, name, g, sc, keys[i], task, schedule=schedule))
    return outs


def _mc(cfg, name, before, after):
    _, held = mc_scenarios(cfg)
    key = jax.random.fold_in(jax.random.key(cfg.seed), 303)
    res = {}
    for lab, g in (("before", before), ("tuned", after)):
        res[lab] = monte_carlo([name], {name: g}, held, key, chunk=32, n_steps=cfg.n_steps).summary[name]
    return res


def _never():
    return False


def held_out(cfg, space, obj):
    """(scenario names, Objective, keys, starting gains) of the held-out evaluation."""
    names = eval_names(cfg)
    if getattr(cfg, "scenario_file", None) is not None:  # the file's scenario on its robot
        from . import robust

        scs, rb = [robust.file_scenario(cfg)], robust.robot(cfg)
    else:
        scs, rb = names, None
    ev = (
        obj
        if tuple(obj.names) == names and not cfg.monte_carlo
        else Objective(space, scs, names=names, robot=rb, n_steps=cfg.n_steps, seed=cfg.seed)
    )
    return names, ev, eval_keys(cfg.seed, cfg.eval_seeds, len(names)), to_floats(space.base_gains())


def prepare(cfg, name, space, obj) -> None:
    """Compile what `finish` runs (the held-out evaluation, the recorded rollouts of the figures)
    by running it once on the starting gains, for a background thread started with the
    optimisation: XLA compiles on one core, so the loop's own compilations leave the other idle,
    and a first run saves the time. Errors are left to `finish`, which runs the same again."""
    try:
        names, ev, keys, before = held_out(cfg, space, obj)
        ev.evaluate(before, keys)
        if cfg.plots:
            recorded(name, before, names, ev.tasks, keys[0], space.schedule, **record_kw(cfg))
    except Exception:  # noqa: BLE001 -- finish repeats the work and reports it
        pass


def record_kw(cfg) -> dict:
    """The `recorded` keywords of a run's held-out scenarios (its scenario file's scenario and robot)."""
    if getattr(cfg, "scenario_file", None) is None:
        return {}
    from . import robust

    return dict(robot=robust.robot(cfg), scenarios=[robust.file_scenario(cfg)])


def finish(cfg, name, space, obj, start, best, state, log=_LOG.info, should_stop=_never) -> dict | None:
    """Evaluate the starting (Table 2 / --init) and tuned gains on held-out noise seeds in S1
    and S2, or S1-hw and S2-hw when trained on those (`eval_names`), and on held-out Monte Carlo
    scenarios with --monte-carlo; return the results of law `name`. None when should_stop()
    turns true between two evaluations."""
    from . import robust

    names, ev, keys, before = held_out(cfg, space, obj)
    log(f"evaluating on {cfg.eval_seeds} held-out noise seeds x {', '.join(names)}")
    sb = stats(ev.evaluate(before, keys), names)
    if should_stop():
        return None
    sa = stats(ev.evaluate(best, keys), names)
    if should_stop():
        return None
    tau_max = float(robust.robot(cfg).tau_max)
    mc = _mc(cfg, name, before, best) if cfg.monte_carlo else None
    if should_stop():
        return None
    res = dict(
        controller=name,
        steps=state["step"],
        steps_requested=cfg.steps,
        tuned=list(space.names),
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
    res["risk"], res["constrain_torque"] = getattr(cfg, "risk", "mean"), getattr(cfg, "constrain_torque", False)
    res["validation"] = res["targets"] = None
    if getattr(cfg, "validate", 0):
        log(f"validating on {cfg.validate} held-out hardware Monte Carlo draws, then the margins")
        v = robust.validation(cfg, name, before, best, log=log, should_stop=should_stop)
        if v is None:
            return None
        res["validation"], res["targets"] = v, robust.verdict(v)
    return res
