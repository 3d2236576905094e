"""`python -m dcaljax.paper`: Table 3 and Figs. 2-11 of the paper, written to a folder.

    python -m dcaljax.paper [--scenarios S1,S2] [--controllers ...] [--seeds 3] [--out out/paper] [--devices N]

Writes OUT/table3.json (or --json FILE) and the figures, working in OUT.partial. Ctrl-C or
SIGTERM stops after the current (law, scenario); the finished ones are then written to
OUT.partial/table3.json (marked "interrupted") and the run can be started again with
--overwrite.
"""
from __future__ import annotations

import dataclasses
import os
import sys

from .. import cli
from .. import controllers as ctl
from ..gainsio import gains_to_json, load_gains, write_json
from ..paper import LABELS, LAWS, PAPER, run_study, study_gains, table3, torque_table
from ..scenarios import NAMES as SCENARIOS

PROG = "python -m dcaljax.paper"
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


def _parser():
    p = cli.Parser(prog=PROG, description="Reproduce the paper's Table 3 and Figs. 2-11")
    p.add_argument("--scenarios", default="S1,S2")
    p.add_argument("--controllers", default=",".join(LAWS))
    p.add_argument("--seeds", type=int, default=3, help="noise seeds per (law, scenario)")
    p.add_argument("--out", type=cli.non_empty, default="out/paper", help="folder for the figures and the JSON")
    p.add_argument("--json", default=None, help="Table 3 as JSON (default OUT/table3.json)")
    p.add_argument("--gains", action="append", default=[],
                   help="gains.json from tune.optimize (repeatable, at most one per law run)")
    p.add_argument("--k-scale", type=float, default=1.0,
                   help="multiply every law's adaptation gain K (a deviation from Table 2; docs/RESULTS.md)")
    p.add_argument("--model", choices=("default", "fit"), default="default",
                   help="fit: the model calibrated against Table 3 (dj.paper_fit(), docs/RESULTS.md section 8)")
    p.add_argument("--overwrite", action="store_true", help=f"replace an output folder (or --json file) of {PROG}")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--devices", type=cli.positive_int, default=None, metavar="N",
                   help="host devices the noise seeds are spread over (default: one per core; used when they "
                        "divide --seeds)")
    return p


def config_from_args(a) -> tuple[Config, dict]:
    """(Config, {law: gains}) of the command line; UsageError on bad input."""
    scen = cli.names(a.scenarios, SCENARIOS, "--scenarios", "scenario")
    laws = cli.names(a.controllers, ctl.NAMES, "--controllers", "controller")
    if a.model == "fit":
        fit_laws = ("dcal", "arise", "rdcal_ag")
        if a.controllers == ",".join(LAWS):
            laws = fit_laws
        bad = [x for x in laws if x not in fit_laws]
        if bad or a.gains or a.k_scale != 1.0:
            raise cli.UsageError("--model fit runs the paper's laws dcal, arise, rdcal_ag with Table 2's gains: "
                                 "no --gains, no --k-scale" + (f", not {', '.join(bad)}" if bad else ""))
        if any(x not in ("S1", "S2") for x in scen):
            raise cli.UsageError("--model fit has the scenarios S1 and S2 only")
    if a.seeds < 1:
        raise cli.UsageError("--seeds must be >= 1")
    if not (a.k_scale == a.k_scale and abs(a.k_scale) != float("inf") and a.k_scale > 0):
        raise cli.UsageError(f"--k-scale must be finite and positive, got {a.k_scale}")
    files, gains = {}, {}
    for path in a.gains:
        name, g = load_gains(path)  # ValueError naming the file
        if name not in laws:
            raise cli.UsageError(f"gains file {path} is for {name!r}, which is not in --controllers {','.join(laws)}")
        if name in files:
            raise cli.UsageError(f"two gains files for {name!r}: {files[name]} and {path}")
        files[name], gains[name] = path, g
    return Config(scen, laws, a.seeds, files, a.k_scale, not a.no_figures, a.model), gains


