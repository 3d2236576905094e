"""Calibrate the model parameters the paper does not print against its Table 3.

    python -m tune.calibrate [--out DIR] [--overwrite] [--n-steps N] [--popsize P] [--generations G]
                             [--starts S] [--grad-steps N] [--seeds N] [--top N]
    python -m tune.calibrate --resume DIR

Fits the model, not the gains: every gain is Table 2's (the smooth-sign width eps, which the
paper does not print, is a model parameter here); the objective is dcaljax/studies/calibration.py's.

Stages: (1) screen every discrete reading (I_act side, adaptation-law units, I_arm error
sign, torque-limit reading) at the default continuous point; (2) CMA-ES (dcaljax/tuning/methods/cmaes.py
in [0, 1]^6) over the continuous parameters from the best readings (several starts, a
shortened horizon, one training noise seed); (3) gradient steps (dcaljax/tuning/methods/gd.py, forward
mode) from the best point where the loss is smooth; (4) the final candidates on the full task
on held-out noise seeds, and the frozen-time Routh-Hurwitz bound on K at the fit. Stages 2 and 3
run in dcaljax/tuning/loop.py. The run works in DIR.partial (dcaljax.cli: a manifest of its files;
--overwrite replaces only a folder of this program): bounds.json before fitting, then
screen.json, cma.json, final.json and result.json (docs/RESULTS.md section 8), with the loop
checkpoints cma-K.checkpoint.json and grad.checkpoint.json; Ctrl-C or SIGTERM stops at the next
generation or candidate, and --resume DIR continues to the same numbers.
"""

from __future__ import annotations

import logging
import dataclasses
import math
import os
import sys
import time

import jax
import numpy as np

import dcaljax as dj

from dcaljax import cli

from dcaljax.model.trajectory import default_horizon

