"""The command line of tune.optimize: its options (`parser`) and the validated Config of a fresh
run (`config_from_args`); tune/optimize.py runs it."""

from __future__ import annotations

import argparse

import numpy as np

from dcaljax import cli
from dcaljax.sim import controllers as ctl
from dcaljax.files.gains_file import load_schedule
from dcaljax.sim.scenarios import NAMES as SCENARIOS
from dcaljax.sim.simulation import schedule_phases

from .config import DEFAULTS, PLANTS, STEPS, Config, all_laws, plant_fields
from .setup import read_file

NAME = "tune.optimize"
PROG = "python -m tune.optimize"
UsageError = cli.UsageError
# options of a fresh run (not accepted with --resume) and the methods each one applies to
RUN_OPTIONS = (
    "controller",
    "scenarios",
    "method",
    "lr",
    "init",
    "out",
    "seed",
    "grad",
    "monte_carlo",
    "tune",
    "eval_seeds",
    "w_tau",
    "w_tv",
    "tau_margin",
    "torque_residual",
    "box",
    "n_steps",
    "checkpoint_every",
    "warmup",
    "popsize",
    "sigma",
    "schedule",
    "plant",
    "risk",
    "draws",
    "validate",
    "validate_mujoco",
    "scenario_file",
    "delay",
    "corners",
)  # --steps, --time-limit, --no-plots may change
METHOD_ONLY = {
    "lr": ("adam",),
    "grad": ("adam",),
    "warmup": ("lm",),
    "popsize": ("lm", "cmaes", "random"),
    "sigma": ("lm", "cmaes", "random"),
}


def parser():
    p = cli.Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    for add in (_method_options, _run_options, _plant_options, _switches):
        add(p)
    return p


def _method_options(p, D=DEFAULTS):
    """The method, the laws and gains tuned, the start and the iterations."""
    p.add_argument(
        "--method",
        default=None,
        choices=("lm", "adam", "cmaes", "random"),
        help=f"tuning method (default {D['method']}; see dcaljax/tuning/methods/)",
    )
    p.add_argument(
        "--controller", type=cli.non_empty, default=None, help=f"law to tune, or 'all' (default {D['controller']})"
    )
    p.add_argument(
        "--scenarios",
        default=None,
        help="training scenarios, comma-separated (default S1-hw,S2-hw with --draws hardware draws; "
        "S1,S2 with --plant rigid); given alone, the named scenarios only, as the ideal-plant study",
    )
    p.add_argument(
        "--steps",
        type=cli.positive_int,
        default=None,
        help="iterations (default " + ", ".join(f"{k} {v}" for k, v in STEPS.items()) + ")",
    )
    p.add_argument(
        "--time-limit",
        type=cli.positive_float,
        default=None,
        metavar="S",
        help="stop the optimisation after S seconds (compilation included)",
    )
    p.add_argument("--per-joint", action="store_true", help="tune each gain on each joint separately (4x the gains)")
    p.add_argument(
        "--lr", type=cli.positive_float, default=None, help=f"Adam learning rate on log-gains (default {D['lr']})"
    )
    p.add_argument(
        "--warmup", type=cli.non_negative_int, default=None, help="lm: batched random warm-up iterations (default 3)"
    )
    p.add_argument(
        "--popsize", type=cli.positive_int, default=None, help="lm warm-up / cmaes / random: points per iteration"
    )
    p.add_argument(
        "--sigma",
        type=cli.positive_float,
        default=None,
        help="lm warm-up / cmaes / random: spread of the sampled points in log-gain units",
    )
    p.add_argument(
        "--init",
        type=cli.non_empty,
        default=None,
        metavar="GAINS_JSON",
        help="start from these gains (default Table 2)",
    )


