"""The configuration of one tuning run: its defaults, the frozen `Config` and its check, and
what follows from it (the gain space of a law, the options of its method)."""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Optional

import numpy as np

from dcaljax import cli
from dcaljax.files.json_file import is_number
from dcaljax.model.trajectory import default_horizon
from dcaljax.mujoco.mjcf import MASS_MODELS
from dcaljax.sim import controllers as ctl
from dcaljax.sim.scenarios import NAMES as SCENARIOS, hw_value
from dcaljax.sim.simulation import schedule_phases
from dcaljax.sim.step import MAX_KNOTS, knots_of

from dcaljax.tuning.methods import NAMES as METHODS
from dcaljax.tuning.methods import get
from dcaljax.tuning.parameterization import make_space
from dcaljax.tuning.families import N_DRAWS, RISK_HW, start_gains
from dcaljax.tuning.risk import parse as parse_risk

DEFAULTS = dict(
    controller="rdcal_ag",
    scenarios="S1,S2",
    method="lm",
    steps=None,
    lr=0.3,
    seed=0,
    grad="forward",
    monte_carlo=None,
    eval_seeds=8,
    w_tau=1e3,
    w_tv=0.1,
    tau_margin=0.02,
    clip=1.0,
    checkpoint_every=1,
    n_steps=None,
    tune=None,
    box=None,
    init=None,
    plots=True,
    per_joint=False,
    time_limit=None,
    warmup=None,
    popsize=None,
    sigma=None,
    out=os.path.join("out", "tuned"),
    schedule=None,
    plant="hw",
)
STEPS = {"lm": 25, "adam": 150, "cmaes": 150, "random": 150}  # default --steps of each method
LR_CUT = 0.5  # a rejected Adam step multiplies the learning rate by this
BLOWUP = 10.0  # a step that multiplies the loss by more than this is rejected too
ADAM_B2 = 0.99  # short second-moment memory: the early penalty gradients are large
ALL_LAWS = ctl.PAPER  # --controller all
VALIDATE = 256  # held-out hardware Monte Carlo draws of the default run
# What each --plant trains on and how; explicit options win. None: the named --scenarios alone,
# the settings of the ideal-plant study (mean, no constraint, no validation).
PLANTS = {
    "hw": dict(
        scenarios="S1-hw,S2-hw",
        draws=N_DRAWS,
        risk=RISK_HW,
        constrain_torque=True,
        validation_draws=VALIDATE,
        corners=True,
        popsize=8,
        steps={**STEPS, "lm": 8},
    ),
    "rigid": dict(scenarios="S1,S2", draws=0, risk="mean", constrain_torque=False, validation_draws=0, corners=False),
    None: dict(scenarios="S1,S2", draws=0, risk="mean", constrain_torque=False, validation_draws=0, corners=False),
}


def default_tuned(controller: str) -> tuple:
    """The gains tuned by default: every gain of Table 2 (eps, the width of the smooth sign
    surrogate, is a modelling choice and stays fixed)."""
    return tuple(k for k in ctl.gain_names(controller) if k != "eps")


@dataclasses.dataclass(frozen=True)
class Config:
    """One tuning run: laws `controllers` (`controller` as given: a law or 'all') tuned by
    `method` for `steps` steps on the training `scenarios` (or `monte_carlo` sampled ones) with
    noise `seed`; loss weights `w_tau`, `w_tv`, torque margin `tau_margin`; gains `tune` (None:
    all but eps) from `init_gains` (None: Table 2; read from file `init`), within a factor `box`,
    per joint or shared; Adam's `lr`, `clip`, `grad`; lm / cmaes / random's `warmup`, `popsize`,
    `sigma` (None: the method's default); `eval_seeds` held-out seeds; task horizon `n_steps`
    (None: full); a checkpoint every `checkpoint_every` steps; `time_limit` seconds; `plots`;
    on `devices` host devices (a resumed run must use as many). `plant` ("hw", "rigid" or None:
    the named scenarios alone) and what follows from it unless given: `draws` hardware training
    draws besides the scenarios, the `risk` over them, `constrain_torque` (the limit on every
    training scenario), `validation_draws` held-out hardware Monte Carlo draws (`--validate`) and the margins (0: none),
    `corners`: the training corner (`plant.corner`) of every named or file scenario trained on too.
    `scenario_file`: train on the scenario (and robot) of this file instead of `scenarios` (then
    empty), with `draws` hardware draws around it (`plant.training_around`). `deflection`: the laws
    are the deflection-compensated `<law>_defl` (`controller` names it; with 'all', `controllers`
    are those of ALL_LAWS), k_hat tuned with the other gains. `validate_mujoco`: a mass model of
    the MuJoCo robot on which the validation's draws are run too (None: not). `scenario_delay`:
    the scenario file's delay replaced (`--delay`; None: the file's).
    The defaults of these fields are those of runs made before they existed."""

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
    plant: Optional[str] = None
    draws: int = 0
    risk: str = "mean"
    constrain_torque: bool = False
    validation_draws: int = 0
    torque_residual: float = 0.0
    scenario_file: Optional[str] = None
    deflection: bool = False
    corners: bool = False
    validate_mujoco: Optional[str] = None
    scenario_delay: Optional[int] = None

    def check(self, file=None):
        """ValueError naming the option of the first bad field (file: the scenario file's
        `setup.TrainingFile`, whose plant some options need)."""
        _check_numbers(self, file)
        _check_names(self, file)


