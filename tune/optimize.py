"""Tune control gains by gradient descent on log-gains through the differentiable closed loop.

    python -m tune.optimize [--controller NAME|all] [--scenarios S1,S2] [--steps N] [--lr X]
                            [--init gains.json] [--out DIR] [--resume DIR] [--seed N]
                            [--grad forward|reverse] [--monte-carlo N]

Loss (tune/objective.py): mean over the training scenarios of RMSE_Tc + a torque-over-limit
penalty + a chattering penalty (--w-tv; 0 disables it), each scenario simulated with a fixed training
noise key (common random numbers). Adam on u = log g with gradients clipped to a global norm;
a step whose loss or gradient is not finite is rejected (never applied) and the learning rate
halved. The run works in DIR.partial (checkpointed atomically every few steps, so
`--resume DIR` continues a killed run and ends with the same gains) and becomes DIR when
finished: gains.json, history.csv, report.md (before/after on held-out noise seeds), plots.
"""
from __future__ import annotations

import argparse
import csv
import json
import math
import os
import shutil
import sys
import time

import numpy as np

from dcaljax.gainsio import atomic_open, check_out_folder, write_json

DEFAULTS = dict(controller="rdcal_ag", scenarios="S1,S2", steps=150, lr=0.3, seed=0, grad="forward",
                monte_carlo=None, eval_seeds=8, w_tau=1e3, w_tv=0.1, tau_margin=0.02, clip=1.0,
                checkpoint_every=5, n_steps=None, tune=None, box=None, init=None, init_gains=None, plots=True)
SCENARIO_NAMES = ("S1", "S2")
LR_CUT = 0.5            # a rejected step multiplies the learning rate by this
BLOWUP = 10.0           # a step that multiplies the loss by more than this is rejected too
MAX_REJECTS = 12        # consecutive rejected steps before the run stops
ADAM_B2 = 0.99          # short second-moment memory: the early penalty gradients are large
CHECKPOINT = "checkpoint.json"


class UsageError(ValueError):
    """Bad command-line input: exit code 2, one line on stderr."""


def default_tuned(controller: str) -> tuple:
    """The gains tuned by default: every gain of Table 2 (eps, the width of the smooth sign
    surrogate, is a modelling choice and stays fixed)."""
    from dcaljax import controllers as ctl
    return tuple(k for k in ctl.gain_names(controller) if k != "eps")


# ----------------------------------------------------------------------------- the loop

def _optimizer(clip: float):
    import optax
    return optax.chain(optax.clip_by_global_norm(clip), optax.scale_by_adam(b2=ADAM_B2))


def _finite(*xs) -> bool:
    return all(bool(np.all(np.isfinite(np.asarray(x, float)))) for x in xs)


def _leaves_to_json(tree):
    import jax
    return [np.asarray(v).tolist() for v in jax.tree_util.tree_leaves(tree)]


def _leaves_from_json(template, leaves):
    import jax
    import jax.numpy as jnp
    tl, tdef = jax.tree_util.tree_flatten(template)
    if len(tl) != len(leaves):
        raise ValueError("checkpoint optimiser state does not match the optimiser")
    return jax.tree_util.tree_unflatten(tdef, [jnp.asarray(np.asarray(v, np.asarray(t).dtype)) for t, v in zip(tl, leaves)])


def _scalar_terms(terms, names) -> dict:
    """Per-scenario RMSE_Tc and the max peak motor torque of a terms dict, as floats."""
    if "rmse_tc" not in terms:
        return {}
    rm = np.asarray(terms["rmse_tc"], float)
    out = {f"rmse_tc_{n}": float(v) for n, v in zip(names, rm)} if len(names) <= 4 else \
        {"rmse_tc_mean": float(np.mean(rm)), "rmse_tc_max": float(np.max(rm))}
    out["pen_tau"] = float(np.mean(np.asarray(terms["pen_tau"], float)))
    out["pen_tv"] = float(np.mean(np.asarray(terms["pen_tv"], float)))
    out["peak_motor"] = float(np.max(np.asarray(terms["peak_motor"], float)))
    return out


