"""Round-off sensitivity of the closed loop, and its agreement with the NumPy reference.

    python -m benchmarks.roundoff [--perturb 1e-15] [--window 1500] [--json FILE]

1. Each law's S1 RMSE_Tc on the full task (Table 2 gains, key 0) with the initial platform
   pose moved by --perturb metres along x: the relative change is how far round-off alone moves
   a full-task figure.
2. Each law's RMSE_Tc and RMSE_J against the NumPy loop of benchmarks/reference_numpy.py on the
   first --window samples of S1 (same noise samples): the relative differences.
"""

from __future__ import annotations

import sys

import jax
import numpy as np

import dcaljax as dj
from dcaljax import cli

from . import output
from . import reference_numpy as ref
from .timing import machine, s1_task

PROG = "python -m benchmarks.roundoff"


LAWS = dj.sim.controllers.PAPER


def sensitivity(law, perturb):
    robot, sc, task = s1_task()
    run = lambda t: float(
        dj.rmse_cartesian(dj.simulate(robot, law, dj.paper_gains(law), sc, jax.random.key(0), t, record=False))
    )
    a = run(task)
    b = run(task._replace(X=task.X.at[0, 0].add(perturb)))
    return {"rmse_tc": a, "rmse_tc_perturbed": b, "relative_change": abs(b / a - 1)}


def numpy_agreement(law, window):
    robot, sc, task = s1_task(n_steps=None)
    task = jax.tree_util.tree_map(lambda a: a[:window] if a.ndim and a.shape[0] == task.t.shape[0] else a, task)
    key = jax.random.key(0)
    noise = np.asarray(sc.noise_std * jax.random.normal(key, (window, 4), task.X.dtype))  # as simulate draws it
    out = dj.simulate(robot, law, dj.paper_gains(law), sc, key, task, record=False)
    r = ref.simulate(robot, law, dj.paper_gains(law), sc, task, noise)
    tc, tj = float(dj.rmse_cartesian(out)), float(dj.rmse_joint(out))
    return {
        "jax_rmse_tc": tc,
        "numpy_rmse_tc": r["rmse_tc"],
        "rel_tc": abs(tc / r["rmse_tc"] - 1),
        "rel_j": abs(tj / r["rmse_j"] - 1),
    }


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--perturb", type=cli.finite_float, default=1e-15)
    p.add_argument("--window", type=cli.positive_int, default=1500)
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    if not a.window >= 2:
        p.error("--window must be >= 2")
    R = {"machine": machine(), "args": vars(a), "sensitivity": {}, "numpy": {}}
    for law in LAWS:
        s = R["sensitivity"][law] = sensitivity(law, a.perturb)
        print(
            f"{law}: full S1 RMSE_Tc {s['rmse_tc']:.12g} mm, X0 + {a.perturb:g} m: {s['rmse_tc_perturbed']:.12g} "
            f"mm, relative change {s['relative_change']:.2g}",
            flush=True,
        )
    for law in LAWS:
        r = R["numpy"][law] = numpy_agreement(law, a.window)
        print(
            f"{law}: first {a.window} samples, JAX {r['jax_rmse_tc']:.12g} vs NumPy {r['numpy_rmse_tc']:.12g} mm: "
            f"relative difference RMSE_Tc {r['rel_tc']:.2g}, RMSE_J {r['rel_j']:.2g}",
            flush=True,
        )
    output.write_json(json_path, R, PROG)
    return 0


if __name__ == "__main__":
    sys.exit(main())
