"""The tuner's robust default in one place: what a run trains on, and the held-out proof.

    scs, names = training(cfg)                 the plant's training family (tune/plant.py)
    v = validation(cfg, law, start, best)      held-out hardware Monte Carlo and margins of the
                                               tuned gains, the start and Table 2 with K x 0.1

`cfg` is a `tune.config.Config` (fields scenarios, scenario_file, draws, seed, validate, n_steps,
schedule); with a scenario file, its scenario and robot replace S1-hw, S2-hw and T3KR() throughout;
nothing here writes a file.
"""

from __future__ import annotations

import logging
import os
import time

import numpy as np

import dcaljax as dj

from . import margins, plant, validate

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`

RISK_HW = "cvar:0.25"  # the default risk on the hardware plant (docs/RESULTS.md section 5)


def file_label(cfg) -> str | None:
    """The name of the scenario of cfg's scenario file in reports (None without one)."""
    f = getattr(cfg, "scenario_file", None)
    return None if f is None else os.path.basename(f)


def file_scenario(cfg):
    """The Scenario of cfg's scenario file (ValueError naming the file if it cannot be read)."""
    return dj.load_scenario(cfg.scenario_file)


def robot(cfg):
    """The robot of a run: that of its scenario file, else T3KR()."""
    f = getattr(cfg, "scenario_file", None)
    return dj.T3KR() if f is None else dj.load_robot(f)


def training(cfg) -> tuple[list, tuple]:
    """(scenarios, names): cfg.scenarios by name, plus cfg.draws hardware training draws; with a
    scenario file, its scenario plus cfg.draws hardware draws around it (`plant.training_around`);
    with cfg.corners, the training corner (`plant.corner`) of each named or file scenario last."""
    corners = getattr(cfg, "corners", False)
    if getattr(cfg, "scenario_file", None) is not None:
        sc, label = file_scenario(cfg), file_label(cfg)
        scs, names = plant.training_around(sc, cfg.seed, cfg.draws, label)
        return (scs + [plant.corner(sc)], names + (f"{label}-corner",)) if corners else (scs, names)
    names = list(cfg.scenarios)
    scs = [dj.scenario(s) for s in names] if getattr(cfg, "draws", 0) or corners else names
    if getattr(cfg, "draws", 0):
        drawn, dnames = plant.training_set("hw", cfg.seed, cfg.draws)
        scs, names = scs + drawn[2:], names + list(dnames[2:])
    if corners:
        scs, names = (
            scs + [plant.corner(dj.scenario(s)) for s in cfg.scenarios],
            names + [f"{s}-corner" for s in cfg.scenarios],
        )
    return scs, tuple(names)


def _sets(name, start, best) -> dict:
    """The gain sets validated: tuned, start, Table 2 with K x 0.1 (the start left out when it is that)."""
    k01 = validate.k01(name)
    same = set(start) == set(k01) and all(np.allclose(start[k], k01[k]) for k in k01)
    return {"tuned": best, **({} if same else {"start": start}), "table2_k01": k01}


def validation(cfg, name, start, best, log=_LOG.info, should_stop=lambda: False) -> dict | None:
    """Held-out hardware Monte Carlo (cfg.validate draws of `plant.validation_draws`, or of
    `plant.validation_around` the scenario file's plant, on its robot: a stream the training
    never sees; the full task unless cfg.n_steps) and the margins (`margins.margins`, about the
    nominal S1-hw and S2-hw or the file's scenario) of each gain set; {"n", "sets": {label:
    summary}, "margins": {label: margins}, "runs": {label: per-draw arrays as lists},
    "nominal_delay": [the nominal scenarios' delays, samples], "elapsed_s"}. None when
    should_stop() turns true."""
    rb = robot(cfg)
    t0 = time.perf_counter()
    if getattr(cfg, "scenario_file", None) is not None:  # around the file's plant
        scs, key = plant.validation_around(file_scenario(cfg), cfg.seed, cfg.validate)
        nominal = (file_scenario(cfg),)
    else:
        scs, key = plant.validation_draws(cfg.seed, cfg.validate)
        nominal = ("S1-hw", "S2-hw")
    schedule = "carry" if cfg.schedule else None
    delays = {int(np.asarray(s.delay_steps)) for s in (dj.scenario(x) if isinstance(x, str) else x for x in nominal)}
    out = {"n": cfg.validate, "seed": cfg.seed, "sets": {}, "margins": {}, "runs": {}, "nominal_delay": sorted(delays)}
    for lab, g in _sets(name, start, best).items():
        sch = schedule if lab == "tuned" else None
        prog = lambda d, n, lab=lab: log(f"validation {lab}: {d}/{n} draws, {time.perf_counter() - t0:.0f} s")
        runs = validate.held_out(rb, name, g, scs, key, n_steps=cfg.n_steps, schedule=sch, progress=prog)
        out["sets"][lab] = validate.summarize(runs, float(rb.tau_max))
        out["runs"][lab] = {k: np.asarray(v, float).tolist() for k, v in runs.items()}
        if should_stop():
            return None
        out["margins"][lab] = margins.margins(
            rb, name, g, schedule=sch, n_steps=cfg.n_steps, scenarios=nominal, log=lambda s, lab=lab: log(f"{lab} {s}")
        )
        if should_stop():
            return None
    out["elapsed_s"] = time.perf_counter() - t0
    return out


TARGETS = "0 diverged, >= 99.5 % within the torque limit, mean <= 0.6 x Table 2 K x 0.1, p95 <= 1.5 x mean"


def verdict(v: dict) -> dict:
    """The issue's targets checked on a validation: {target: bool}."""
    t, ref = v["sets"]["tuned"], v["sets"]["table2_k01"]
    m = v["margins"]["tuned"]
    ok = lambda x: x is not None
    return {
        "0 diverged": t["n_diverged"] == 0,
        ">= 99.5 % within the limit": t["within_limit"] >= 0.995,
        "mean <= 0.6 x K x 0.1": ok(t["rmse_tc_mean"])
        and ok(ref["rmse_tc_mean"])
        and t["rmse_tc_mean"] <= 0.6 * ref["rmse_tc_mean"],
        "p95 <= 1.5 x mean": ok(t["p95_over_mean"]) and t["p95_over_mean"] <= 1.5,
        "delay >= 3 samples": ok(m["delay"]) and m["delay"] >= 3,
        "stiffness x 0.6": ok(m["stiffness"]) and m["stiffness"] <= 0.6,
        "feedback x 0.5 and x 2": ok(m["alpha_lo"]) and m["alpha_lo"] <= 0.5 and m["alpha_hi"] >= 2,
    }