def init_state(vg, u0, *, lr: float, clip: float, names=(), rescue=None, log=print) -> dict:
    """Loop state at u0: loss and gradient there, a fresh optimiser. If the loss at u0 is not
    finite, `rescue(u0)` (when given) proposes a finite start, else ValueError."""
    u0 = np.asarray(u0, np.float64)
    loss, g, t = vg(u0)
    rescued = not _finite(loss, g) and rescue is not None
    if rescued:
        log("starting gains give a non-finite loss (diverged run); searching for a stable start")
        u0 = np.asarray(rescue(u0), np.float64)
        loss, g, t = vg(u0)
    if not _finite(loss, g):
        raise ValueError("the loss or its gradient is not finite at the starting gains")
    opt = _optimizer(clip).init(np.asarray(u0))
    row = dict(step=0, accepted=1, loss=float(loss), **_scalar_terms(t, names),
               grad_norm=float(np.linalg.norm(g)), lr=lr, elapsed_s=0.0)
    return dict(step=0, u=u0.tolist(), loss=float(loss), grad=np.asarray(g, float).tolist(),
                opt_state=_leaves_to_json(opt), lr=float(lr), lr0=float(lr), clip=float(clip),
                best_u=u0.tolist(), best_loss=float(loss), best_step=0, n_rejected=0, consecutive_rejects=0,
                elapsed_s=0.0, history=[row], stopped=None, rescued=rescued)


def run_loop(vg, state: dict, steps: int, *, names=(), save=None, every: int = 5, log=print, tag: str = "",
             halt_after: int | None = None) -> dict:
    """Adam steps on u until state["step"] == steps; returns the new state (a JSON-able dict).

    vg(u) -> (loss, grad, terms). A step proposes u' = u - lr * adam(clip(grad)); a non-finite
    loss or gradient at u', or a loss above BLOWUP times the current one, rejects it (u,
    optimiser state kept) and multiplies lr by LR_CUT.
    save(state) is called every `every` steps and at the end (checkpoint). halt_after: stop
    after that step without saving, as a killed run would (tests of --resume).
    """
    import jax.numpy as jnp
    tx = _optimizer(state["clip"])
    u = jnp.asarray(state["u"], jnp.float64)
    opt = _leaves_from_json(tx.init(u), state["opt_state"])
    g = jnp.asarray(state["grad"], jnp.float64)
    t_start = time.perf_counter() - state["elapsed_s"]
    t_run, step_run = time.perf_counter(), state["step"]
    while state["step"] < steps and state["stopped"] is None and (halt_after is None or state["step"] < halt_after):
        upd, opt_new = tx.update(g, opt, u)
        u_new = u - state["lr"] * upd
        loss, g_new, t = vg(u_new)
        loss, g_new = float(loss), np.asarray(g_new, float)
        state["step"] += 1
        ok = _finite(loss, g_new, u_new) and loss <= BLOWUP * state["loss"]
        gn = float(np.linalg.norm(g_new)) if _finite(g_new) else float("nan")
        if ok:
            u, g, opt = u_new, jnp.asarray(g_new), opt_new
            state.update(u=np.asarray(u).tolist(), loss=loss, grad=g_new.tolist(), opt_state=_leaves_to_json(opt),
                         consecutive_rejects=0)
            if loss < state["best_loss"]:
                state.update(best_u=state["u"], best_loss=loss, best_step=state["step"])
        else:
            state["n_rejected"] += 1
            state["consecutive_rejects"] += 1
            state["lr"] *= LR_CUT
            if state["consecutive_rejects"] >= MAX_REJECTS:
                state["stopped"] = f"{MAX_REJECTS} consecutive non-finite steps"
        state["elapsed_s"] = time.perf_counter() - t_start
        terms = _scalar_terms(t, names) if ok else {}
        state["history"].append(dict(step=state["step"], accepted=int(ok), loss=loss, **terms, grad_norm=gn,
                                     lr=state["lr"], elapsed_s=state["elapsed_s"]))
        rate = (time.perf_counter() - t_run) / max(state["step"] - step_run, 1)
        if ok:
            rm = " ".join(f"{k[8:]} {v:.4f}" for k, v in terms.items() if k.startswith("rmse_tc_"))
            pk = f" | peak {terms['peak_motor']:.1f} N m" if "peak_motor" in terms else ""
            msg = f"loss {loss:.5g} | RMSE_Tc mm {rm}{pk} | |g| {gn:.3g} | lr {state['lr']:.3g}"
        else:
            why = "non-finite loss/gradient" if not _finite(loss, g_new) else f"loss {loss:.3g} > {BLOWUP:g} x current"
            msg = f"REJECTED ({why}), lr -> {state['lr']:.3g}"
        log(f"{tag}step {state['step']}/{steps} {msg} | {state['elapsed_s']:.0f} s, "
            f"ETA {rate * (steps - state['step']):.0f} s")
        if save is not None and (state["step"] % every == 0 or state["step"] >= steps or state["stopped"]):
            save(state)
    return state