def _run_options(p, D=DEFAULTS):
    """The output folder, resuming, seeds, the loss and the devices."""
    cli.output_options(p, NAME, D["out"], resume="continue the interrupted (or finished, with more --steps) run of DIR")
    p.add_argument(
        "--seed", type=cli.non_negative_int, default=None, help="seed of the training / held-out noise keys (default 0)"
    )
    p.add_argument("--grad", default=None, choices=("forward", "reverse"), help="gradient mode (default forward)")
    p.add_argument(
        "--monte-carlo",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="train on N scenarios of dcaljax.studies.montecarlo.sample_scenarios instead of --scenarios",
    )
    p.add_argument("--tune", default=None, help="comma-separated gains to tune (default: all but eps)")
    p.add_argument(
        "--eval-seeds", type=cli.positive_int, default=None, help=f"held-out noise seeds (default {D['eval_seeds']})"
    )
    p.add_argument(
        "--w-tau", type=cli.finite_float, default=None, help=f"weight of the torque penalty (default {D['w_tau']:g})"
    )
    p.add_argument(
        "--w-tv",
        type=cli.finite_float,
        default=None,
        help=f"weight of the chattering penalty, 0 to disable (default {D['w_tv']:g})",
    )
    p.add_argument(
        "--tau-margin",
        type=cli.finite_float,
        default=None,
        help=f"penalise torque above (1 - margin) x limit (default {D['tau_margin']})",
    )
    p.add_argument(
        "--box", type=cli.finite_float, default=None, help="keep each gain within [g0/F, g0 F] (default: unbounded)"
    )
    p.add_argument(
        "--devices",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="host devices the scenarios are spread over (default: one per core; --resume uses the run's own)",
    )
    p.add_argument(
        "--schedule",
        default=None,
        metavar="carry|time:K",
        help="carry: schedule every gain over the task's two phases, empty / carrying an object (twice "
        "the parameters); time:K: every gain a smooth function of time through K knots evenly over the "
        "task (K times the parameters; equal knots: the constant gains, to round-off); gains.json is read back "
        "with dcaljax.load_schedule",
    )


def _plant_options(p, D=DEFAULTS):
    """The plant trained on, the risk and the validation."""
    p.add_argument(
        "--plant",
        default=None,
        choices=("hw", "rigid"),
        help="hw (default): S1-hw, S2-hw, hardware training draws and corners, risk, torque constraint, "
        "held-out validation; rigid: S1, S2, the ideal-plant study (also the default with --scenarios)",
    )
    p.add_argument(
        "--risk",
        default=None,
        metavar="mean|cvar:ALPHA|max|softcvar:ALPHA:TAU|entropic:THETA",
        help=f"aggregate of the training scenarios (default: hw {PLANTS['hw']['risk']}, else mean); "
        "softcvar smooths CVaR at scale TAU (mm) and entropic is (1/THETA) log mean exp(THETA l): "
        "smooth risks whose Gauss-Newton model holds where the worst scenarios change",
    )
    p.add_argument(
        "--draws",
        type=cli.non_negative_int,
        default=None,
        help=f"hardware training draws besides the scenarios (default: hw {PLANTS['hw']['draws']}, else 0)",
    )
    _validation_options(p)
    p.add_argument(
        "--scenario-file",
        type=cli.non_empty,
        default=None,
        metavar="FILE",
        help="train on the scenario and robot of FILE (python -m tune.identify, dcaljax.save_scenario) "
        "instead of the named scenarios: with hardware fields, the hardware plant's settings and "
        "--draws hardware draws around it (its stiffness +-30 %%, delay +-1, bandwidth +-30 %%); "
        "the held-out report and validation run on it",
    )
    p.add_argument(
        "--delay",
        type=cli.non_negative_int,
        default=None,
        metavar="N",
        help="with --scenario-file: its delay replaced by N control periods, a delay known from the drive (an "
        "identified one can stand in for dynamics the model lacks: tune.identify's report says where it misfits)",
    )
    p.add_argument(
        "--deflection",
        action="store_true",
        help="tune the deflection-compensated law <controller>_defl: the start gains plus "
        "k_hat = 5e4 N m/rad, k_hat tuned with the others",
    )
    p.add_argument(
        "--corners",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="also train on each hardware scenario's unfavourable corner: delay + 1, stiffness and "
        f"current-loop bandwidth x 0.7, I_arm error -0.2 (default: hw {'on' if PLANTS['hw']['corners'] else 'off'})",
    )
    _torque_options(p)


