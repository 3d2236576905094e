"""Tune control gains on log-gains through the differentiable closed loop.

    python -m tune.optimize [--method lm|adam|cmaes|random] [--controller NAME|all]
                            [--scenarios S1,S2] [--steps N] [--time-limit S] [--per-joint]
                            [--init gains.json] [--out DIR] [--resume DIR] [--seed N]
                            [--grad forward|reverse] [--lr X] [--monte-carlo N] [--devices N]

Loss (tune/objective.py): mean over the training scenarios of RMSE_Tc + a torque-over-limit
penalty + a chattering penalty (--w-tv; 0 disables it), each scenario simulated with a fixed training
noise key (common random numbers). Methods (tune/methods/): `lm` (default) Levenberg-Marquardt
with Gauss-Newton curvature from forward-mode Jacobians after a short batched random warm-up;
`adam` gradient descent with clipped gradients; `cmaes` CMA-ES (needs the bench extra);
`random` random search. A step whose loss is not finite, or blows up, is never applied
(tune/loop.py). The run works in DIR.partial (checkpointed atomically; Ctrl-C or SIGTERM
checkpoints at the next step and stops, so `--resume DIR` continues an interrupted or killed run
and ends with the same gains) and becomes DIR when finished: gains.json, history.csv, report.md
(before/after on held-out noise seeds in S1 and S2, or in S1-hw and S2-hw when trained on those:
tune/report.py `eval_names`), results.json, config.json, checkpoint.json, plots, and
the manifest of the files it wrote (dcaljax.cli: `--overwrite` replaces only such a folder).
"""
from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import sys
import time
from typing import Optional

import numpy as np

from dcaljax import cli

NAME = "tune.optimize"
PROG = "python -m tune.optimize"
DEFAULTS = dict(controller="rdcal_ag", scenarios="S1,S2", method="lm", steps=None, lr=0.3, seed=0, grad="forward",
                monte_carlo=None, eval_seeds=8, w_tau=1e3, w_tv=0.1, tau_margin=0.02, clip=1.0,
                checkpoint_every=1, n_steps=None, tune=None, box=None, init=None, plots=True,
                per_joint=False, time_limit=None, warmup=None, popsize=None, sigma=None,
                out=os.path.join("out", "tuned"), schedule=None)
STEPS = {"lm": 25, "adam": 150, "cmaes": 150, "random": 150}  # default --steps of each method
LR_CUT = 0.5            # a rejected Adam step multiplies the learning rate by this
BLOWUP = 10.0           # a step that multiplies the loss by more than this is rejected too
ADAM_B2 = 0.99          # short second-moment memory: the early penalty gradients are large
CHECKPOINT = "checkpoint.json"
CONFIG = "config.json"
RESULTS = "results.json"
ALL_LAWS = ("dcal", "arise", "rdcal_ag", "dcal_sliding")  # --controller all: dcaljax.controllers.PAPER
UsageError = cli.UsageError
# options of a fresh run (not accepted with --resume) and the methods each one applies to
RUN_OPTIONS = ("controller", "scenarios", "method", "lr", "init", "out", "seed", "grad", "monte_carlo", "tune",
               "eval_seeds", "w_tau", "w_tv", "tau_margin", "box", "n_steps", "checkpoint_every", "time_limit",
               "warmup", "popsize", "sigma", "schedule")
METHOD_ONLY = {"lr": ("adam",), "grad": ("adam",), "warmup": ("lm",), "popsize": ("lm", "cmaes", "random"),
               "sigma": ("lm", "cmaes", "random")}


def default_tuned(controller: str) -> tuple:
    """The gains tuned by default: every gain of Table 2 (eps, the width of the smooth sign
    surrogate, is a modelling choice and stays fixed)."""
    from dcaljax import controllers as ctl
    return tuple(k for k in ctl.gain_names(controller) if k != "eps")


# ------------------------------------------------------------------------ configuration