def rescue_start(obj, u0, rng, log=print):
    """A finite starting point near u0 for laws whose starting gains diverge: first each gain
    alone scaled by 0.1, 0.3, 3, 10, then random log-normal perturbations of growing size;
    the candidate with the lowest finite loss (one batch_loss call per round)."""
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


# --------------------------------------------------------------------------- the input

class _Parser(argparse.ArgumentParser):
    def error(self, message):
        raise UsageError(message)


def _parser():
    p = _Parser(prog="python -m tune.optimize", description=__doc__.split("\n\n")[0], add_help=True)
    D = DEFAULTS
    p.add_argument("--controller", default=None, help=f"law to tune, or 'all' (default {D['controller']})")
    p.add_argument("--scenarios", default=None, help=f"training scenarios, comma-separated (default {D['scenarios']})")
    p.add_argument("--steps", type=int, default=None, help=f"optimiser steps (default {D['steps']})")
    p.add_argument("--lr", type=float, default=None, help=f"Adam learning rate on log-gains (default {D['lr']})")
    p.add_argument("--init", default=None, metavar="GAINS_JSON", help="start from these gains (default Table 2)")
    p.add_argument("--out", default=None, help="output folder (default out/tuned)")
    p.add_argument("--resume", default=None, metavar="DIR", help="continue the (killed or finished) run of DIR")
    p.add_argument("--seed", type=int, default=None, help="seed of the training / held-out noise keys (default 0)")
    p.add_argument("--grad", default=None, choices=("forward", "reverse"), help="gradient mode (default forward)")
    p.add_argument("--monte-carlo", type=int, default=None, metavar="N",
                   help="train on N scenarios of dcaljax.montecarlo.sample_scenarios instead of --scenarios")
    p.add_argument("--tune", default=None, help="comma-separated gains to tune (default: all but eps)")
    p.add_argument("--eval-seeds", type=int, default=None, help=f"held-out noise seeds (default {D['eval_seeds']})")
    p.add_argument("--w-tau", type=float, default=None, help=f"weight of the torque penalty (default {D['w_tau']:g})")
    p.add_argument("--w-tv", type=float, default=None,
                   help=f"weight of the chattering penalty, 0 to disable (default {D['w_tv']:g})")
    p.add_argument("--tau-margin", type=float, default=None,
                   help=f"penalise torque above (1 - margin) x limit (default {D['tau_margin']})")
    p.add_argument("--box", type=float, default=None, help="keep each gain within [g0/F, g0 F] (default: unbounded)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing output folder")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--n-steps", type=int, default=None, help=argparse.SUPPRESS)       # task horizon (tests)
    p.add_argument("--halt-after", type=int, default=None, help=argparse.SUPPRESS)    # stop as if killed (tests)
    p.add_argument("--checkpoint-every", type=int, default=None, help=argparse.SUPPRESS)
    return p


def _positive_int(name, v):
    if v is not None and v <= 0:
        raise UsageError(f"{name} must be a positive integer, got {v}")


def _finite_positive(name, v, strict=True):
    if v is not None and not (math.isfinite(v) and (v > 0 if strict else v >= 0)):
        raise UsageError(f"{name} must be finite and {'positive' if strict else 'non-negative'}, got {v!r}")


def _check_out(out: str):
    """out a folder that can be written (`check_out_folder`), whose parent lets it be replaced."""
    a = os.path.abspath(out)
    try:
        check_out_folder(os.path.dirname(a))
        check_out_folder(a)
    except ValueError as e:
        raise UsageError(f"--out: {e}") from None
    if os.path.isdir(a) and not os.access(os.path.dirname(a), os.W_OK | os.X_OK):
        raise UsageError(f"--out {out} is not writable")