def _need(ok, opt, what, v):
    if not ok:
        raise ValueError(f"--{opt.replace('_', '-')} must be {what}, got {v!r}")


def _pos(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v > 0


def _fin(v) -> bool:
    return is_number(v) and math.isfinite(v)


def _check_numbers(c: Config, file):
    _need(c.method in METHODS, "method", f"one of {', '.join(METHODS)}", c.method)
    _need(c.grad in ("forward", "reverse"), "grad", "forward or reverse", c.grad)
    for k in ("steps", "eval_seeds", "checkpoint_every", "devices"):
        _need(_pos(getattr(c, k)), k, "a positive integer", getattr(c, k))
    for k in ("monte_carlo", "n_steps", "popsize"):
        _need(getattr(c, k) is None or _pos(getattr(c, k)), k, "a positive integer", getattr(c, k))
    _need(
        c.warmup is None or (isinstance(c.warmup, int) and c.warmup >= 0), "warmup", "a non-negative integer", c.warmup
    )
    _need(isinstance(c.seed, int) and c.seed >= 0, "seed", "a non-negative integer", c.seed)
    for k in ("lr", "clip"):
        _need(_fin(getattr(c, k)) and getattr(c, k) > 0, k, "finite and positive", getattr(c, k))
    for k in ("sigma", "time_limit"):
        v = getattr(c, k)
        _need(v is None or (_fin(v) and v > 0), k, "finite and positive", v)
    for k in ("w_tau", "w_tv", "torque_residual"):
        _need(_fin(getattr(c, k)) and getattr(c, k) >= 0, k, "finite and non-negative", getattr(c, k))
    _need(_fin(c.tau_margin) and 0 <= c.tau_margin < 1, "tau_margin", "in [0, 1)", c.tau_margin)
    _need(c.box is None or (_fin(c.box) and c.box > 1), "box", "finite and > 1", c.box)
    if c.n_steps is not None:
        _need(c.n_steps <= default_horizon(), "n_steps", f"at most {default_horizon()}", c.n_steps)
    _check_robust(c, file)


def _check_robust(c: Config, file):
    _need(c.plant in PLANTS, "plant", "hw or rigid", c.plant)
    for k, opt in (("draws", "draws"), ("validation_draws", "validate")):
        v = getattr(c, k)
        _need(isinstance(v, int) and not isinstance(v, bool) and v >= 0, opt, "a non-negative integer", v)
    _need(isinstance(c.constrain_torque, bool), "no_torque_constraint", "a flag", c.constrain_torque)
    _need(isinstance(c.corners, bool), "corners", "a flag", c.corners)
    _need(
        c.validate_mujoco in (None, *MASS_MODELS),
        "validate_mujoco",
        f"one of {', '.join(MASS_MODELS)}",
        c.validate_mujoco,
    )
    if c.validate_mujoco is not None and not c.validation_draws:
        raise ValueError(
            "--validate-mujoco runs the held-out validation's draws on the MuJoCo robot: give --validate N"
        )
    if c.corners and (c.monte_carlo or not _hardware_training(c, file)):
        raise ValueError("--corners needs hardware training scenarios (S1-hw, S2-hw or a hardware scenario file)")
    try:
        parse_risk(c.risk)
    except (ValueError, TypeError):
        _need(False, "risk", "mean, cvar:ALPHA (0 < ALPHA <= 1), max, softcvar:ALPHA:TAU or entropic:THETA", c.risk)
    if c.draws and c.monte_carlo:
        raise ValueError(
            "--monte-carlo samples its own training scenarios; it cannot be combined with --draws or --plant hw"
        )


def _hardware_training(c: Config, file) -> bool:
    """Whether every named training scenario, or the scenario file's, has hardware fields."""
    if c.scenario_file is None:
        return all(s.endswith("-hw") for s in c.scenarios)
    return True if file is None else file.hardware  # without the file read yet: checked again with it


def all_laws(deflection: bool) -> tuple:
    """The laws of --controller all (their `_defl` twins with --deflection)."""
    return tuple(f"{n}_defl" for n in ALL_LAWS) if deflection else ALL_LAWS


def _check_names(c: Config, file):
    if c.scenario_file is None:
        cli.names(",".join(c.scenarios), SCENARIOS, "--scenarios", "scenario")
    elif c.scenarios or c.monte_carlo:
        raise ValueError(
            "--scenario-file names the training scenario; it cannot be combined with --scenarios or --monte-carlo"
        )
    want = all_laws(c.deflection) if c.controller == "all" else (c.controller,)
    _need(isinstance(c.deflection, bool), "deflection", "a flag", c.deflection)
    if c.deflection and c.controller != "all" and not c.controller.endswith("_defl"):
        raise ValueError(f"--deflection: controller {c.controller!r} is not a deflection-compensated law")
    if c.controller != "all":
        try:
            ctl.check_name(c.controller)
        except ValueError as e:
            raise ValueError(f"--controller: {e} or 'all'") from None
    if tuple(c.controllers) != want:
        raise ValueError(f"controllers {list(c.controllers)} do not match --controller {c.controller}")
    if c.controller == "all" and (c.tune is not None or c.init_gains is not None):
        raise ValueError("--tune and --init name gains of one law; they cannot be combined with --controller all")
    if c.tune is not None:
        cli.names(",".join(c.tune), ctl.gain_names(c.controller), "--tune", "gain")
    try:
        ok = c.schedule in (None, "carry") or bool(knots_of(c.schedule))
    except ValueError:
        ok = False
    _need(ok, "schedule", f"carry or time:K (2 <= K <= {MAX_KNOTS}), or absent", c.schedule)
    if c.schedule and c.monte_carlo:
        raise ValueError(
            "--schedule cannot be combined with --monte-carlo: the held-out Monte Carlo study "
            "runs gains constant over the task"
        )
    if (c.init is None) != (c.init_gains is None):
        raise ValueError("init and init_gains must be given together")
    for name in c.controllers:  # every space must build (unknown gains, zero tuned gains, bounds)
        try:
            space_of(c, name, file)
        except ValueError as e:
            raise ValueError(f"{'--init' if c.init else '--tune'}: {e}") from None


def plant_fields(a) -> tuple[dict, dict]:
    """(PLANTS entry, Config fields plant, draws, risk, constrain_torque, validation_draws, corners) of parsed options
    `a`: --plant, else hw unless --scenarios or --monte-carlo name the training set (then None);
    with --scenario-file (a.scenario_file_hw: whether its scenario has hardware fields) hw or None;
    explicit --draws, --risk, --validate, --no-torque-constraint win; named --scenarios draw nothing."""
    named = a.scenarios is not None or a.monte_carlo is not None
    plant = a.plant if a.plant is not None else (None if named else DEFAULTS["plant"])
    if getattr(a, "scenario_file_hw", None) is not None:  # --scenario-file: the file's plant
        plant = "hw" if a.scenario_file_hw else None
    P = PLANTS[plant]
    pick = lambda k: getattr(a, k) if getattr(a, k) is not None else P[k]
    return P, dict(
        plant=plant,
        draws=a.draws if a.draws is not None else (0 if a.scenarios else P["draws"]),
        risk=pick("risk"),
        constrain_torque=P["constrain_torque"] and not a.no_torque_constraint,
        validation_draws=a.validate if a.validate is not None else P["validation_draws"],
        corners=pick("corners"),
    )


def space_of(cfg: Config, name: str, file=None):
    """The GainSpace of law `name` under cfg (start gains, tuned names, box, per joint, schedule).
    Start gains: --init, else Table 2, on the hardware plant Table 2 with K x 0.1 (`plant.start_gains`);
    a deflection-compensated law tuned on a scenario file starts from k_hat = the file's joint
    stiffness (an identified plant supplies it)."""
    base = cfg.init_gains if cfg.init_gains is not None or cfg.plant != "hw" else start_gains(name, "hw")
    if name.endswith("_defl") and cfg.init_gains is None and file is not None:
        k = float(np.asarray(hw_value(file.scenario, "joint_stiffness")))
        if math.isfinite(k):
            base = {**(base if base is not None else ctl.paper_gains(name)), "k_hat": k}
    return make_space(
        name,
        base=base,
        tune=cfg.tune or default_tuned(name),
        box=cfg.box,
        per_joint=cfg.per_joint,
        phases=1 if knots_of(cfg.schedule) else schedule_phases(cfg.schedule),
        knots=knots_of(cfg.schedule),
    )


def method_options(cfg: Config) -> dict:
    """The options of cfg's method: its defaults, overridden by the configuration's."""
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