from dcaljax.studies import calibration as C
from . import checkpoint
from dcaljax.tuning import loop
from dcaljax.tuning.methods import get
from dcaljax.tuning.methods.cmaes import require_cma

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`

NAME = "tune.calibrate"
PROG = "python -m tune.calibrate"
CONFIG = "config.json"
RUN_OPTIONS = ("out", "n_steps", "popsize", "generations", "starts", "grad_steps", "seeds", "top")


@dataclasses.dataclass(frozen=True)
class Config:
    """Horizon `n_steps` of stages 1-3; CMA-ES `popsize` x `generations` from `starts`
    readings; `grad_steps` gradient steps; `top` CMA-ES results and the refined point evaluated
    on the full task on `seeds` held-out noise seeds."""

    n_steps: int = 2500
    popsize: int = 8
    generations: int = 15
    starts: int = 3
    grad_steps: int = 4
    seeds: int = 3
    top: int = 3

    def check(self):
        for k in ("n_steps", "popsize", "generations", "starts", "seeds", "top"):
            v = getattr(self, k)
            if not isinstance(v, int) or isinstance(v, bool) or v < 1:
                raise ValueError(f"--{k.replace('_', '-')} must be >= 1, got {v!r}")
        if not isinstance(self.grad_steps, int) or isinstance(self.grad_steps, bool) or self.grad_steps < 0:
            raise ValueError(f"--grad-steps must be >= 0, got {self.grad_steps!r}")
        if self.popsize < 4:
            raise ValueError(f"--popsize must be >= 4 for CMA-ES, got {self.popsize}")
        if self.n_steps > default_horizon():
            raise ValueError(f"--n-steps must be at most {default_horizon()} (the full task), got {self.n_steps}")


def _never():
    return False


def _screen(cfg, out, train, log, should_stop=_never):
    """Stage 1 (or its file): every reading at the default point, lowest loss first."""
    p = os.path.join(out.partial, "screen.json")
    if os.path.exists(p):
        return cli.read_json(p, "delete it and resume again")
    u_def = C.unit(C.DEFAULT)
    log(f"1. screen: {len(C.readings())} readings at the default parameters, {cfg.n_steps} steps")
    screen, t0 = [], time.time()
    for units in C.UNITS:
        rds = [r for r in C.readings() if r.units == units]
        tab = C.table3(np.tile(u_def, (len(rds), 1)), rds, train, cfg.n_steps, should_stop=should_stop)
        loss, ri, full = C.score(tab, rds[0])
        for k, rd in enumerate(rds):
            screen.append(
                {
                    "reading": rd._asdict(),
                    "loss": float(loss[k]),
                    "rise": list(C.RISE)[ri[k]],
                    "table": full[k].tolist(),
                }
            )
            log(
                f"   {rd.i_act:5s} I_arm {rd.i_arm} {rd.limit:9s} {rd.units:10s} loss {loss[k]:.4f} "
                f"(RISE {list(C.RISE)[ri[k]]})  {time.time() - t0:5.0f} s"
            )
    out.write_json("screen.json", screen, indent=2)
    return screen


def _cma(cfg, out, k, rd, train, log, should_stop):
    """Stage 2, start k from reading rd: the run's dict, or None when stopped (checkpointed)."""
    name = f"cma-{k}.checkpoint.json"
    obj = C.Table3Loss(rd, train, cfg.n_steps, cfg.popsize, should_stop=should_stop)
    m = get("cmaes")
    opts = {**m.defaults, "sigma0": 0.25, "popsize": cfg.popsize, "seed": k, "bounds": [0, 1]}
    ck = os.path.join(out.partial, name)
    if os.path.exists(ck):
        saved = cli.read_json(ck, "delete it and resume again")
        state, obj.records, obj.start = saved["loop"], saved["records"], saved["start"]
        log(f"2. CMA-ES start {k + 1}/{cfg.starts}: {rd}, resumed at generation {state['step']}")
    else:
        log(f"2. CMA-ES start {k + 1}/{cfg.starts}: {rd}")
        state = loop.start("cmaes", m, obj, np.clip(C.unit(C.DEFAULT), 0.02, 0.98), opts, log=log)
    save = lambda s: out.write_json(name, {"loop": s, "records": obj.records, "start": obj.start})
    state = loop.run(m, obj, state, cfg.generations, opts=opts, save=save, log=log, tag="    ", should_stop=should_stop)
    if state["step"] < cfg.generations and state["stopped"] is None:
        return None
    return {
        "reading": rd._asdict(),
        "u": state["best_u"],
        "loss": state["best_loss"],
        "rise": obj.rise_of(state["best_u"]),
        "history": obj.records,
    }


def _grad(cfg, out, best, train, log, should_stop):
    """Stage 3: gradient steps from the best CMA-ES point; (u, history) or None when stopped."""
    rd = C.Reading(**best["reading"])
    obj, m, name = C.SmoothLoss(rd, best["rise"], train, cfg.n_steps), get("gd"), "grad.checkpoint.json"
    opts = m.defaults
    ck = os.path.join(out.partial, name)
    if os.path.exists(ck):
        state = cli.read_json(ck, "delete it and resume again")
    else:
        log(f"3. gradient refinement from the best CMA-ES point (loss {best['loss']:.4f})")
        state = loop.start("gd", m, obj, np.asarray(best["u"]), opts, log=log)
    state = loop.run(
        m,
        obj,
        state,
        cfg.grad_steps,
        opts=opts,
        save=lambda s: out.write_json(name, s),
        log=log,
        tag="    grad ",
        should_stop=should_stop,
    )
    if state["step"] < cfg.grad_steps and state["stopped"] is None:
        return None
    hist = [{k: r[k] for k in ("step", "loss", "accepted", "info")} for r in state["history"][1:]]
    return np.asarray(state["best_u"]), hist


def _final(cfg, out, cands, held, log, should_stop):
    """Stage 4: each candidate on the full task on the held-out keys (final.json, one by one)."""
    p = os.path.join(out.partial, "final.json")
    final = cli.read_json(p, "delete it and resume again") if os.path.exists(p) else []
    log(f"4. {len(cands)} candidates on the full task, {cfg.seeds} held-out noise seeds")
    bar = cli.Progress("calibrate: final", len(cands), "candidates", done=len(final))
    for rd_c, u_c, rise_c in cands[len(final) :]:
        if should_stop():
            return None
        tab = C.table3(u_c[None], rd_c, held, default_horizon(), rise=(rise_c,), should_stop=should_stop)
        loss, _, full = C.score(tab, rd_c, rise=(rise_c,))
        vals = {k: float(v) for k, v in C.params(np.asarray(u_c)).items()}
        tc_ratio = np.abs(np.log(full[0][..., 0] / C.paper_table()[..., 0]))
        final.append(
            {
                "reading": rd_c._asdict(),
                "rise": rise_c,
                "params": vals,
                "u": u_c.tolist(),
                "loss_full": float(loss[0]),
                "table": full[0].tolist(),
                "ordering": C.ordering(full[0]).tolist(),
                "within_2x_tc": bool(np.all(tc_ratio <= math.log(2))),
            }
        )
        log(f"   {rd_c.units:10s} RISE {rise_c:2s} loss {loss[0]:.4f}  ordering {C.ordering(full[0]).tolist()}")
        out.write_json("final.json", final, indent=2)
        bar.update(len(final))
    return sorted(final, key=lambda r: r["loss_full"])


def _bounds(out):
    """bounds.json: the parameters, their defaults and the readings, before any fitting."""
    out.write_json(
        "bounds.json",
        {
            "params": [dataclasses.asdict(p) for p in C.PARAMS],
            "default": C.DEFAULT,
            "readings": {
                "i_act": C.I_ACT_SIDE,
                "i_arm": C.I_ARM_SIGN,
                "limit": C.TORQUE_LIMIT,
                "units": C.UNITS,
                "rise": C.RISE,
            },
            "paper": C.PAPER,
            "diverged_ratio": C.DIVERGED_RATIO,
        },
        indent=2,
    )


def _stages(cfg, out, train, held, log, should_stop):
    """Stages 1-4, each continued from its files: (final candidates, gradient result), or None
    when stopped between two steps (C.Stopped: inside a step, between two of its batches)."""
    screen = _screen(cfg, out, train, log, should_stop)
    order = sorted(range(len(screen)), key=lambda i: screen[i]["loss"])
    chosen = [C.Reading(**screen[i]["reading"]) for i in order[: cfg.starts]]
    p = os.path.join(out.partial, "cma.json")
    runs = cli.read_json(p, "delete it and resume again") if os.path.exists(p) else []
    for k, rd in enumerate(chosen[len(runs) :], start=len(runs)):
        r = _cma(cfg, out, k, rd, train, log, should_stop)
        if r is None:
            return None
        runs.append(r)
        out.write_json("cma.json", runs, indent=2)
    runs = sorted(runs, key=lambda r: r["loss"])
    best = runs[0]
    g = _grad(cfg, out, best, train, log, should_stop)
    if g is None:
        return None
    cands = [(C.Reading(**best["reading"]), g[0], best["rise"])]
    cands += [(C.Reading(**r["reading"]), np.asarray(r["u"]), r["rise"]) for r in runs[: cfg.top]]
    final = _final(cfg, out, cands, held, log, should_stop)
    return None if final is None else (final, g)


def _floors(robot, rd, held, should_stop):
    """C.iarm_floor of every law (full-task runs, one compilation each), or None when stopped."""
    floors = {}
    for law in C.LAWS:
        if should_stop():
            return None
        floors[law] = C.iarm_floor(robot, rd, law, held[0])
    return floors


def calibrate(cfg: Config, out: cli.OutputFolder, log=_LOG.info, should_stop=_never) -> dict | None:
    """The four stages in out.partial (each continued from its files); the result, or None
    when should_stop() turned true (everything finished so far saved: a screen, a CMA-ES
    generation, a gradient step, a final candidate). should_stop() is polled between the
    batches of every table (a compilation and a run each), so a stop comes within one."""
    t_start = time.time()
    train = jax.random.split(jax.random.key(C.TRAIN_SEED), 1)
    held = jax.random.split(jax.random.key(C.EVAL_SEED0), cfg.seeds)
    _bounds(out)
    try:
        done = _stages(cfg, out, train, held, log, should_stop)
    except C.Stopped:
        return None
    if done is None:
        return None
    (final, g), fit = done, done[0][0]
    rd = C.Reading(**fit["reading"])
    robot, _, _ = C.model(fit["params"], rd)
    floors = None if should_stop() else _floors(robot, rd, held, should_stop)
    if floors is None:
        return None
    return {
        "best": fit,
        "candidates": final,
        "grad": g[1],
        "routh_dcal": C.routh(robot, rd),
        "iarm_floor_mm": floors,
        "routh_dcal_default": C.routh(dj.T3KR(), C.Reading("joint", "+10 %", "unclipped", "kg")),
        "config": {
            **dataclasses.asdict(cfg),
            "held_out_seeds": cfg.seeds,
            "train_seed": C.TRAIN_SEED,
            "eval_seed0": C.EVAL_SEED0,
        },
        "paper": C.PAPER,
        "seconds": time.time() - t_start,
    }


def _parser():
    p = cli.Parser(prog=PROG, description=__doc__.split("\n\n")[0])
    D = Config()
    cli.output_options(p, NAME, "out/calibrate", resume="continue the run of DIR")
    p.add_argument(
        "--n-steps",
        type=cli.positive_int,
        default=None,
        help=f"horizon of stages 1-3 (samples of 0.4 ms; default {D.n_steps})",
    )
    p.add_argument(
        "--popsize",
        type=cli.positive_int,
        default=None,
        help=f"CMA-ES population (default {D.popsize}: the screen's batch, one compile)",
    )
    p.add_argument("--generations", type=cli.positive_int, default=None, help=f"default {D.generations}")
    p.add_argument(
        "--starts",
        type=cli.positive_int,
        default=None,
        help=f"CMA-ES starts (the best readings of the screen; default {D.starts})",
    )
    p.add_argument("--grad-steps", type=cli.non_negative_int, default=None, help=f"default {D.grad_steps}")
    p.add_argument(
        "--seeds",
        type=cli.positive_int,
        default=None,
        help=f"held-out noise seeds of the final evaluation (default {D.seeds})",
    )
    p.add_argument(
        "--top",
        type=cli.positive_int,
        default=None,
        help=f"CMA-ES results evaluated on the full task (default {D.top})",
    )
    return p


def _setup(a):
    """(Config, OutputFolder, target) of the arguments, every check done before any JAX work
    (Config None and a message for target: a finished run, nothing to resume)."""
    if a.resume is not None:
        given = [k for k in RUN_OPTIONS if getattr(a, k) is not None] + (["overwrite"] if a.overwrite else [])
        out, folder = checkpoint.resume_folder(a.resume, NAME, given)
        if folder == out.path:
            return None, out, f"{a.resume} is already finished; nothing to do"
        src = os.path.join(folder, CONFIG)
        remedy = f"the run cannot be resumed; delete {folder} and start again"
        cfg = cli.config_from_json(Config, cli.read_json(src, remedy, "run configuration"), src)
        checkpoint.check_finite(folder, sorted(os.listdir(folder)), remedy)
        return cfg, checkpoint.over_interrupted(out, a.resume, NAME), a.resume
    kw = {k: getattr(a, k) for k in RUN_OPTIONS if k != "out" and getattr(a, k) is not None}
    cfg = Config(**kw)
    cfg.check()
    target = a.out or os.path.join("out", "calibrate")
    return cfg, cli.OutputFolder(target, NAME, overwrite=a.overwrite, resumable=True), target


def _main(argv) -> int:
    a = _parser().parse_args(argv)
    cfg, out, target = _setup(a)
    if cfg is None:  # a finished run: nothing resumed, nothing changed
        print(target)
        return 0
    require_cma()  # the optional cma package: refused now, not after the screen
    cli.use_float64()  # the program's choice: float64
    cli.compile_cache()
    log = lambda m: print(m, flush=True)
    with cli.Stop(NAME) as stop:
        out.begin()
        out.write_json(CONFIG, cli.config_to_json(cfg))
        log(
            f"calibrating {len(C.PARAMS)} parameters x {len(C.readings())} readings against Table 3 "
            f"(jax {jax.__version__}); working in {out.partial}"
        )
        r = calibrate(cfg, out, log=log, should_stop=lambda: stop.requested)
        if r is None:
            stop.check(f"saved in {out.partial}; continue with: {PROG} --resume {target}")
        r["provenance"] = cli.provenance(cli.config_to_json(cfg))
        out.write_json("result.json", r, indent=2)
        out.commit()
    b = r["best"]
    print(
        f"\nbest fit: loss {b['loss_full']:.4f} ({b['reading']}, RISE {b['rise']}), "
        + ", ".join(f"{k} = {v:.4g}" for k, v in b["params"].items())
    )
    print(
        f"ordering RDCAL-AG < RISE < DCAL [S1 tc, S1 j], [S2 tc, S2 j]: {b['ordering']}; "
        f"RMSE_Tc within 2x of the paper: {b['within_2x_tc']}; {r['seconds']:.0f} s"
    )
    print(f"wrote {os.path.join(target, 'result.json')}")
    return 0


def main(argv=None) -> int:
    return cli.run_main(NAME, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