def config_from_args(a) -> dict:
    """Validated configuration (JSON-able) of a fresh run; UsageError on bad input."""
    from dcaljax import controllers as ctl
    from dcaljax.gainsio import load_gains
    from .parameterization import make_space
    cfg = dict(DEFAULTS)
    for k in ("controller", "scenarios", "steps", "lr", "seed", "grad", "monte_carlo", "eval_seeds", "w_tau",
              "w_tv", "tau_margin", "box", "n_steps", "checkpoint_every", "tune", "init"):
        v = getattr(a, k)
        if v is not None:
            cfg[k] = v
    cfg["plots"] = not a.no_plots
    _positive_int("--steps", cfg["steps"])
    _positive_int("--eval-seeds", cfg["eval_seeds"])
    _positive_int("--monte-carlo", cfg["monte_carlo"])
    _positive_int("--n-steps", cfg["n_steps"])
    _positive_int("--checkpoint-every", cfg["checkpoint_every"])
    _finite_positive("--lr", cfg["lr"])
    _finite_positive("--w-tau", cfg["w_tau"], strict=False)
    _finite_positive("--w-tv", cfg["w_tv"], strict=False)
    if not (math.isfinite(cfg["tau_margin"]) and 0 <= cfg["tau_margin"] < 1):
        raise UsageError(f"--tau-margin must be in [0, 1), got {cfg['tau_margin']!r}")
    if cfg["box"] is not None and not (math.isfinite(cfg["box"]) and cfg["box"] > 1):
        raise UsageError(f"--box must be finite and > 1, got {cfg['box']!r}")
    if cfg["seed"] < 0:
        raise UsageError(f"--seed must be non-negative, got {cfg['seed']}")
    if cfg["n_steps"] is not None:
        from dcaljax.trajectory import default_horizon
        if cfg["n_steps"] > default_horizon():
            raise UsageError(f"--n-steps must be at most {default_horizon()}, got {cfg['n_steps']}")
    init_name = None
    if cfg["init"] is not None:
        try:
            init_name, cfg["init_gains"] = load_gains(cfg["init"])
        except ValueError as e:
            raise UsageError(f"--init: {e}") from None
        if a.controller is None:
            cfg["controller"] = init_name
    c = cfg["controller"]
    if c == "all":
        if init_name is not None:
            raise UsageError("--init holds the gains of one law; it cannot be combined with --controller all")
        if cfg["tune"] is not None:
            raise UsageError("--tune names gains of one law; it cannot be combined with --controller all")
        cfg["controllers"] = list(ctl.NAMES)
    else:
        try:
            ctl.check_name(c)
        except ValueError as e:
            raise UsageError(str(e) + " or 'all'") from None
        if init_name is not None and init_name != c:
            raise UsageError(f"--init holds gains of {init_name!r}, not of --controller {c!r}")
        cfg["controllers"] = [c]
    scen = [s.strip() for s in cfg["scenarios"].split(",") if s.strip()]
    if not scen:
        raise UsageError("--scenarios is empty; choose from " + ", ".join(SCENARIO_NAMES))
    bad = [s for s in scen if s not in SCENARIO_NAMES]
    if bad:
        raise UsageError(f"unknown scenario(s) {', '.join(bad)}; choose from {', '.join(SCENARIO_NAMES)}")
    if len(set(scen)) != len(scen):
        raise UsageError(f"--scenarios repeats a name: {cfg['scenarios']}")
    cfg["scenarios"] = scen
    if cfg["tune"] is not None:
        cfg["tune"] = [s.strip() for s in cfg["tune"].split(",") if s.strip()]
    for c in cfg["controllers"]:  # every space must build (unknown gains, zero tuned gains, bounds)
        try:
            make_space(c, base=cfg["init_gains"], tune=cfg["tune"] or default_tuned(c), box=cfg["box"])
        except ValueError as e:
            raise UsageError(f"{'--init' if cfg['init'] else '--tune'}: {e}") from None
    cfg["out"] = a.out or os.path.join("out", "tuned")
    _check_out(cfg["out"])
    if os.path.exists(cfg["out"]) and not a.overwrite:
        raise UsageError(f"--out {cfg['out']} exists; pass --overwrite to replace it or --resume {cfg['out']}")
    if os.path.exists(_partial(cfg["out"])):
        raise UsageError(f"an unfinished run is in {_partial(cfg['out'])}; continue it with --resume {cfg['out']} "
                         "or delete that folder")
    return cfg


