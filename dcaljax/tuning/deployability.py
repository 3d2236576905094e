"""Whether tuned gains are deployable: a tuning problem's held-out proof.

v = check(problem, start, best)      held-out hardware Monte Carlo and margins of the tuned
                                     gains, the start and Table 2 with K x 0.1
verdict(v)                           the targets met, {target: bool}
"""

from __future__ import annotations

import logging
import time

import numpy as np

from ..sim.scenarios import scenario
from .margins import margins
from .validation import held_out, k01, summarize


_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`


def _sets(name, start, best) -> dict:
    """The gain sets validated: tuned, start, Table 2 with K x 0.1 (the start left out when it is that)."""
    ref = k01(name)
    same = set(start) == set(ref) and all(np.allclose(start[k], ref[k]) for k in ref)
    return {"tuned": best, **({} if same else {"start": start}), "table2_k01": ref}


def check(problem, start: dict, best: dict, log=_LOG.info, should_stop=lambda: False) -> dict | None:
    """The held-out proof of a tuning problem (`problem.Problem` with a `validation`): its hardware
    Monte Carlo draws (a stream the training never sees; the problem's horizon) and the margins
    (`margins.margins`, about its nominal scenarios) of each gain set (`_sets`); {"n", "seed",
    "sets": {label: summary}, "margins": {label: margins}, "runs": {label: per-draw lists},
    "nominal_delay": [the nominal scenarios' delays, samples], "elapsed_s"} and, when the
    validation names a MuJoCo mass model, "mujoco": the same draws on the MuJoCo robot
    (`_on_mujoco`). None when should_stop() turns true."""
    v, rb, name = problem.validation, problem.robot, problem.controller
    t0 = time.perf_counter()
    delays = sorted({int(np.asarray((scenario(x) if isinstance(x, str) else x).delay_steps)) for x in v.nominal})
    out = {"n": v.n, "seed": problem.seed, "sets": {}, "margins": {}, "runs": {}, "nominal_delay": delays}
    for lab, g in _sets(name, start, best).items():
        sch = problem.space.schedule if lab == "tuned" else None
        prog = lambda d, n, lab=lab: log(f"validation {lab}: {d}/{n} draws, {time.perf_counter() - t0:.0f} s")
        runs = held_out(rb, name, g, v.scenarios, v.key, n_steps=problem.n_steps, schedule=sch, progress=prog)
        out["sets"][lab] = summarize(runs, float(rb.tau_max))
        out["runs"][lab] = {k: np.asarray(x, float).tolist() for k, x in runs.items()}
        if should_stop():
            return None
        out["margins"][lab] = margins(
            rb,
            name,
            g,
            schedule=sch,
            n_steps=problem.n_steps,
            scenarios=v.nominal,
            log=lambda s, lab=lab: log(f"{lab} {s}"),
        )
        if should_stop():
            return None
    if v.mujoco is not None:
        out["mujoco"] = _on_mujoco(problem, start, best, log, should_stop)
        if out["mujoco"] is None:
            return None
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def _on_mujoco(problem, start, best, log, should_stop) -> dict | None:
    """The validation's draws on the MuJoCo robot (`Validation.mujoco`), every gain set:
    {"masses", "sets": {label: summary}, "runs": {label: per-draw lists}}; None when stopped."""
    v, rb, name = problem.validation, problem.robot, problem.controller
    out, t0 = {"masses": v.mujoco, "sets": {}, "runs": {}}, time.perf_counter()
    for lab, g in _sets(name, start, best).items():
        sch = problem.space.schedule if lab == "tuned" else None
        prog = lambda d, n, lab=lab: log(f"MuJoCo validation {lab}: {d}/{n} draws, {time.perf_counter() - t0:.0f} s")
        runs = held_out(
            rb, name, g, v.scenarios, v.key, n_steps=problem.n_steps, schedule=sch, progress=prog, mujoco=v.mujoco
        )
        out["sets"][lab] = summarize(runs, float(rb.tau_max))
        out["runs"][lab] = {k: np.asarray(x, float).tolist() for k, x in runs.items()}
        if should_stop():
            return None
    return out


TARGETS = "0 diverged, >= 99.5 % within the torque limit, mean <= 0.6 x Table 2 K x 0.1, p95 <= 1.5 x mean"


def verdict(v: dict) -> dict:
    """The deployability targets checked on a validation: {target: bool}."""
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
