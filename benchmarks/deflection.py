"""Deflection feedforward and link-side sensing on the hardware plant (docs/RESULTS.md, section 9).

    python -m benchmarks.deflection [--n 64] [--seed 1] [--sets robust,dcal,rdcal] [--gains FILE,...]
                                    [--only VARIANTS] [--json FILE] [--overwrite]

Every row runs on the same held-out hardware Monte Carlo draws (`sample_scenarios(hw=True)`,
joint stiffness 3.5e4..6.5e4 N m/rad, delay 0..2 samples) with the same noise keys: each gains
set with the rotor encoder (off), with the deflection feedforward `<law>_defl` (k_hat = 5e4,
the nominal stiffness, so up to 30 % off the draw's own), with k_hat 30 % low and high, with a
link encoder (20 bits, 1e-5 rad noise) and with both encoders (position from the link, velocity
from the rotor). Prints a markdown table: mean / p95 RMSE_Tc, diverged runs, runs within the
motor torque limit; --json FILE the rows too (replaced only with --overwrite, only a file of this
benchmark's).
"""

from __future__ import annotations

import os
import sys
import time

import jax
import numpy as np

import dcaljax as dj
from dcaljax import cli
from dcaljax.sim.controllers.deflection import K_HAT0
from dcaljax.studies.montecarlo import monte_carlo

from . import output

PROG = "python -m benchmarks.deflection"

# RDCAL-AG tuned on S1-hw + S2-hw, nominal and perturbed (docs/RESULTS.md section 7, `tune --robust`):
# its multipliers of Table 2 as printed there.
ROBUST = {
    "Lambda_pm": 5.06,
    "Lambda_p_bar": 0.35,
    "Lambda_vm": 4.31,
    "Lambda_v_bar": 552.0,
    "lam": 0.011,
    "sigma": 1.29,
    "K": 0.22,
    "beta": 0.53,
}
LINK = {"link_counts": 2.0**20, "link_noise_std": 1e-5}


def gains_sets():
    k01 = lambda law: {**dj.paper_gains(law), "K": 0.1 * dj.paper_gains(law)["K"]}
    robust = {k: v * ROBUST.get(k, 1.0) for k, v in dj.paper_gains("rdcal_ag").items()}
    return {
        "robust": ("RDCAL-AG, hw-robust", "rdcal_ag", robust),
        "dcal": ("DCAL, Table 2 K x 0.1", "dcal", k01("dcal")),
        "arise": ("ARISE, Table 2 K x 0.1", "arise", k01("arise")),
        "rdcal": ("RDCAL-AG, Table 2 K x 0.1", "rdcal_ag", k01("rdcal_ag")),
    }


def rows(label, law, g, sc, k_hat=K_HAT0):
    yield label, "off", law, g, sc
    for f, name in ((1.0, "feedforward"), (0.7, "feedforward, k_hat -30 %"), (1.3, "feedforward, k_hat +30 %")):
        yield label, name, law + "_defl", {**g, "k_hat": f * k_hat}, sc
    yield (
        label,
        "link encoder",
        law,
        g,
        sc._replace(
            sensing=np.full(np.shape(sc.a_max), 1, np.int32),
            **{k: np.full(np.shape(sc.a_max), v) for k, v in LINK.items()},
        ),
    )
    yield (
        label,
        "both encoders",
        law,
        g,
        sc._replace(
            sensing=np.full(np.shape(sc.a_max), 2, np.int32),
            **{k: np.full(np.shape(sc.a_max), v) for k, v in LINK.items()},
        ),
    )


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)  # one-line errors (exit 2), signals


def _main(argv):
    p = output.parser(PROG, __doc__)  # --json FILE, --overwrite
    p.add_argument("--n", type=cli.positive_int, default=64)
    p.add_argument("--seed", type=cli.non_negative_int, default=1)
    p.add_argument("--sets", default="robust,dcal,rdcal", help="gains sets, in order: robust, dcal, arise, rdcal")
    p.add_argument("--only", default=None, help="run only the variants whose name starts with one of these (comma)")
    p.add_argument(
        "--gains",
        default=None,
        help="gains files, comma-separated: their rows too (a <law>_defl file with its own k_hat, "
        "a plain law's with k_hat = 5e4)",
    )
    a = p.parse_args(argv)
    json_path = output.check_json(a, PROG)  # before any work
    dj.use_x64()
    dj.use_cpu_devices()
    jax.config.update("jax_compilation_cache_dir", os.path.join(".pytest_cache", "jax"))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    sc = dj.sample_scenarios(jax.random.key(a.seed), a.n, hw=True)
    key = jax.random.key(a.seed + 1000)
    limit = dj.T3KR().tau_max
    out = []
    print(f"{a.n} hardware draws, seed {a.seed}; load {os.getloadavg()[0]:.1f}", flush=True)
    print("| gains | sensing / compensation | mean RMSE_Tc [mm] | p95 | diverged | within torque limit |")
    print("|---|---|---|---|---|---|")
    sets = gains_sets()
    todo = [sets[k] for k in a.sets.split(",") if k]
    for path in (a.gains or "").split(","):
        if not path:
            continue
        law, g = dj.load_gains(path)
        where = os.path.basename(os.path.dirname(os.path.abspath(path)))
        if law.endswith("_defl"):
            todo.append(
                (
                    f"{law[: -len('_defl')]} tuned with k_hat ({where})",
                    law[: -len("_defl")],
                    {k: v for k, v in g.items() if k != "k_hat"},
                    g["k_hat"],
                )
            )
        else:
            todo.append((f"{law} tuned ({where})", law, g, K_HAT0))
    for label, law, g, *k_hat in todo:
        for label, variant, name, gv, s in rows(label, law, g, sc, *k_hat):
            if a.only and not variant.startswith(tuple(a.only.split(","))):
                continue
            t0 = time.perf_counter()
            r = monte_carlo(name, {name: gv}, s, key, chunk=a.n).runs[name]
            ok = ~np.asarray(r["diverged"])
            within = ok & (np.max(np.asarray(r["peak_torque"]), -1) <= limit)
            rc = np.asarray(r["rmse_cartesian"])[ok]
            row = dict(
                gains=label,
                variant=variant,
                law=name,
                mean=float(np.mean(rc)) if rc.size else None,
                p95=float(np.percentile(rc, 95)) if rc.size else None,
                diverged=int((~ok).sum()),
                within=float(within.mean()),
                seconds=time.perf_counter() - t0,
            )
            out.append(row)
            f = lambda v: "—" if v is None else f"{v:.3f}"
            print(
                f"| {label} | {variant} | {f(row['mean'])} | {f(row['p95'])} | {row['diverged']}/{a.n} | "
                f"{100 * row['within']:.1f} % |",
                flush=True,
            )
    output.write_json(json_path, dict(n=a.n, seed=a.seed, rows=out), PROG)
    return 0


if __name__ == "__main__":
    sys.exit(main())