def _torque_options(p):
    """The torque limit: a constraint, a penalty, or least-squares residuals."""
    p.add_argument(
        "--no-torque-constraint",
        action="store_true",
        help="the torque limit as a penalty only (the hardware plant's default is a constraint)",
    )
    p.add_argument(
        "--torque-residual",
        type=float,
        default=None,
        metavar="W",
        help="the torque limit as least squares instead of the constraint's +inf: W x the sum over every "
        "training scenario and joint of ((peak - 0.98 limit)+ / limit)^2, a finite loss the Gauss-Newton "
        "model sees coming (default off)",
    )


def _validation_options(p):
    """The held-out validation: its draws, and the MuJoCo robot they may run on too."""
    p.add_argument(
        "--validate",
        type=cli.non_negative_int,
        default=None,
        metavar="N",
        help=f"held-out hardware Monte Carlo draws, and margins (default: hw {PLANTS['hw']['validation_draws']}, else 0)",
    )
    p.add_argument(
        "--validate-mujoco",
        choices=("full", "paper"),
        default=None,
        metavar="MASSES",
        help="also run the held-out validation's draws on the MuJoCo robot of that mass model (full: uniform rods, "
        "the nacelle's bodies; paper: the paper's split), an engine nobody here wrote; report.md gives both",
    )


def _switches(p):
    """Plots, the horizon and the hidden test switches."""
    p.add_argument("--no-plots", action="store_true")
    p.add_argument(
        "--n-steps",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="simulate only the first N samples (0.4 ms each) of the task: quick looks and tests "
        "(default: the full task)",
    )
    p.add_argument("--halt-after", type=cli.positive_int, default=None, help=argparse.SUPPRESS)  # stop as if killed
    p.add_argument("--checkpoint-every", type=cli.positive_int, default=None, help=argparse.SUPPRESS)


def _law_and_start(a):
    """(law, start gains or None, schedule) of --controller, --init, --schedule, --deflection and
    --tune; UsageError where they disagree."""
    init_name, init_gains, schedule = None, None, a.schedule
    if a.init is not None:
        try:
            init_name, g, init_schedule = load_schedule(a.init)
        except ValueError as e:
            raise UsageError(f"--init: {e}") from None
        if init_schedule is not None:  # a scheduled file: its run goes on with the schedule
            if schedule not in (None, init_schedule):
                raise UsageError(f"--init holds gains scheduled as {init_schedule!r}, not --schedule {schedule}")
            schedule = init_schedule
        init_gains = {k: np.asarray(v, float).tolist() if np.ndim(v) else float(v) for k, v in g.items()}
    c = a.controller if a.controller is not None else (init_name or DEFAULTS["controller"])
    if a.deflection:
        if c.endswith("_defl"):
            raise UsageError(f"--deflection: {c} is already deflection-compensated; drop --deflection")
        if init_gains is not None:  # the gains of the law itself: k_hat starts at its nominal value
            k = ctl.paper_gains(f"{init_name}_defl")["k_hat"]
            init_gains = {**init_gains, "k_hat": [k] * schedule_phases(schedule) if schedule else k}
            init_name = f"{init_name}_defl"
        c = c if c == "all" else f"{c}_defl"
    if c == "all" and init_name is not None:
        raise UsageError("--init holds the gains of one law; it cannot be combined with --controller all")
    if c == "all" and a.tune is not None:
        raise UsageError("--tune names gains of one law; it cannot be combined with --controller all")
    if init_name is not None and init_name != c:
        raise UsageError(f"--init holds gains of {init_name!r}, not of --controller {c!r}")
    return c, init_gains, schedule


