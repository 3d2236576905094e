"""The files of a Monte Carlo study (`python -m dcaljax.cli.montecarlo`): its finished chunks
(OUT.partial/resume/, read back on --resume) and results.json / samples.csv / the figures."""

from __future__ import annotations

import csv
import os

import numpy as np

from .. import cli
from ..studies.batch import chunk_size
from ..studies.montecarlo import METRICS, hw_fixed, rank_correlations
from ..model.robot import G0, T3KR

STATE = "resume"  # OUT.partial/resume/: config.json and one .npz per finished chunk, removed at the end
RATES = ("rmse_cartesian", "rmse_joint")  # NaN in one: the run diverged (as `monte_carlo` flags a fresh run)


def scenario_columns(sc):
    cols = {"a_max_g": np.asarray(sc.a_max) / G0}
    cols.update({f"payload_{j + 1}_kg": np.asarray(sc.payloads)[:, j] for j in range(8)})
    cols["I_arm_error"], cols["noise_std_rad"] = np.asarray(sc.I_arm_error), np.asarray(sc.noise_std)
    for f, unit in (("viscous", "Nms"), ("coulomb", "Nm"), ("tau_dist", "Nm")):
        cols.update({f"{f}_{j + 1}_{unit}": np.asarray(getattr(sc, f))[:, j] for j in range(4)})
    if sc.joint_stiffness is not None:  # the hardware factors of a --hw study
        cols["joint_stiffness_Nm_per_rad"] = np.asarray(sc.joint_stiffness)
        cols["delay_steps"] = np.asarray(sc.delay_steps)
    return cols


def metric_columns(name, r):
    land = r["landing_error"]
    fin = np.isfinite(land)
    mean = np.where(fin.any(1), np.nansum(np.where(fin, land, 0), 1) / np.maximum(fin.sum(1), 1), np.nan)
    worst = np.where(fin.any(1), np.max(np.where(fin, land, -np.inf), 1), np.nan)
    return {
        f"{name}_rmse_cartesian_mm": r["rmse_cartesian"],
        f"{name}_rmse_cartesian_measured_mm": r["rmse_cartesian_measured"],
        f"{name}_rmse_joint_deg": r["rmse_joint"],
        f"{name}_peak_motor_torque_Nm": np.max(r["peak_torque"], 1),
        f"{name}_saturation_fraction": r["saturation_fraction"],
        f"{name}_landing_mean_mm": mean,
        f"{name}_landing_worst_mm": worst,
        f"{name}_diverged": r["diverged"].astype(int),
    }


def chunk_file(name, start):
    return f"{STATE}/{name}-{start:07d}.npz"


def load_done(folder, cfg) -> dict:
    """The chunks an interrupted study of `cfg` left in `folder` (its OUT.partial)."""
    done = {}
    d = os.path.join(folder, STATE)
    c = chunk_size(cfg.n, cfg.chunk, cfg.devices)
    fix = "delete it and resume again (that chunk is recomputed)"
    for law in cfg.controllers:
        for f in sorted(os.listdir(d)) if os.path.isdir(d) else ():
            if not (f.startswith(law + "-") and f.endswith(".npz") and f[len(law) + 1 : -4].isdigit()):
                continue
            path, start = os.path.join(d, f), int(f[len(law) + 1 : -4])
            try:
                with np.load(path) as z:
                    m = {k: z[k] for k in z.files}
            except Exception as e:  # noqa: BLE001 -- whatever is wrong with the file, it is named (BadZipFile ...)
                raise cli.UsageError(f"chunk file {path} is damaged ({e}); {fix}") from None
            if start % c or start >= cfg.n or set(m) != set(METRICS) or not _shaped(m, min(c, cfg.n - start)):
                raise cli.UsageError(
                    f"chunk file {path} does not belong to this study ({cfg.n} runs in chunks of {c}); {fix}"
                )
            done.setdefault(law, {})[start] = {**m, "diverged": diverged(m)}
    return done


def _shaped(m, k) -> bool:
    """Whether chunk metrics `m` are numbers of k runs each, shaped as `monte_carlo` returns them."""
    ndim = {"peak_torque": 2, "landing_error": 2}
    return (
        all(v.dtype.kind in "biuf" and v.ndim == ndim.get(name, 1) and len(v) == k for name, v in m.items())
        and m["peak_torque"].shape[1] == 4
    )


def diverged(m) -> np.ndarray:
    """The runs of chunk metrics `m` that diverged: flagged so, or with a NaN / inf metric
    (a run whose numbers cannot be averaged counts as diverged, never as n - 1 runs)."""
    bad = np.asarray(m["diverged"]).astype(bool)
    for k in RATES:
        v = np.asarray(m[k], float)
        bad = bad | ~np.isfinite(v).reshape(len(v), -1).all(1)
    return bad


def write_outputs(out: cli.OutputFolder, cfg, sc, res, jax_version, platform, processes: int = 1, robot=None) -> None:
    """results.json, samples.csv and the figures of a finished study into OUT.partial
    (`processes`: how many ran it; `res.devices` are those of all of them; `robot`: the study's,
    default T3KR())."""
    results = {
        "config": dict(
            n=cfg.n,
            seed=cfg.seed,
            controllers=list(cfg.controllers),
            gains=cfg.gains,
            gains_files=list(cfg.gains_files),
            ranges={k: list(v) for k, v in cfg.ranges.items()},
            saturate=cfg.saturate,
            n_steps=cfg.n_steps,
            chunk=res.chunk,
            devices=res.devices,
            processes=processes,
            jax=jax_version,
            platform=platform,
            tau_max_Nm=float((robot or T3KR()).tau_max),
            hw=cfg.hw,
            **(dict(hw_fixed=hw_fixed()) if cfg.hw else {}),
            **({"scenario_file": cfg.scenario_file} if cfg.scenario_file else {}),
            plant=cfg.plant,
            **({"masses": cfg.masses} if cfg.plant == "mujoco" else {}),
        ),
        "summary": res.summary,
        "timing": res.timing,
        "rank_correlation_rmse_tc": rank_correlations(sc, res.runs),
        "provenance": cli.provenance(cli.config_to_json(cfg)),
    }
    out.write_json("results.json", results)
    cols = {"run": np.arange(cfg.n), **scenario_columns(sc)}
    for c in cfg.controllers:
        cols.update(metric_columns(c, res.runs[c]))
    with out.open("samples.csv", newline="") as f:
        w = csv.writer(f)
        w.writerow(cols)
        for i in range(cfg.n):
            w.writerow(
                [f"{float(v[i]):.10g}" if np.issubdtype(v.dtype, np.floating) else int(v[i]) for v in cols.values()]
            )
    if cfg.plots:
        from ..studies.plots import mc_figures

        mc_figures(sc, res.runs, out.path_of)
