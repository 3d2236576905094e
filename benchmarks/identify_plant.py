"""A plant drawn away from S1-hw's nominal values, written as a scenario file, for identification
runs (docs/RESULTS.md, identification): `python -m benchmarks.identify_plant --seed 7 --out FILE`.
FILE's folder is made if missing; an existing FILE is replaced only with --overwrite and only
when this program wrote it (its "program" entry), never through a symbolic link.

Draws (uniform): payloads 0.03-0.30 kg, I_arm x 0.9-1.1, viscous 0.3-1.5 N m s/rad, Coulomb
0.5-2.5 N m, tau_dist -1..1 N m per joint, joint stiffness 3.5-6.5e4 N m/rad, damping 4-9 N m s/rad,
current loop 600-1500 Hz, delay 0 or 1 period (DCAL with Table 2's gains diverges at 2). The
controller's model stays S1-hw's (the log's header records it).
"""

from __future__ import annotations

import sys

import numpy as np

from dcaljax import cli

from . import output

PROG = "python -m benchmarks.identify_plant"


def draw(seed: int):
    """(robot, scenario, controller inertia) of the drawn plant."""
    import jax.numpy as jnp

    import dcaljax as dj
    from dcaljax.studies import identification as idf
    from dcaljax.studies.closed_loop import controller_inertia

    rng = np.random.default_rng(seed)
    rb, sc = dj.T3KR(), dj.scenario("S1-hw")
    u = lambda lo, hi, n=None: rng.uniform(lo, hi, n)
    p = dict(
        payloads=u(0.03, 0.30, 8),
        I_arm=rb.I_arm * u(0.9, 1.1),
        viscous=u(0.3, 1.5, 4),
        coulomb=u(0.5, 2.5, 4),
        tau_dist=u(-1, 1, 4),
        joint_stiffness=u(3.5e4, 6.5e4),
        joint_damping=u(4, 9),
        torque_bw_hz=u(600, 1500),
    )
    delay = int(rng.integers(0, 2))
    I_hat = float(controller_inertia(rb, sc))
    rbt, sct = idf.plant(rb, sc, {k: jnp.asarray(v) for k, v in p.items()}, delay)
    # the scenario's I_arm_error expresses the unchanged controller model on the drawn plant
    from dcaljax.studies.closed_loop import plant_inertia

    sct = sct._replace(I_arm_error=jnp.asarray(I_hat / float(plant_inertia(rbt, sct)) - 1))
    return rbt.replace(I_r=float(rbt.I_r)), sct


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)  # one-line errors (exit 2), signals


def _main(argv) -> int:
    ap = output.parser(PROG, __doc__, json=False)
    ap.add_argument("--seed", type=cli.non_negative_int, default=7)
    ap.add_argument("--out", required=True, type=cli.non_empty, metavar="FILE", help="the scenario file to write")
    ap.add_argument("--overwrite", action="store_true", help=f"replace a scenario file written by {PROG}")
    a = ap.parse_args(argv)
    path = cli.check_output_file(a.out, a.overwrite, "--out", prog=PROG, create_folder=True)
    import dcaljax as dj

    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    rb, sc = draw(a.seed)
    cli.make_folder(path)
    dj.save_scenario(
        path, sc, rb, program=PROG, source=f"{PROG} --seed {a.seed}", provenance=cli.provenance({"seed": a.seed})
    )
    print(f"{a.out}: drawn plant (seed {a.seed})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