def _check_scenario_file(a) -> None:
    """--scenario-file: alone among the plant options, and a readable scenario file, read here once
    into a.training_file (`setup.TrainingFile`; None without one); a.scenario_file_hw whether its
    scenario has hardware fields."""
    a.scenario_file_hw, a.training_file = None, None
    if a.delay is not None and a.scenario_file is None:
        raise UsageError("--delay replaces a scenario file's delay; give it with --scenario-file")
    if a.scenario_file is not None:
        if a.scenarios is not None or a.monte_carlo is not None or a.plant is not None:
            opt = (
                "--scenarios"
                if a.scenarios is not None
                else "--monte-carlo"
                if a.monte_carlo is not None
                else "--plant"
            )
            raise UsageError(f"--scenario-file names the training plant; it cannot be combined with {opt}")
        try:
            a.training_file = read_file(a.scenario_file, a.delay)
        except ValueError as e:
            raise UsageError(f"--scenario-file: {' '.join(str(e).split())}") from None
        a.scenario_file_hw = a.training_file.hardware


def _tuned(a, c) -> tuple:
    """--tune: the names of gains of law c."""
    try:
        ctl.check_name(c)
    except ValueError as e:
        raise UsageError(f"--controller: {e} or 'all'") from None
    return cli.names(a.tune, ctl.gain_names(c), "--tune", "gain")


def config_from_args(a, devices: int) -> Config:
    """Validated configuration of a fresh run; UsageError on bad input."""
    D = DEFAULTS
    pick = lambda k: getattr(a, k) if getattr(a, k) is not None else D[k]
    m = pick("method")
    for k, ok in METHOD_ONLY.items():
        if getattr(a, k) is not None and m not in ok:
            raise UsageError(f"--{k} does not apply to --method {m}")
    c, init_gains, schedule = _law_and_start(a)
    _check_scenario_file(a)
    P, robust = plant_fields(a)
    scen = (
        ()
        if a.scenario_file is not None
        else cli.names(a.scenarios if a.scenarios is not None else P["scenarios"], SCENARIOS, "--scenarios", "scenario")
    )
    tune = None if a.tune is None else _tuned(a, c)
    cfg = Config(
        controller=c,
        controllers=all_laws(a.deflection) if c == "all" else (c,),
        scenarios=scen,
        method=m,
        steps=a.steps if a.steps is not None else P.get("steps", STEPS)[m],
        lr=pick("lr"),
        seed=pick("seed"),
        grad=pick("grad"),
        monte_carlo=a.monte_carlo,
        eval_seeds=pick("eval_seeds"),
        w_tau=pick("w_tau"),
        w_tv=pick("w_tv"),
        clip=D["clip"],
        tau_margin=a.tau_margin if a.tau_margin is not None else P.get("tau_margin", D["tau_margin"]),
        checkpoint_every=pick("checkpoint_every"),
        n_steps=a.n_steps,
        tune=tune,
        box=a.box,
        init=a.init,
        init_gains=init_gains,
        plots=not a.no_plots,
        per_joint=bool(a.per_joint),
        time_limit=a.time_limit,
        warmup=a.warmup,
        sigma=a.sigma,
        devices=devices,
        popsize=a.popsize if a.popsize is not None or m != "lm" else P.get("popsize"),
        schedule=schedule,
        scenario_file=a.scenario_file,
        deflection=bool(a.deflection),
        validate_mujoco=a.validate_mujoco,
        scenario_delay=a.delay,
        torque_residual=a.torque_residual if a.torque_residual is not None else 0.0,
        **robust,
    )
    try:
        cfg.check(a.training_file)
    except UsageError:
        raise
    except ValueError as e:
        raise UsageError(str(e)) from None
    return cfg