def _partial(out: str) -> str:
    return os.path.abspath(out).rstrip(os.sep) + ".partial"


def config_for_resume(a) -> tuple[dict, str, bool]:
    """(config, work dir, finished) of --resume DIR; only --steps, --no-plots, --halt-after may be given."""
    given = [k for k in ("controller", "scenarios", "lr", "init", "out", "seed", "grad", "monte_carlo", "tune",
                         "eval_seeds", "w_tau", "w_tv", "tau_margin", "box", "n_steps", "checkpoint_every")
             if getattr(a, k) is not None]
    if given or a.overwrite:
        opts = ", ".join("--" + k.replace("_", "-") for k in given + (["overwrite"] if a.overwrite else []))
        raise UsageError(f"--resume takes its settings from the run's config.json; do not pass {opts}")
    _positive_int("--steps", a.steps)
    d = a.resume
    work, finished = (_partial(d), False) if os.path.isdir(_partial(d)) else (os.path.abspath(d), True)
    path = os.path.join(work, "config.json")
    try:
        with open(path) as f:
            cfg = json.load(f)
    except (OSError, json.JSONDecodeError) as e:
        raise UsageError(f"--resume {d}: no readable run there ({path}: {getattr(e, 'strerror', None) or e})") from None
    if not isinstance(cfg, dict) or set(DEFAULTS) - set(cfg) or "controllers" not in cfg:
        raise UsageError(f"--resume {d}: {path} is not a tune.optimize configuration")
    if not os.access(os.path.dirname(work), os.W_OK | os.X_OK) or not os.access(work, os.W_OK | os.X_OK):
        raise UsageError(f"--resume {d}: the folder is not writable")
    if a.steps is not None:
        cfg["steps"] = a.steps
    if a.no_plots:
        cfg["plots"] = False
    cfg["out"] = d
    return cfg, work, finished


# ------------------------------------------------------------------------------ files

def write_history(path, history):
    """history.csv (one row per step, the union of the rows' keys as columns), written atomically."""
    cols = []
    for row in history:
        cols += [k for k in row if k not in cols]
    with atomic_open(path, newline="") as f:
        w = csv.DictWriter(f, cols, restval="")
        w.writeheader()
        for row in history:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in row.items()})


# ------------------------------------------------------------------------- one law

def _mc_scenarios(cfg):
    import jax
    from dcaljax.montecarlo import sample_scenarios
    root = jax.random.key(cfg["seed"])
    train = sample_scenarios(jax.random.fold_in(root, 101), cfg["monte_carlo"])
    held = sample_scenarios(jax.random.fold_in(root, 202), max(cfg["monte_carlo"], 32))
    unstack = lambda sc, n: [jax.tree_util.tree_map(lambda a: a[i], sc) for i in range(n)]
    return unstack(train, cfg["monte_carlo"]), held


def tune_law(cfg, name, work, log=print, halt_after=None) -> dict | None:
    """Tune law `name` in folder `work` (resuming its checkpoint if any); returns the results
    of `finish` (evaluation) or None when halted early."""
    from .objective import Objective, training_keys
    from .parameterization import from_params, make_space, to_floats, to_params
    space = make_space(name, base=cfg["init_gains"],
                       tune=cfg["tune"] or default_tuned(name), box=cfg["box"])
    if cfg["monte_carlo"]:
        train, _ = _mc_scenarios(cfg)
        names = tuple(f"mc{i}" for i in range(len(train)))
    else:
        train, names = list(cfg["scenarios"]), tuple(cfg["scenarios"])
    obj = Objective(space, train, n_steps=cfg["n_steps"], seed=cfg["seed"], w_tau=cfg["w_tau"], w_tv=cfg["w_tv"],
                    tau_margin=cfg["tau_margin"], names=names, keys=training_keys(cfg["seed"], len(train)))
    vg = obj.value_and_grad(cfg["grad"])
    ck = os.path.join(work, CHECKPOINT)
    tag = f"[{name}] " if len(cfg["controllers"]) > 1 else ""
    if os.path.exists(ck):
        with open(ck) as f:
            state = json.load(f)
        log(f"{tag}resuming at step {state['step']} (lr {state['lr']:.3g})")
        rng_state = state["rng"]
    else:
        rng = np.random.default_rng(cfg["seed"])
        t0 = time.perf_counter()
        state = init_state(vg, to_params(space, space.base_gains()), lr=cfg["lr"], clip=cfg["clip"], names=names,
                           rescue=lambda u: rescue_start(obj, u, rng, log), log=log)
        state["rng"] = rng.bit_generator.state
        state["init_u"] = state["u"]
        state["compile_s"] = time.perf_counter() - t0
        h = state["history"][0]
        log(f"{tag}step 0 loss {h['loss']:.5g} ({state['compile_s']:.1f} s with compilation)")
        write_json(ck, state)
        rng_state = state["rng"]

    def save(s):
        s["rng"] = rng_state
        write_json(ck, s)
        write_history(os.path.join(work, "history.csv"), s["history"])

    state = run_loop(vg, state, cfg["steps"], names=names, save=save, every=cfg["checkpoint_every"], log=log,
                     tag=tag, halt_after=halt_after)
    if state["step"] < cfg["steps"] and state["stopped"] is None:
        return None  # halted: the checkpoint holds the last saved step
    if state["stopped"]:
        log(f"{tag}stopped early: {state['stopped']}")
    best = to_floats(from_params(space, np.asarray(state["best_u"])))
    start = to_floats(from_params(space, np.asarray(state["init_u"])))
    from .report import finish
    return finish(cfg, name, space, obj, start, best, state, work, log=log)


