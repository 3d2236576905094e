"""`python -m dcaljax.cli.record`: one closed-loop run written as a log (dcaljax/files/log_file.py, docs/LOGS.md).

    python -m dcaljax.cli.record --controller LAW --scenario NAME [--scenario-file FILE] [--gains FILE]
                             [--seed N] [--n-steps N] [--plant mujoco [--masses full|paper]]
                             --out DIR [--overwrite]

Writes DIR/log.csv and DIR/log.json (its header) and the manifest, working in DIR.partial.
--scenario-file: a scenario file (`dj.save_scenario`, `tune.identify`'s output) instead of a
named scenario: its robot too. --gains: a gains file of LAW (default Table 2's). --plant mujoco:
the run is made on the MuJoCo robot (`dcaljax.mujoco.loop`; the header's `plant` says which), the
log an independent robot's, for `tune.identify`.
"""

from __future__ import annotations

import sys

from .. import cli

NAME = "record"
PROG = "python -m dcaljax.cli.record"


def _parser():
    from ..sim.scenarios import NAMES

    p = cli.Parser(prog=PROG, description="Record one closed-loop run as a log (CSV + JSON header)")
    p.add_argument("--controller", required=True, type=cli.non_empty, help="control law (dcaljax.sim.controllers)")
    p.add_argument("--scenario", default=None, help=f"named scenario: {', '.join(NAMES)}")
    p.add_argument("--scenario-file", default=None, help="a scenario file instead (dj.load_scenario)")
    p.add_argument("--gains", default=None, help="gains file of the law (default: Table 2)")
    p.add_argument("--seed", type=cli.non_negative_int, default=0, help="sensor-noise seed")
    p.add_argument("--n-steps", type=cli.positive_int, default=None, help="samples (default: the full task)")
    cli.plant_options(p, "the run is made on")
    cli.output_options(p, PROG, required=True)
    return p


def _inputs(a):
    """(robot, controller, gains, scenario, scenario label) of the command line; UsageError on bad input."""
    from ..sim import controllers as ctl
    from ..files.gains_file import load_gains
    from ..model.robot import T3KR
    from ..files.scenario_file import load_robot, load_scenario
    from ..sim.scenarios import NAMES, scenario

    try:
        ctl.check_name(a.controller)
    except ValueError as e:
        raise cli.UsageError(f"--controller: {e}") from None
    if (a.scenario is None) == (a.scenario_file is None):
        raise cli.UsageError("give one of --scenario NAME or --scenario-file FILE")
    if a.scenario is not None:
        cli.names(a.scenario, NAMES, "--scenario", "scenario")
        robot, sc, label = T3KR(), scenario(a.scenario), a.scenario
    else:
        robot, sc, label = load_robot(a.scenario_file), load_scenario(a.scenario_file), a.scenario_file
    gains = ctl.paper_gains(a.controller)
    if a.gains is not None:
        law, gains = load_gains(a.gains)
        if law != a.controller:
            raise cli.UsageError(f"--gains {a.gains} holds gains of {law}, not of --controller {a.controller}")
    from ..model.trajectory import default_horizon

    if a.n_steps is not None and a.n_steps > default_horizon():
        raise cli.UsageError(f"--n-steps must be at most {default_horizon()} (the task's horizon), got {a.n_steps}")
    if a.n_steps is not None and a.n_steps < 2:
        raise cli.UsageError("--n-steps must be at least 2")
    return robot, a.controller, gains, sc, label


def _main(argv):
    a = _parser().parse_args(argv)
    cli.use_float64()  # the program's precision, before any JAX array
    robot, law, gains, sc, label = _inputs(a)
    plant, masses = cli.plant_of(a)
    out = cli.OutputFolder(a.out, NAME, overwrite=a.overwrite)
    cli.compile_cache()  # a program run again loads what it compiled
    import jax

    from ..studies.closed_loop import controller_inertia
    from ..files.log_file import save_log
    from ..sim.simulation import simulate
    from ..model.trajectory import default_horizon, pick_and_throw

    with cli.Stop(PROG) as stop:
        task = pick_and_throw(sc.a_max, robot, n_steps=a.n_steps or default_horizon())
        key = jax.random.key(a.seed)
        if plant == "mujoco":
            from ..mujoco.loop import simulate_mujoco

            roll = simulate_mujoco(robot, law, gains, sc, key, masses=masses, n_steps=task.t.shape[0])
        else:
            roll = simulate(robot, law, gains, sc, key, task)
        I_hat = controller_inertia(robot, sc)
        stop.check(f"start again with: {PROG} ... --out {a.out} --overwrite")
        out.begin()
        path = out.path_of("log.csv")
        out.path_of("log.json")
        save_log(
            roll,
            path,
            controller=law,
            gains=gains,
            scenario=sc,
            robot=robot,
            controller_I_arm=float(I_hat),
            seed=a.seed,
            scenario_source=label,
            diverged=bool(roll.diverged),
            plant=plant if plant == "dcaljax" else f"mujoco:{masses}",
            provenance=cli.provenance(
                dict(controller=law, scenario=label, gains=a.gains, seed=a.seed, n_steps=task.t.shape[0], plant=plant)
                | ({"masses": masses} if plant == "mujoco" else {})
            ),
        )
        out.commit()
    from ..sim.metrics import rmse_cartesian_measured, summary_rmse

    rmse, rmse_m = float(summary_rmse(roll.summary)[0]), float(rmse_cartesian_measured(roll))
    where = f" on the MuJoCo robot ({masses} masses)" if plant == "mujoco" else ""
    print(
        f"{PROG}: {law} on {label}{where}, {task.t.shape[0]} samples ({task.t.shape[0] * float(task.dt):.3f} s), "
        f"RMSE_Tc {rmse:.4f} mm (through FK of the measured joints {rmse_m:.4f} mm)"
        f"{' (diverged)' if bool(roll.diverged) else ''} -> {out.given}/log.csv, log.json"
    )
    return 0


def main(argv=None) -> int:
    return cli.run_main(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