@dataclasses.dataclass(frozen=True)
class Config:
    """One tuning run: laws `controllers` (`controller` as given: a law or 'all') tuned by
    `method` for `steps` steps on the training `scenarios` (or `monte_carlo` sampled ones) with
    noise `seed`; loss weights `w_tau`, `w_tv`, torque margin `tau_margin`; gains `tune` (None:
    all but eps) from `init_gains` (None: Table 2; read from file `init`), within a factor `box`,
    per joint or shared; Adam's `lr`, `clip`, `grad`; lm / cmaes / random's `warmup`, `popsize`,
    `sigma` (None: the method's default); `eval_seeds` held-out seeds; task horizon `n_steps`
    (None: full); a checkpoint every `checkpoint_every` steps; `time_limit` seconds; `plots`;
    on `devices` host devices (a resumed run must use as many)."""
    controller: str
    controllers: tuple[str, ...]
    scenarios: tuple[str, ...]
    method: str
    steps: int
    lr: float
    seed: int
    grad: str
    monte_carlo: Optional[int]
    eval_seeds: int
    w_tau: float
    w_tv: float
    tau_margin: float
    clip: float
    checkpoint_every: int
    n_steps: Optional[int]
    tune: Optional[tuple[str, ...]]
    box: Optional[float]
    init: Optional[str]
    init_gains: Optional[dict]
    plots: bool
    per_joint: bool
    time_limit: Optional[float]
    warmup: Optional[int]
    popsize: Optional[int]
    sigma: Optional[float]
    devices: int
    schedule: Optional[str] = None

    def check(self):
        """ValueError naming the option of the first bad field."""
        from dcaljax import controllers as ctl
        from dcaljax.scenarios import NAMES as SCENARIOS
        from .methods import NAMES as METHODS

        def need(ok, opt, what, v):
            if not ok:
                raise ValueError(f"--{opt.replace('_', '-')} must be {what}, got {v!r}")
        pos = lambda v: isinstance(v, int) and not isinstance(v, bool) and v > 0
        fin = lambda v: isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
        need(self.method in METHODS, "method", f"one of {', '.join(METHODS)}", self.method)
        need(self.grad in ("forward", "reverse"), "grad", "forward or reverse", self.grad)
        for k in ("steps", "eval_seeds", "checkpoint_every", "devices"):
            need(pos(getattr(self, k)), k, "a positive integer", getattr(self, k))
        for k in ("monte_carlo", "n_steps", "popsize"):
            need(getattr(self, k) is None or pos(getattr(self, k)), k, "a positive integer", getattr(self, k))
        need(self.warmup is None or (isinstance(self.warmup, int) and self.warmup >= 0), "warmup",
             "a non-negative integer", self.warmup)
        need(isinstance(self.seed, int) and self.seed >= 0, "seed", "a non-negative integer", self.seed)
        for k in ("lr", "clip"):
            need(fin(getattr(self, k)) and getattr(self, k) > 0, k, "finite and positive", getattr(self, k))
        for k in ("sigma", "time_limit"):
            v = getattr(self, k)
            need(v is None or (fin(v) and v > 0), k, "finite and positive", v)
        for k in ("w_tau", "w_tv"):
            need(fin(getattr(self, k)) and getattr(self, k) >= 0, k, "finite and non-negative", getattr(self, k))
        need(fin(self.tau_margin) and 0 <= self.tau_margin < 1, "tau_margin", "in [0, 1)", self.tau_margin)
        need(self.box is None or (fin(self.box) and self.box > 1), "box", "finite and > 1", self.box)
        if self.n_steps is not None:
            from dcaljax.trajectory import default_horizon
            need(self.n_steps <= default_horizon(), "n_steps", f"at most {default_horizon()}", self.n_steps)
        cli.names(",".join(self.scenarios), SCENARIOS, "--scenarios", "scenario")
        want = ALL_LAWS if self.controller == "all" else (self.controller,)
        if self.controller != "all":
            try:
                ctl.check_name(self.controller)
            except ValueError as e:
                raise ValueError(f"--controller: {e} or 'all'") from None
        if tuple(self.controllers) != want:
            raise ValueError(f"controllers {list(self.controllers)} do not match --controller {self.controller}")
        if self.controller == "all" and (self.tune is not None or self.init_gains is not None):
            raise ValueError("--tune and --init name gains of one law; they cannot be combined with --controller all")
        if self.tune is not None:
            cli.names(",".join(self.tune), ctl.gain_names(self.controller), "--tune", "gain")
        need(self.schedule in (None, "carry"), "schedule", "carry (or absent)", self.schedule)
        if self.schedule and self.monte_carlo:
            raise ValueError("--schedule cannot be combined with --monte-carlo: the held-out Monte Carlo study "
                             "runs gains constant over the task")
        if (self.init is None) != (self.init_gains is None):
            raise ValueError("init and init_gains must be given together")
        for name in self.controllers:  # every space must build (unknown gains, zero tuned gains, bounds)
            try:
                space_of(self, name)
            except ValueError as e:
                raise ValueError(f"{'--init' if self.init else '--tune'}: {e}") from None


