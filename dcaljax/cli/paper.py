"""`python -m dcaljax.cli.paper`: Table 3 and Figs. 2-11 of the paper, written to a folder.

    python -m dcaljax.cli.paper [--scenarios S1,S2] [--controllers ...] [--seeds 3] [--out out/paper] [--devices N]
                                [--plant mujoco [--masses full|paper]]

Writes OUT/table3.json (or --json FILE) and the figures, working in OUT.partial. Ctrl-C or
SIGTERM stops after the current (law, scenario); the finished ones are then written to
OUT.partial/table3.json (marked "interrupted") and the run can be started again with
--overwrite. --plant mujoco: the runs on the MuJoCo robot (an engine nobody here wrote). Table 3
gives RMSE_Tc of the true platform (what the paper's is compared to) and, in table3.json,
through FK of the measured joints (rmse_tc_measured_mm, what a real robot reports). A gains file scheduled over the task's phases (tune.optimize --schedule carry)
runs with its schedule. Every JSON file it writes says "program": "python -m dcaljax.cli.paper",
and `--json FILE --overwrite` replaces only such a file.
"""

from __future__ import annotations

import dataclasses
import os
import sys

from .. import cli  # the rest (numpy, JAX, the library) inside the functions: after run_main's signal handler

PROG = "python -m dcaljax.cli.paper"
NAME = "paper"


@dataclasses.dataclass(frozen=True)
class Config:
    """One reproduction: `laws` on `scenarios`, `seeds` noise seeds each, gains from `gains`
    ({law: gains file}, Table 2 for the others), every K times `k_scale`."""

    scenarios: tuple[str, ...]
    laws: tuple[str, ...]
    seeds: int
    gains: dict
    k_scale: float
    figures: bool
    model: str = "default"
    schedules: dict = dataclasses.field(default_factory=dict)  # {law: gain schedule} of scheduled gains files
    plant: str = "dcaljax"  # or "mujoco": the MuJoCo robot of mass model `masses`
    masses: str = "full"


def _parser():
    from ..studies.paper import LAWS

    p = cli.Parser(prog=PROG, description="Reproduce the paper's Table 3 and Figs. 2-11")
    p.add_argument("--scenarios", default="S1,S2")
    p.add_argument("--controllers", default=",".join(LAWS))
    p.add_argument("--seeds", type=cli.positive_int, default=3, help="noise seeds per (law, scenario)")
    cli.output_options(p, PROG, default="out/paper", also=" (or --json file)")
    p.add_argument("--json", default=None, help="Table 3 as JSON (default OUT/table3.json)")
    p.add_argument(
        "--gains",
        action="append",
        default=[],
        help="gains.json from tune.optimize (repeatable, at most one per law run)",
    )
    p.add_argument(
        "--k-scale",
        type=cli.positive_float,
        default=1.0,
        help="multiply every law's adaptation gain K (a deviation from Table 2; docs/RESULTS.md)",
    )
    p.add_argument(
        "--model",
        choices=("default", "fit"),
        default="default",
        help="fit: the model calibrated against Table 3 (dj.paper_fit(), docs/RESULTS.md section 8)",
    )
    cli.plant_options(p)
    p.add_argument("--no-figures", action="store_true")
    p.add_argument(
        "--devices",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="host devices the noise seeds are spread over (default: one per core; used when they divide --seeds)",
    )
    return p


def config_from_args(a) -> tuple[Config, dict]:
    """(Config, {law: gains}) of the command line; UsageError on bad input."""
    from ..sim import controllers as ctl
    from ..files.gains_file import load_schedule
    from ..studies.paper import LAWS
    from ..sim.scenarios import NAMES as SCENARIOS

    scen = cli.names(a.scenarios, SCENARIOS, "--scenarios", "scenario")
    laws = cli.names(a.controllers, ctl.NAMES, "--controllers", "controller")
    if a.model == "fit":
        fit_laws = ctl.PAPER_LAWS
        if a.controllers == ",".join(LAWS):
            laws = fit_laws
        bad = [x for x in laws if x not in fit_laws]
        if bad or a.gains or a.k_scale != 1.0:
            raise cli.UsageError(
                "--model fit runs the paper's laws dcal, arise, rdcal_ag with Table 2's gains: "
                "no --gains, no --k-scale" + (f", not {', '.join(bad)}" if bad else "")
            )
        if any(x not in ("S1", "S2") for x in scen):
            raise cli.UsageError("--model fit has the scenarios S1 and S2 only")
        if a.plant == "mujoco":
            raise cli.UsageError("--model fit is the calibrated model of dcaljax's plant: not with --plant mujoco")
    plant, masses = cli.plant_of(a)
    files, gains, schedules = {}, {}, {}
    for path in a.gains:
        name, g, schedule = load_schedule(path)  # ValueError naming the file
        if name not in laws:
            raise cli.UsageError(f"gains file {path} is for {name!r}, which is not in --controllers {','.join(laws)}")
        if name in files:
            raise cli.UsageError(f"two gains files for {name!r}: {files[name]} and {path}")
        files[name], gains[name] = path, g
        if schedule is not None:
            schedules[name] = schedule
    return Config(scen, laws, a.seeds, files, a.k_scale, not a.no_figures, a.model, schedules, plant, masses), gains