# --------------------------------------------------------------------------- main

def run(cfg, work, log=print, halt_after=None) -> bool:
    """Run (or continue) every law of cfg in `work`; True when all are finished."""
    os.makedirs(work, exist_ok=True)
    if not os.path.exists(os.path.join(work, "config.json")):
        write_json(os.path.join(work, "config.json"), cfg)
    many = len(cfg["controllers"]) > 1
    results = {}
    for name in cfg["controllers"]:
        d = os.path.join(work, name) if many else work
        os.makedirs(d, exist_ok=True)
        done = os.path.join(d, "results.json")
        if os.path.exists(done):
            with open(done) as f:
                r = json.load(f)
            if r.get("steps") == cfg["steps"]:
                results[name] = r
                continue
            os.unlink(done)
        r = tune_law(cfg, name, d, log=log, halt_after=halt_after)
        if r is None:
            return False
        results[name] = r
    if many:
        from .report import write_comparison
        write_comparison(cfg, results, work)
    return True


def main(argv=None) -> int:
    t0 = time.perf_counter()
    try:
        a = _parser().parse_args(argv)
        _positive_int("--halt-after", a.halt_after)
        if a.resume is not None:
            cfg, work, finished = config_for_resume(a)
        else:
            cfg = config_from_args(a)
            work, finished = _partial(cfg["out"]), False
    except UsageError as e:
        sys.stderr.write(f"tune.optimize: error: {e}\n")
        return 2
    out = os.path.abspath(cfg["out"])
    if finished:  # a finished run: extend it in DIR.partial if --steps grew
        with open(os.path.join(work, "config.json")) as f:
            old = json.load(f)["steps"]
        if cfg["steps"] <= old:
            print(f"{cfg['out']} is already finished ({old} steps); nothing to do")
            return 0
        os.replace(out, _partial(out))
        work = _partial(out)
    if a.resume is not None:
        write_json(os.path.join(work, "config.json"), cfg)
    try:
        ok = run(cfg, work, log=lambda s: print(s, flush=True), halt_after=a.halt_after)
    except KeyboardInterrupt:
        sys.stderr.write(f"tune.optimize: interrupted; continue with: python -m tune.optimize --resume {cfg['out']}\n")
        return 130
    except (OSError, ValueError) as e:
        if not any(CHECKPOINT in fs for _, _, fs in os.walk(work)):
            shutil.rmtree(work, ignore_errors=True)  # nothing to resume: leave no folder behind
        what = "cannot write the output" if isinstance(e, OSError) else "tuning failed"
        sys.stderr.write(f"tune.optimize: error: {what}: {e}\n")
        return 1
    if not ok:
        print(f"halted; continue with: python -m tune.optimize --resume {cfg['out']}")
        return 0
    if os.path.exists(out):  # --overwrite (checked at the start)
        trash = f"{out}.old{os.getpid()}"
        os.replace(out, trash)
        os.replace(work, out)
        shutil.rmtree(trash)
    else:
        os.replace(work, out)
    print(f"wrote {cfg['out']} in {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