def space_of(cfg: Config, name: str):
    """The GainSpace of law `name` under cfg (start gains, tuned names, box, per joint, schedule)."""
    from dcaljax.simulation import schedule_phases
    from .parameterization import make_space
    return make_space(name, base=cfg.init_gains, tune=cfg.tune or default_tuned(name), box=cfg.box,
                      per_joint=cfg.per_joint, phases=schedule_phases(cfg.schedule))


def method_options(cfg: Config) -> dict:
    """The options of cfg's method: its defaults, overridden by the configuration's."""
    from .methods import get
    o = get(cfg.method).defaults
    if cfg.method == "adam":
        o.update(lr=cfg.lr, clip=cfg.clip, grad=cfg.grad, b2=ADAM_B2, lr_cut=LR_CUT, blowup=BLOWUP)
    for k in ("warmup", "popsize", "sigma"):
        if getattr(cfg, k) is not None and k in o:
            o[k] = getattr(cfg, k)
    if cfg.method == "cmaes" and cfg.sigma is not None:
        o["sigma0"] = cfg.sigma
    if "seed" in o:
        o["seed"] = cfg.seed
    return o


# --------------------------------------------------------------------------- the input

def _parser():
    p = cli.Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    D = DEFAULTS
    p.add_argument("--method", default=None, choices=("lm", "adam", "cmaes", "random"),
                   help=f"tuning method (default {D['method']}; see tune/methods/)")
    p.add_argument("--controller", type=cli.non_empty, default=None,
                   help=f"law to tune, or 'all' (default {D['controller']})")
    p.add_argument("--scenarios", default=None, help=f"training scenarios, comma-separated (default {D['scenarios']})")
    p.add_argument("--steps", type=cli.positive_int, default=None,
                   help="iterations (default " + ", ".join(f"{k} {v}" for k, v in STEPS.items()) + ")")
    p.add_argument("--time-limit", type=cli.positive_float, default=None, metavar="S",
                   help="stop the optimisation after S seconds (compilation included)")
    p.add_argument("--per-joint", action="store_true", help="tune each gain on each joint separately (4x the gains)")
    p.add_argument("--lr", type=cli.positive_float, default=None,
                   help=f"Adam learning rate on log-gains (default {D['lr']})")
    p.add_argument("--warmup", type=cli.non_negative_int, default=None,
                   help="lm: batched random warm-up iterations (default 3)")
    p.add_argument("--popsize", type=cli.positive_int, default=None,
                   help="lm warm-up / cmaes / random: points per iteration")
    p.add_argument("--sigma", type=cli.positive_float, default=None,
                   help="lm warm-up / cmaes / random: spread of the sampled points in log-gain units")
    p.add_argument("--init", type=cli.non_empty, default=None, metavar="GAINS_JSON",
                   help="start from these gains (default Table 2)")
    p.add_argument("--out", type=cli.non_empty, default=None, help=f"output folder (default {D['out']})")
    p.add_argument("--overwrite", action="store_true", help=f"replace an output folder written by {NAME}")
    p.add_argument("--resume", type=cli.non_empty, default=None, metavar="DIR",
                   help="continue the interrupted (or finished, with more --steps) run of DIR")
    p.add_argument("--seed", type=cli.non_negative_int, default=None,
                   help="seed of the training / held-out noise keys (default 0)")
    p.add_argument("--grad", default=None, choices=("forward", "reverse"), help="gradient mode (default forward)")
    p.add_argument("--monte-carlo", type=cli.positive_int, default=None, metavar="N",
                   help="train on N scenarios of dcaljax.montecarlo.sample_scenarios instead of --scenarios")
    p.add_argument("--tune", default=None, help="comma-separated gains to tune (default: all but eps)")
    p.add_argument("--eval-seeds", type=cli.positive_int, default=None,
                   help=f"held-out noise seeds (default {D['eval_seeds']})")
    p.add_argument("--w-tau", type=cli.finite_float, default=None,
                   help=f"weight of the torque penalty (default {D['w_tau']:g})")
    p.add_argument("--w-tv", type=cli.finite_float, default=None,
                   help=f"weight of the chattering penalty, 0 to disable (default {D['w_tv']:g})")
    p.add_argument("--tau-margin", type=cli.finite_float, default=None,
                   help=f"penalise torque above (1 - margin) x limit (default {D['tau_margin']})")
    p.add_argument("--box", type=cli.finite_float, default=None,
                   help="keep each gain within [g0/F, g0 F] (default: unbounded)")
    p.add_argument("--devices", type=cli.positive_int, default=None, metavar="N",
                   help="host devices the scenarios are spread over (default: one per core; "
                        "--resume uses the run's own)")
    p.add_argument("--schedule", default=None, choices=("carry",),
                   help="schedule every gain over the task's two phases: empty / carrying an object "
                        "(twice the parameters; gains.json is read back with dcaljax.load_schedule)")
    p.add_argument("--no-plots", action="store_true")
    p.add_argument("--n-steps", type=cli.positive_int, default=None, help=argparse.SUPPRESS)       # task horizon (tests)
    p.add_argument("--halt-after", type=cli.positive_int, default=None, help=argparse.SUPPRESS)    # stop as if killed
    p.add_argument("--checkpoint-every", type=cli.positive_int, default=None, help=argparse.SUPPRESS)
    return p


