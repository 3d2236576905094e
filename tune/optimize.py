"""Tune control gains on log-gains through the differentiable closed loop.

    python -m tune.optimize [--plant hw|rigid] [--risk mean|cvar:ALPHA|max] [--validate N]
                            [--method lm|adam|cmaes|random] [--controller NAME|all]
                            [--scenarios S1,S2] [--steps N] [--time-limit S] [--per-joint]
                            [--init gains.json] [--out DIR] [--resume DIR] [--seed N]
                            [--grad forward|reverse] [--lr X] [--monte-carlo N] [--devices N]
                            [--scenario-file FILE] [--deflection] [--corners | --no-corners]

Training scenarios (dcaljax/tuning/families.py): by default S1-hw, S2-hw, --draws draws of the hardware Monte
Carlo and the two scenarios' unfavourable corners (--corners: delay + 1, stiffness and current-loop
bandwidth x 0.7, I_arm error -0.2); `--plant rigid` or explicit `--scenarios` tune on the named scenarios alone (S1, S2: the
ideal-plant study). `--scenario-file FILE` trains on the scenario and robot of FILE (written by
`python -m tune.identify` or `dcaljax.save_scenario`, e.g. an identified plant) instead: when it
has hardware fields, with the hardware plant's settings and --draws hardware draws around it
(its joint stiffness +-30 %, delay +-1 sample, bandwidth +-30 %, its encoder, damping and rotor
reading: dcaljax/tuning/families.py `draws_around`), validated on held-out draws around it; the held-out report
runs on it. `--deflection` tunes the deflection-compensated law `<controller>_defl` (dcaljax/
dcaljax/sim/controllers/deflection.py; with `all`, each law's) from the usual start gains plus k_hat = K_HAT0,
k_hat a log-gain tuned with the others; gains.json names that law. Loss (dcaljax/tuning/objective.py): the
--risk (dcaljax/tuning/risk.py) over the scenarios of RMSE_Tc + a torque-over-limit penalty + a chattering
penalty (--w-tv; 0 disables it), each with a fixed training noise key (common random numbers); on
the hardware plant the torque limit is a
constraint on every training scenario, and the run ends with a held-out hardware Monte Carlo
(--validate) and stability margins (dcaljax/tuning/robust.py) in report.md, results.json, validation.png. Methods (dcaljax/tuning/methods/): `lm` (default) Levenberg-Marquardt
with Gauss-Newton curvature from forward-mode Jacobians after a short batched random warm-up;
`adam` gradient descent with clipped gradients; `cmaes` CMA-ES (needs the bench extra);
`random` random search. A step whose loss is not finite, or blows up, is never applied
(dcaljax/tuning/loop.py). The run works in DIR.partial (checkpointed atomically; Ctrl-C or SIGTERM
checkpoints at the next step and stops, so `--resume DIR` continues an interrupted or killed run
and ends with the same gains) and becomes DIR when finished: gains.json, history.csv, report.md
(before/after on held-out noise seeds in S1 and S2, or in S1-hw and S2-hw when trained on those,
or in the --scenario-file's scenario: tune/evaluate.py `eval_names`), results.json, config.json,
checkpoint.json, plots, and the manifest of the files it wrote (dcaljax.cli: `--overwrite` replaces only such a folder).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time

from dcaljax import cli

from . import checkpoint
from .checkpoint import CHECKPOINT, CONFIG, check_folder
from .config import ALL_LAWS, DEFAULTS, LR_CUT, PLANTS, STEPS, Config, default_tuned  # noqa: F401 -- the tuner's names
from .options import NAME, PROG, RUN_OPTIONS, config_from_args, parser
from .session import tune_all
from .setup import read_file

UsageError = cli.UsageError


def _resume(a):
    """(cfg, OutputFolder, checkpoint states, finished) of --resume DIR, checked before any work
    (states: a message instead when the run has nothing left to do)."""
    flags = ("per_joint", "no_torque_constraint", "deflection", "overwrite")
    given = [k for k in RUN_OPTIONS if getattr(a, k) is not None] + [k for k in flags if getattr(a, k)]
    out, folder = checkpoint.resume_folder(a.resume, NAME, given)
    src = os.path.join(folder, CONFIG)
    doc = cli.read_json(
        src, f"the run cannot be resumed; restore it, or delete {folder} and start again", "run configuration"
    )
    remedy = f"the run cannot be resumed; delete {folder} and start again"
    nd_run = doc.get("devices") if isinstance(doc, dict) else None
    if a.devices is not None and isinstance(nd_run, int) and a.devices != nd_run:
        raise UsageError(
            f"--resume {a.resume}: the run used {nd_run} device(s), not --devices {a.devices}; "
            "resume it on as many (results differ in the last digits otherwise)"
        )
    explicit = isinstance(nd_run, int) and not isinstance(nd_run, bool) and nd_run > 0
    nd = cli.use_devices(
        nd_run if explicit else a.devices,
        True,
        f"--resume {a.resume}: the run used devices" if explicit else "--devices",
    )
    cfg = cli.config_from_json(Config, doc, src)
    if cfg.devices != nd:
        raise UsageError(
            f"--resume {a.resume}: the run used {cfg.devices} device(s), this process has {nd}; "
            "resume it on as many (results differ in the last digits otherwise)"
        )
    finished = folder == out.path
    for k, v in (("steps", a.steps), ("time_limit", a.time_limit), ("plots", False if a.no_plots else None)):
        if v is not None:
            cfg = dataclasses.replace(cfg, **{k: v})
    states = check_folder(cfg, folder, remedy)
    for st in states.values():  # a new --time-limit lets a run stopped by the old one go on
        if (
            st
            and str(st["stopped"]).startswith("time limit")
            and (cfg.time_limit is None or st["elapsed_s"] < cfg.time_limit)
        ):
            st["stopped"] = None
    if finished:
        idle = _nothing_to_do(cfg, states, a.resume)
        if idle:
            return cfg, out, idle, finished
        checkpoint.check_own(out.path, NAME, "--resume", out.partial)
    else:
        out = checkpoint.over_interrupted(out, a.resume, NAME)
    return cfg, out, states, finished


def _training_file(cfg):
    """The scenario file of a resumed run, read once (UsageError if it cannot be read now)."""
    try:
        file = read_file(cfg.scenario_file, cfg.scenario_delay)
        cfg.check(file)
    except ValueError as e:
        raise UsageError(f"--scenario-file: {' '.join(str(e).split())}") from None
    return file


def _nothing_to_do(cfg, states, target) -> str | None:
    """The message of a finished run that --resume would not step further (None: it would)."""
    if any(st["step"] < cfg.steps and st["stopped"] is None for st in states.values() if st):
        return None
    st = next(iter(states.values()))
    if any(str(s["stopped"]).startswith("time limit") for s in states.values() if s):
        return (
            f"{target} is finished: it stopped at its {st['stopped']} after {st['elapsed_s']:.0f} s and "
            f"{st['step']} steps; nothing to do (pass --time-limit above {st['elapsed_s']:.0f} to continue)"
        )
    return f"{target} is already finished ({st['step']} steps); nothing to do (pass more --steps to continue)"


def _main(argv) -> int:
    t0 = time.perf_counter()
    a = parser().parse_args(argv)
    if a.resume is not None:
        cfg, out, states, finished = _resume(a)
        target = a.resume
        if isinstance(states, str):
            print(states)
            return 0
        file = _training_file(cfg)
    else:
        nd = cli.use_devices(a.devices, a.devices is not None)
        cfg = config_from_args(a, nd)
        file = a.training_file  # the scenario file, read once by the options' check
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
            ok = tune_all(cfg, file, out, states, log=log, halt_after=a.halt_after, should_stop=lambda: stop.requested)
        except (cli.UsageError, cli.Interrupted):
            raise
        except ValueError as e:  # the tuning itself failed (e.g. no stable start)
            if fresh and not any(CHECKPOINT in fs for _, _, fs in os.walk(out.partial)):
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
