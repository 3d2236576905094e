"""The paper's laws on the MuJoCo robot beside dcaljax's plant (docs/RESULTS.md section 11): RMSE_Tc
(true and through FK of the measured joints) and the peak torque of each law with Table 2's gains
and with K x 0.1 on S1, S2, S1-hw and S2-hw, key 0, the whole task, on dcaljax (`dj.simulate`),
MuJoCo with the paper's mass split (`paper`: must reproduce dcaljax) and MuJoCo with uniform rods
and the nacelle's bodies (`full`: the model gap, docs/MODEL.md).

    python -m benchmarks.mujoco_equivalence [--laws a,b] [--scenarios S1,S2] [--n-steps N] [--json FILE]
"""

from __future__ import annotations

import sys

from benchmarks import output

PROG = "python -m benchmarks.mujoco_equivalence"
GAINS = ("Table 2", "K x 0.1")


def _metrics(roll) -> dict:
    import dcaljax as dj

    # a diverged run: nan (strict JSON: null)
    return dict(
        rmse_mm=float(dj.rmse_cartesian(roll)),
        rmse_measured_mm=float(dj.rmse_cartesian_measured(roll)),
        peak_nm=float(dj.peak_torque(roll).max()),
    )


def runs(laws, scenarios, n_steps) -> list[dict]:
    """One row per (law, gains, scenario): the metrics on each plant."""
    import jax

    import dcaljax as dj
    from dcaljax.mujoco.loop import simulate_mujoco

    robot, key, rows = dj.T3KR(), jax.random.key(0), []
    for law in laws:
        for gname in GAINS:
            g = dj.paper_gains(law)
            g = g if gname == "Table 2" else {**g, "K": 0.1 * g["K"]}
            for name in scenarios:
                sc = dj.scenario(name)
                task = dj.pick_and_throw(sc.a_max, robot, n_steps=n_steps)
                row = dict(law=law, gains=gname, scenario=name)
                row["dcaljax"] = _metrics(dj.simulate(robot, law, g, sc, key, task, record=False))
                for m in ("paper", "full"):
                    roll = simulate_mujoco(robot, law, g, sc, key, masses=m, n_steps=n_steps, record=False)
                    row[m] = _metrics(roll)
                rows.append(row)
                print(_line(row), flush=True)
    return rows


def _line(r) -> str:
    import math

    d, p, f = r["dcaljax"]["rmse_mm"], r["paper"]["rmse_mm"], r["full"]["rmse_mm"]
    rel = lambda x: f"{100 * (x / d - 1):+.2f} %" if math.isfinite(x) and math.isfinite(d) else "diverged"
    return (
        f"| {r['law']} | {r['gains']} | {r['scenario']} | {d:.4f} | {p:.4f} ({rel(p)}) | {f:.4f} ({rel(f)}) "
        f"| {r['full']['rmse_measured_mm']:.4f} | {r['dcaljax']['peak_nm']:.1f} / {r['full']['peak_nm']:.1f} |"
    )


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--laws", default="dcal,arise,rdcal_ag,dcal_sliding", help="comma list of laws")
    p.add_argument("--scenarios", default="S1,S2,S1-hw,S2-hw", help="comma list of named scenarios")
    p.add_argument("--n-steps", type=int, default=None, metavar="N", help="task horizon (default: the whole task)")
    a = p.parse_args(argv)
    import os

    from dcaljax import cli
    from dcaljax.sim import controllers as ctl
    from dcaljax.sim.scenarios import NAMES

    laws = cli.names(a.laws, ctl.NAMES, "--laws", "law")
    scs = cli.names(a.scenarios, NAMES, "--scenarios", "scenario")
    if a.n_steps is not None and a.n_steps < 2:
        raise cli.UsageError("--n-steps must be >= 2")
    json_path = output.check_json(a, PROG)
    cli.use_float64()
    print(f"{PROG}: load {os.getloadavg()[0]:.1f}")
    print(
        "| law | gains | scenario | dcaljax RMSE_Tc mm | MuJoCo paper | MuJoCo full | full, measured joints "
        "| peak N m dcaljax / full |\n|---|---|---|---:|---:|---:|---:|---:|"
    )
    rows = runs(laws, scs, a.n_steps)
    output.write_json(json_path, dict(n_steps=a.n_steps, rows=rows), PROG)
    return 0


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