def _json_target(a, out):
    """(name inside OUT or None, path outside OUT or None) of --json, checked now."""
    if a.json is None:
        return "table3.json", None
    j = os.path.realpath(os.path.abspath(a.json)) if a.json.strip() else ""
    for folder in (out.path, out.partial):
        if j == folder or j.startswith(folder + os.sep):
            rel = os.path.relpath(j, out.path) if folder == out.path else None
            if rel is None or not cli.check_name(rel) or not rel.endswith(".json"):
                raise cli.UsageError(
                    f"--json {a.json}: inside {a.out} name a .json file that is not "
                    f"{cli.MANIFEST}" + ("" if rel is not None else f", and not in {out.partial}")
                )
            return rel, None
    return "table3.json", cli.check_output_file(a.json, a.overwrite, "--json", prog=PROG)


def _main(argv) -> int:
    a = _parser().parse_args(argv)
    cfg, gains = config_from_args(a)
    out = cli.OutputFolder(a.out, PROG, overwrite=a.overwrite)
    json_in_out, json_path = _json_target(a, out)
    nd = cli.use_devices(a.devices, a.devices is not None)  # before any JAX computation
    import jax
    import jax.numpy as jnp

    from ..studies.paper import study_gains
    from ..model.robot import T3KR

    robot, kw = T3KR(), {}
    print(
        f"dcaljax paper reproduction: {', '.join(cfg.laws)} on {', '.join(cfg.scenarios)}, {cfg.seeds} noise seed(s) "
        f"each (jax {jax.__version__}, {jnp.zeros(()).dtype}, {nd} device(s))"
        + (f", K x {cfg.k_scale:g}" if cfg.k_scale != 1 else "")
        + (", model: the calibrated fit (docs/RESULTS.md section 8)" if cfg.model == "fit" else "")
        + (f", on the MuJoCo robot ({cfg.masses} masses)" if cfg.plant == "mujoco" else "")
    )
    g = study_gains(cfg.laws, gains, cfg.k_scale)
    if cfg.model == "fit":
        from ..studies.paper_fit import paper_fit

        fit = paper_fit()
        robot, g = fit.robot, {law: fit.gains[law] for law in cfg.laws}
        kw = {"scenarios": fit.scenarios, "controllers": fit.laws}
    with cli.Stop(NAME) as stop:
        written = _run(a, cfg, out, robot, g, kw, nd, json_in_out, json_path, stop)
    if stop.requested:
        print(f"{NAME}: the interrupt came after the last safe point; the run is finished", file=sys.stderr)
    final = lambda p: os.path.join(a.out, os.path.relpath(p, out.partial))
    print(f"\nwrote {a.json if a.json else final(written[0])}")
    for p in written[1:]:
        print(f"wrote {final(p)}")
    return 0


def _run(a, cfg, out, robot, g, kw, nd, json_in_out, json_path, stop) -> list:
    """The study inside `stop`, its Table 3 printed, the files written; their paths in OUT.partial."""
    from ..files.gains_file import gains_to_json
    from ..studies.paper import LABELS, PAPER, run_study, table3, torque_table

    bar = cli.Progress(NAME, len(cfg.laws) * len(cfg.scenarios), "runs")
    out.begin()
    res, rollouts = run_study(
        robot,
        list(cfg.laws),
        list(cfg.scenarios),
        cfg.seeds,
        g,
        log=print,
        record=cfg.figures,
        progress=lambda k, n: bar.update(k),
        stop=lambda: stop.requested,
        schedules=cfg.schedules,
        mujoco=cfg.masses if cfg.plant == "mujoco" else None,
        **kw,
    )
    doc = {
        "program": PROG,
        "results": res,
        "paper": PAPER,
        "seeds": cfg.seeds,
        "k_scale": cfg.k_scale,
        "model": cfg.model,
        "plant": cfg.plant if cfg.plant == "dcaljax" else f"mujoco:{cfg.masses}",
        "devices": nd,
        **({"controllers": dict(kw["controllers"])} if kw else {}),
        **({"schedules": cfg.schedules} if cfg.schedules else {}),
        "gains": {law: gains_to_json(v) for law, v in g.items()},
        "provenance": cli.provenance(cli.config_to_json(cfg)),
    }
    if stop.requested:
        n_done = sum(len(v) for v in res.values())
        p = out.write_json("table3.json", {**doc, "interrupted": True}, indent=2)
        stop.check(
            f"{n_done} of {bar.total} (law, scenario) runs written to {p}; start again with {PROG} ... --overwrite"
        )
    t3, tq = table3(res, list(cfg.scenarios)), torque_table(res, list(cfg.scenarios), float(robot.tau_max))
    print("\nTable 3 (ours: mean ± std over noise seeds; paper beside)\n" + t3 + "\n\n" + tq)
    written = [out.write_json(json_in_out, doc, indent=2)]
    if cfg.figures:
        from ..studies.plots import paper_figures
        from ..sim.scenarios import scenario
        from ..model.trajectory import default_horizon, pick_and_throw

        task = pick_and_throw(scenario(cfg.scenarios[0]).a_max, robot, n_steps=default_horizon())
        written += paper_figures(robot, task, rollouts, list(cfg.scenarios), list(cfg.laws), LABELS, out.path_of)
    out.commit()
    if json_path is not None:
        try:  # again: a file may have appeared there during the run
            cli.check_output_file(json_path, a.overwrite, "--json", prog=PROG)
        except cli.UsageError as e:
            raise cli.UsageError(f"{e} (it appeared during the run; Table 3 is in {a.out})") from None
        cli.write_json(json_path, doc, indent=2)
    return written


def main(argv=None) -> int:
    return cli.run_main(NAME, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
