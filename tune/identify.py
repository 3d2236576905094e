"""Identify the plant from run logs: `python -m tune.identify`.

    python -m tune.identify --log FILE [--log FILE ...] --out DIR [--starts N] [--iters N]
                            [--delays 0,1,2,3] [--prefix N] [--seed N] [--overwrite]

Fits payload masses, I_arm, viscous and Coulomb friction and tau_dist per joint and, where the
logs' plant has them, joint stiffness, damping and current-loop bandwidth, by Levenberg-Marquardt
through the closed loop (dcaljax/studies/identification.py); enumerates the delay; estimates the noise level.
Writes DIR/scenario.json (`dj.load_scenario`, `dj.load_robot`), DIR/results.json and
DIR/report.md (each parameter with its 95 % interval from the Gauss-Newton covariance, or "not
identified"; the correlations; the residual against the noise floor), working in DIR.partial.
"""

from __future__ import annotations

import hashlib
import os
import shlex
import sys
import time

import numpy as np

from dcaljax import cli

NAME = "tune.identify"
PROG = "python -m tune.identify"


def _parser():
    p = cli.Parser(prog=PROG, description="Identify the plant (masses, friction, joints, delay) from run logs")
    p.add_argument("--log", action="append", required=True, type=cli.non_empty, help="RUN.csv (repeatable)")
    p.add_argument("--starts", type=cli.positive_int, default=2, help="LM starts on the whole logs (default 2)")
    p.add_argument("--iters", type=cli.positive_int, default=10, help="Jacobians per start (default 10)")
    p.add_argument("--delays", default=None, help="delay candidates, comma-separated (default 0,1,2,3)")
    p.add_argument("--prefix", type=cli.positive_int, default=2500, help="samples the delay is chosen on")
    p.add_argument("--seed", type=cli.non_negative_int, default=0, help="seed of the random starts")
    cli.output_options(p, PROG, required=True)
    return p


def _once(paths):
    """UsageError for a log given twice: the same file under two spellings (or links), or two
    files of the same content; the fit would count its samples twice and narrow every interval."""
    seen = {}
    for p in paths:
        try:
            st = os.stat(p)
            with open(p, "rb") as f:
                digest = hashlib.sha256(f.read()).hexdigest()
        except OSError:
            continue  # load_log names the problem
        for key, why in (((st.st_dev, st.st_ino), "is the same file as"), (digest, "has the same content as")):
            if key in seen:
                raise cli.UsageError(
                    f"--log {p} {why} --log {seen[key]}: a log given twice would count its samples twice "
                    "(residuals doubled, intervals narrowed by sqrt 2); give each log once"
                )
            seen[key] = p


def read_logs(paths):
    """[(path, Log)] checked together: one line naming the file and the problem (UsageError);
    a log given twice is refused (`_once`)."""
    _once(paths)
    from dcaljax.files.json_file import is_number
    from dcaljax.files.log_file import load_log
    from dcaljax.files.scenario_file import scenario_from_json
    from dcaljax.sim import controllers as ctl
    from dcaljax.sim.scenarios import HW_FIELDS

    logs, structure = [], None
    for p in paths:
        try:
            log = load_log(p)
            h = log.header
            ctl.check_name(h.get("controller"))
            gains = dict(h.get("gains") or {})
            ctl.validate_gains(h["controller"], {k: np.asarray(v, float) for k, v in gains.items()})
            sc = scenario_from_json(h.get("scenario"), f"log {p}")
        except (ValueError, TypeError) as e:
            raise cli.UsageError(str(e) if str(e).startswith(("log ", "cannot", p)) else f"log {p}: {e}") from None
        if not is_number(h.get("controller_I_arm")):
            raise cli.UsageError(f"log {p}: the header lacks controller_I_arm (the controller's model inertia)")
        s = tuple(getattr(sc, k) is None for k in HW_FIELDS)
        if structure is not None and s != structure:
            raise cli.UsageError(
                f"log {p}: its plant has other hardware effects than {paths[0]}'s; identify logs of one plant together"
            )
        structure = s
        logs.append((p, log, sc))
    return logs


def _delays(text):
    from dcaljax.sim.scenarios import DELAY_MAX

    if text is None:
        return None
    try:
        ds = [int(s) for s in text.split(",")]
    except ValueError:
        raise cli.UsageError(f"--delays {text!r} must be whole numbers, comma-separated") from None
    if not ds or any(d < 0 or d > DELAY_MAX for d in ds) or len(set(ds)) != len(ds):
        raise cli.UsageError(f"--delays {text!r}: distinct whole numbers in 0..{DELAY_MAX}")
    return ds


def problems_of(logs):
    """dcaljax.studies.identification Problems of the logs; UsageError when a log's reference is not the P&T
    task at its header's a_max (the reference the fit regenerates)."""
    from dcaljax.studies import identification as idf
    from dcaljax.files.scenario_file import robot_from_json

    out = []
    for p, log, sc in logs:
        robot = robot_from_json(log.header.get("robot") or {}, f"log {p}")
        gains = {k: np.asarray(v, float) if isinstance(v, list) else float(v) for k, v in log.header["gains"].items()}
        pr = idf.problem(robot, log.header["controller"], gains, sc, log.q_m, I_hat=log.header["controller_I_arm"])
        gap = float(np.max(np.abs(np.asarray(pr.task.q) - log.q_d)))
        if not gap < 1e-9:
            raise cli.UsageError(
                f"log {p}: its reference q_d is not the pick-and-throw task at a_max = "
                f"{float(sc.a_max):.6g} m/s^2 (off by {gap:.3g} rad); the fit needs that task"
            )
        out.append(pr)
    return out


def _main(argv):
    a = _parser().parse_args(argv)
    cli.use_float64()  # the program's precision, before any JAX array
    delays = _delays(a.delays)
    logs = read_logs(a.log)
    out = cli.OutputFolder(a.out, NAME, overwrite=a.overwrite)
    cli.compile_cache()  # a program run again loads what it compiled
    from dcaljax.studies import identification as idf
    from dcaljax.studies import identification_stats as st

    from .identify_report import forward_time, outputs

    hint = f"nothing was written; start again with: {PROG} {shlex.join(sys.argv[1:] if argv is None else argv)}"
    with cli.Stop(PROG) as stop:
        prs = problems_of(logs)
        stop.check(hint)
        t_fwd = forward_time(prs[0])
        stop.check(hint)
        t0 = time.perf_counter()

        def progress(stage, i, cost):
            sys.stderr.write(f"[{NAME}] {stage}: iteration {i}, cost {cost:.6g}, {time.perf_counter() - t0:.1f} s\n")

        try:
            fit, names, profile, times = idf.identify(
                prs,
                delays,
                a.starts,
                a.iters,
                a.prefix,
                seed=a.seed,
                callback=progress,
                should_stop=lambda: stop.requested,
            )
        except idf.Stopped:  # within a rollout of the Ctrl-C: the fit is one piece, nothing is written
            stop.check(hint)
        stats = st.summary(fit, names, [int(pr.q_m.shape[0]) for pr in prs])
        times.update(forward_s=t_fwd, fit_over_forward=times["fit_s"] / t_fwd)
        out.begin()
        text = outputs(out, a, logs, prs, fit, names, profile, times, stats)
        out.commit()
    print(text)
    return 0


def main(argv=None) -> int:
    return cli.run_main(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