def config_from_args(a, devices: int) -> Config:
    """Validated configuration of a fresh run; UsageError on bad input."""
    from dcaljax.gainsio import load_gains
    D = DEFAULTS
    pick = lambda k: getattr(a, k) if getattr(a, k) is not None else D[k]
    m = pick("method")
    for k, ok in METHOD_ONLY.items():
        if getattr(a, k) is not None and m not in ok:
            raise UsageError(f"--{k} does not apply to --method {m}")
    init_name, init_gains = None, None
    if a.init is not None:
        try:
            init_name, g = load_gains(a.init)
        except ValueError as e:
            raise UsageError(f"--init: {e}") from None
        init_gains = {k: np.asarray(v, float).tolist() if np.ndim(v) else float(v) for k, v in g.items()}
    c = a.controller if a.controller is not None else (init_name or D["controller"])
    if c == "all" and init_name is not None:
        raise UsageError("--init holds the gains of one law; it cannot be combined with --controller all")
    if c == "all" and a.tune is not None:
        raise UsageError("--tune names gains of one law; it cannot be combined with --controller all")
    if init_name is not None and init_name != c:
        raise UsageError(f"--init holds gains of {init_name!r}, not of --controller {c!r}")
    from dcaljax.scenarios import NAMES as SCENARIOS
    scen = cli.names(pick("scenarios"), SCENARIOS, "--scenarios", "scenario")
    tune = None
    if a.tune is not None:
        from dcaljax import controllers as ctl
        try:
            ctl.check_name(c)
        except ValueError as e:
            raise UsageError(f"--controller: {e} or 'all'") from None
        tune = cli.names(a.tune, ctl.gain_names(c), "--tune", "gain")
    cfg = Config(controller=c, controllers=ALL_LAWS if c == "all" else (c,), scenarios=scen, method=m,
                 steps=a.steps if a.steps is not None else STEPS[m], lr=pick("lr"), seed=pick("seed"),
                 grad=pick("grad"), monte_carlo=a.monte_carlo, eval_seeds=pick("eval_seeds"), w_tau=pick("w_tau"),
                 w_tv=pick("w_tv"), tau_margin=pick("tau_margin"), clip=D["clip"],
                 checkpoint_every=pick("checkpoint_every"), n_steps=a.n_steps, tune=tune, box=a.box, init=a.init,
                 init_gains=init_gains, plots=not a.no_plots, per_joint=bool(a.per_joint),
                 time_limit=a.time_limit, warmup=a.warmup, popsize=a.popsize, sigma=a.sigma, devices=devices,
                 schedule=a.schedule)
    try:
        cfg.check()
    except UsageError:
        raise
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg


