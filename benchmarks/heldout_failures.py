"""Where tuned gains fail on the held-out hardware Monte Carlo (docs/RESULTS.md section 5).

    python -m benchmarks.heldout_failures --results out/tuned/results.json [--set tuned]

Reads the per-draw validation of a `tune.optimize` run (results.json: diverged, peak motor
torque) and redraws its held-out scenarios (`dcaljax.tuning.families.validation_draws`, the run's seed and
count; no simulation), then prints the failed draws (diverged, or a peak motor torque over the
limit) by delay, and within the largest delay by thirds of joint stiffness, I_arm error, a_max.
A run trained on a scenario file is refused: its draws are not the default validation's.
"""

from __future__ import annotations

import sys

import numpy as np

from benchmarks import output

PROG = "python -m benchmarks.heldout_failures"


def _thirds(x, bad) -> str:
    q = np.quantile(x, [0, 1 / 3, 2 / 3, 1])
    parts = []
    for i in range(3):
        m = (x >= q[i]) & (x <= q[i + 1])
        parts.append(f"[{q[i]:.4g}, {q[i + 1]:.4g}]: {int(bad[m].sum())}/{int(m.sum())}")
    return ", ".join(parts)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__, json=False)
    p.add_argument("--results", required=True, metavar="FILE", help="results.json of a tune.optimize run")
    p.add_argument("--set", default="tuned", help="gain set of the validation (default tuned)")
    a = p.parse_args(argv)
    from dcaljax import cli

    cli.use_float64()  # the tuner's precision: its draws are float64 draws
    r = cli.read_json(a.results, "give the results.json of a finished tune.optimize run", "tuner results")
    v = r.get("validation") if isinstance(r, dict) else None
    if not v or a.set not in v.get("runs", {}):
        raise cli.UsageError(f"{a.results} has no held-out validation of gain set {a.set!r}")
    if r.get("provenance", {}).get("config", {}).get("scenario_file"):
        raise cli.UsageError(f"{a.results} was trained on a scenario file; its draws are not the default validation's")
    from dcaljax.tuning import families as plant

    runs, tau_max = v["runs"][a.set], float(r["tau_max"])
    scs, _ = plant.validation_draws(int(v["seed"]), int(v["n"]))
    div = np.asarray(runs["diverged"], float) > 0
    peak = np.asarray([np.inf if x is None else x for x in runs["peak_motor"]], float)
    bad = div | ~(np.nan_to_num(peak, nan=np.inf) <= tau_max)
    d = np.asarray(scs.delay_steps)
    print(f"{a.results}, {a.set}: {int(bad.sum())}/{bad.size} failed ({int(div.sum())} diverged)")
    for k in np.unique(d):
        print(f"  delay {k}: {int(bad[d == k].sum())}/{int((d == k).sum())} failed, {int(div[d == k].sum())} diverged")
    top = d == d.max()
    for f in ("joint_stiffness", "I_arm_error", "a_max"):
        print(
            f"  delay {d.max()}, failed by thirds of {f}: {_thirds(np.asarray(getattr(scs, f), float)[top], bad[top])}"
        )
    return 0


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