def _main(argv) -> int:
    a = _parser().parse_args(argv)
    cfg, gains = config_from_args(a)
    out = cli.OutputFolder(a.out, PROG, overwrite=a.overwrite)
    json_in_out, json_path = "table3.json", None
    if a.json is not None:
        j = os.path.realpath(os.path.abspath(a.json)) if a.json.strip() else ""
        if j.startswith(out.path + os.sep):
            json_in_out = os.path.relpath(j, out.path)
        else:
            json_path = cli.check_output_file(a.json, a.overwrite, "--json")

    nd = cli.use_devices(a.devices, a.devices is not None)  # before any JAX computation
    import jax
    import jax.numpy as jnp

    from ..robot import T3KR
    robot, kw = T3KR(), {}
    print(f"dcaljax paper reproduction: {', '.join(cfg.laws)} on {', '.join(cfg.scenarios)}, {cfg.seeds} noise seed(s) "
          f"each (jax {jax.__version__}, {jnp.zeros(()).dtype}, {nd} device(s))" + (f", K x {cfg.k_scale:g}" if cfg.k_scale != 1 else "")
          + (", model: the calibrated fit (docs/RESULTS.md section 8)" if cfg.model == "fit" else ""))
    g = study_gains(cfg.laws, gains, cfg.k_scale)
    if cfg.model == "fit":
        from ..fit import paper_fit
        fit = paper_fit()
        robot, g = fit.robot, {law: fit.gains[law] for law in cfg.laws}
        kw = dict(scenarios=fit.scenarios, controllers=fit.laws)
    bar = cli.Progress(NAME, len(cfg.laws) * len(cfg.scenarios), "runs")
    with cli.Stop(NAME) as stop:
        out.begin()
        res, rollouts = run_study(robot, list(cfg.laws), list(cfg.scenarios), cfg.seeds, g, record=cfg.figures,
                                  progress=lambda k, n: bar.update(k), stop=lambda: stop.requested, **kw)
        doc = {"results": res, "paper": PAPER, "seeds": cfg.seeds, "k_scale": cfg.k_scale, "model": cfg.model, "devices": nd,
               **({"controllers": dict(kw["controllers"])} if kw else {}),
               "gains": {law: gains_to_json(v) for law, v in g.items()}, "provenance": cli.provenance(cli.config_to_json(cfg))}
        if stop.requested:
            n_done = sum(len(v) for v in res.values())
            p = out.write_json("table3.json", {**doc, "interrupted": True}, indent=2)
            stop.check(f"{n_done} of {bar.total} (law, scenario) runs written to {p}; start again with "
                       f"{PROG} ... --overwrite")
        t3, tq = table3(res, list(cfg.scenarios)), torque_table(res, list(cfg.scenarios), float(robot.tau_max))
        print("\nTable 3 (ours: mean ± std over noise seeds; paper beside)\n" + t3 + "\n\n" + tq)
        written = [out.write_json(json_in_out, doc, indent=2)]
        if cfg.figures:
            from ..scenarios import scenario
            from ..trajectory import default_horizon, pick_and_throw
            from ..plots import paper_figures
            task = pick_and_throw(scenario(cfg.scenarios[0]).a_max, robot, n_steps=default_horizon())
            written += paper_figures(robot, task, rollouts, list(cfg.scenarios), list(cfg.laws), LABELS, out.path_of)
        if json_path is not None:
            write_json(json_path, doc, indent=2)
        out.commit()
    if stop.requested:
        print(f"{NAME}: the interrupt came after the last safe point; the run is finished", file=sys.stderr)
    final = lambda p: os.path.join(a.out, os.path.relpath(p, out.partial))
    print(f"\nwrote {a.json if a.json else final(written[0])}")
    for p in written[1:]:
        print(f"wrote {final(p)}")
    return 0


def main(argv=None) -> int:
    return cli.run_main(NAME, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