def _law_dir(cfg: Config, name: str) -> str:
    """The subfolder of law `name` inside the output folder ('' for a single law)."""
    return name + "/" if len(cfg.controllers) > 1 else ""


def _read_state(path, remedy):
    """The JSON of a checkpoint / results file, or a UsageError naming it with `remedy`."""
    return cli.read_json(path, remedy, "file")


def check_folder(cfg: Config, folder: str, remedy: str) -> dict:
    """Check every law's checkpoint (and results) in `folder` against cfg before any step:
    readable, of cfg's method, law and number of gains, consistent in itself. Returns
    {law: checkpoint state or None}. UsageError naming the file and `remedy` otherwise."""
    states = {}
    for name in cfg.controllers:
        d = os.path.join(folder, _law_dir(cfg, name))
        ck = os.path.join(d, CHECKPOINT)
        states[name] = None
        if os.path.exists(ck):
            s = _read_state(ck, remedy)
            size = space_of(cfg, name).size
            bad = _checkpoint_problem(s, cfg, name, size)
            if bad:
                raise UsageError(f"{ck} does not belong to the run of {os.path.join(folder, CONFIG)}: {bad}; {remedy}")
            states[name] = s
        res = os.path.join(d, RESULTS)
        if os.path.exists(res):
            r = _read_state(res, remedy)
            if not isinstance(r, dict) or r.get("controller") != name or not isinstance(r.get("steps"), int):
                raise UsageError(f"{res} is not the results of {name} in this run; {remedy}")
            if states[name] is None:
                raise UsageError(f"{res} has no {CHECKPOINT} beside it; {remedy}")
    return states


def _checkpoint_problem(s, cfg: Config, name: str, size: int) -> Optional[str]:
    """What is wrong with checkpoint state s for law `name` of cfg (None: nothing)."""
    if not isinstance(s, dict):
        return "not a checkpoint (a JSON object was expected)"
    keys = ("method", "step", "m", "init_u", "best_u", "best_loss", "best_step", "history", "elapsed_s", "stopped")
    missing = [k for k in keys if k not in s]
    if missing:
        return f"missing {', '.join(missing)}"
    if s["method"] != cfg.method:
        return f"it is a checkpoint of --method {s['method']}, the run's is {cfg.method}"
    if s.get("controller", name) != name:
        return f"it is a checkpoint of {s['controller']}, not of {name}"
    for k in ("best_u", "init_u"):
        v = s[k]
        if not isinstance(v, list) or len(v) != size or not all(isinstance(x, (int, float)) for x in v):
            return f"{k} is not {size} numbers (the gains of {name} in this run)"
    if not isinstance(s["m"], dict) or len(s["m"].get("u", ())) != size:
        return f"the method state does not hold {size} gains"
    st = s["step"]
    if not isinstance(st, int) or isinstance(st, bool) or st < 0:
        return f"step {st!r} is not a non-negative integer"
    if not isinstance(s["history"], list) or len(s["history"]) != st + 1:
        return f"its history does not hold steps 0..{st}"
    return None


# ------------------------------------------------------------------------------ files

def write_history(f, history):
    """history.csv (one row per step, the union of the rows' keys as columns) into open file f."""
    cols = []
    for row in history:
        cols += [k for k in row if k not in cols]
    w = csv.DictWriter(f, cols, restval="")
    w.writeheader()
    for row in history:
        w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v) for k, v in row.items()})


# ------------------------------------------------------------------------- one law

def build_objective(cfg: Config, name):
    """(GainSpace, Objective) of law `name` under configuration cfg."""
    from .objective import Objective, training_keys
    from .report import mc_scenarios
    space = space_of(cfg, name)
    if cfg.monte_carlo:
        train, _ = mc_scenarios(cfg)
        names = tuple(f"mc{i}" for i in range(len(train)))
    else:
        train, names = list(cfg.scenarios), tuple(cfg.scenarios)
    obj = Objective(space, train, n_steps=cfg.n_steps, seed=cfg.seed, w_tau=cfg.w_tau, w_tv=cfg.w_tv,
                    tau_margin=cfg.tau_margin, names=names, keys=training_keys(cfg.seed, len(train)))
    return space, obj


def _never():
    return False


def tune_law(cfg: Config, name, out: cli.OutputFolder, state=None, log=print, halt_after=None,
             should_stop=_never) -> dict | None:
    """Tune law `name` into `out` (continuing checkpoint `state` if given); returns the results
    of `report.finish` (evaluation) or None when halted or stopped before the end."""
    from . import loop
    from .methods import get
    from .parameterization import from_params, to_floats, to_params
    from .report import finish, prepare
    sub = _law_dir(cfg, name)
    space, obj = build_objective(cfg, name)
    method, opts = get(cfg.method), method_options(cfg)
    tag = f"[{name}] " if len(cfg.controllers) > 1 else ""
    if state is not None:
        log(f"{tag}resuming {cfg.method} at step {state['step']}")
    else:
        state = loop.start(cfg.method, method, obj, to_params(space, space.base_gains()), opts,
                           rescue_seed=cfg.seed, log=log)
        state["controller"] = name
        log(f"{tag}{cfg.method} on {space.size} log-gains: step 0 loss {state['history'][0]['loss']:.5g} "
            f"({state['compile_s']:.1f} s with compilation)")
        out.write_json(sub + CHECKPOINT, state)

    def save(s):
        out.write_json(sub + CHECKPOINT, s)
        with out.open(sub + "history.csv", newline="") as f:
            write_history(f, s["history"])

    import threading
    pre = threading.Thread(target=prepare, args=(cfg, name, space, obj))  # compiles on the core the loop leaves idle
    if halt_after is None:  # (a run halted as if killed never evaluates)
        pre.start()
    try:
        state = loop.run(method, obj, state, cfg.steps, opts=opts, save=save, every=cfg.checkpoint_every, log=log,
                         tag=tag, halt_after=halt_after, time_limit=cfg.time_limit, should_stop=should_stop)
    finally:
        if pre.is_alive():
            pre.join()
    if state["step"] < cfg.steps and state["stopped"] is None:
        return None  # halted or interrupted: the checkpoint holds the last saved step
    if should_stop():
        return None  # interrupted before the evaluation: the checkpoint holds the last step
    if state["stopped"]:
        log(f"{tag}stopped early: {state['stopped']}")
    best = to_floats(from_params(space, np.asarray(state["best_u"])))
    start = to_floats(from_params(space, np.asarray(state["init_u"])))
    return finish(cfg, name, space, obj, start, best, state, lambda f: out.path_of(sub + f), log=log,
                  should_stop=should_stop)


# --------------------------------------------------------------------------- main

def run(cfg: Config, out: cli.OutputFolder, states: dict, log=print, halt_after=None, should_stop=_never) -> bool:
    """Run (or continue) every law of cfg in out.partial from checkpoint `states` ({law: state
    or None}); True when all are finished, False when halted or stopped."""
    results = {}
    for name in cfg.controllers:
        done = os.path.join(out.partial, _law_dir(cfg, name), RESULTS)
        if os.path.exists(done):
            r = cli.read_json(done, "delete it and resume again")
            if r.get("steps") == cfg.steps:
                results[name] = r
                continue
            out.forget(_law_dir(cfg, name) + RESULTS)
        if should_stop():
            return False
        r = tune_law(cfg, name, out, state=states.get(name), log=log, halt_after=halt_after, should_stop=should_stop)
        if r is None:
            return False
        results[name] = r
    if len(cfg.controllers) > 1:
        from .report import write_comparison
        write_comparison(cfg, results, out.path_of)
    return True


def _resume_setup(a):
    """(OutputFolder, raw config document, folder holding it) of --resume DIR; UsageError for
    options that would change the run."""
    given = [k for k in RUN_OPTIONS if getattr(a, k) is not None] + (["per_joint"] if a.per_joint else [])
    if given or a.overwrite:
        opts = ", ".join("--" + k.replace("_", "-") for k in given + (["overwrite"] if a.overwrite else []))
        raise UsageError(f"--resume takes its settings from the run's {CONFIG}; do not pass {opts}")
    out = cli.OutputFolder(a.resume, NAME, resume=True, option="--resume")
    folder = out.partial if os.path.isdir(out.partial) else out.path
    src = os.path.join(folder, CONFIG)
    doc = cli.read_json(src, f"the run cannot be resumed; restore it, or delete {folder} and start again",
                        "run configuration")
    return out, doc, folder


def _main(argv) -> int:
    t0 = time.perf_counter()
    a = _parser().parse_args(argv)
    if a.resume is not None:
        out, doc, folder = _resume_setup(a)
        remedy = f"the run cannot be resumed; delete {folder} and start again"
        src = os.path.join(folder, CONFIG)
        nd_run = doc.get("devices") if isinstance(doc, dict) else None
        if a.devices is not None and isinstance(nd_run, int) and a.devices != nd_run:
            raise UsageError(f"--resume {a.resume}: the run used {nd_run} device(s), not --devices {a.devices}; "
                             "resume it on as many (results differ in the last digits otherwise)")
        explicit = isinstance(nd_run, int) and not isinstance(nd_run, bool) and nd_run > 0
        nd = cli.use_devices(nd_run if explicit else a.devices, True,
                             f"--resume {a.resume}: the run used devices" if explicit else "--devices")
        cfg = cli.config_from_json(Config, doc, src)
        if cfg.devices != nd:
            raise UsageError(f"--resume {a.resume}: the run used {cfg.devices} device(s), this process has {nd}; "
                             "resume it on as many (results differ in the last digits otherwise)")
        finished = folder == out.path
        if a.steps is not None:
            cfg = dataclasses.replace(cfg, steps=a.steps)
        if a.no_plots:
            cfg = dataclasses.replace(cfg, plots=False)
        states = check_folder(cfg, folder, remedy)
        target = a.resume
        if finished:
            old = cli.read_json(os.path.join(folder, CONFIG), remedy)["steps"]
            if cfg.steps <= old:
                print(f"{a.resume} is already finished ({old} steps); nothing to do")
                return 0
    else:
        nd = cli.use_devices(a.devices, a.devices is not None)
        cfg = config_from_args(a, nd)
        target = a.out or DEFAULTS["out"]
        out = cli.OutputFolder(target, NAME, overwrite=a.overwrite, resumable=True)
        states, finished = {}, False
    hint = f"continue with: {PROG} --resume {target}"
    log = lambda s: print(s, flush=True)
    with cli.Stop(NAME) as stop:
        if finished:  # a finished run extended to more --steps: continue it in DIR.partial
            os.replace(out.path, out.partial)
            out = cli.OutputFolder(target, NAME, resume=True, option="--resume")
        fresh = a.resume is None
        out.begin()
        out.write_json(CONFIG, cli.config_to_json(cfg))
        try:
            ok = run(cfg, out, states, log=log, halt_after=a.halt_after, should_stop=lambda: stop.requested)
        except (cli.UsageError, cli.Interrupted):
            raise
        except ValueError as e:  # the tuning itself failed (e.g. no stable start)
            if fresh and not any(CHECKPOINT in fs for _, _, fs in os.walk(out.partial)):
                import shutil
                shutil.rmtree(out.partial, ignore_errors=True)  # nothing to resume: leave no folder behind
            sys.stderr.write(f"{NAME}: error: tuning failed: {' '.join(str(e).split())}\n")
            return 1
        if not ok:
            stop.check(f"checkpoint saved in {out.partial}; {hint}")
            print(f"halted; {hint}")
            return 0
        out.commit()
    if stop.requested:
        print(f"{NAME}: the interrupt came after the last safe point; the run is finished", file=sys.stderr)
    print(f"wrote {target} in {time.perf_counter() - t0:.0f} s")
    return 0


def main(argv=None) -> int:
    return cli.run_main(NAME, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
