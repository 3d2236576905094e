"""A tuning run in its output folder: the objective of a law, the loop that tunes it
(checkpointed), its held-out evaluation and files, every law of the configuration in turn."""

from __future__ import annotations

import logging
import os
import threading

import numpy as np

from dcaljax import cli
from dcaljax.tuning import loop
from dcaljax.tuning.methods import get
from dcaljax.tuning.parameterization import from_params, to_floats, to_params

from . import evaluate, figures, report
from .checkpoint import CHECKPOINT, RESULTS, law_dir, write_history
from .config import Config, method_options
from .setup import problem

_LOG = logging.getLogger(__name__)  # progress lines; the programs pass their own `log`


def _never():
    return False


def _start(cfg, name, space, obj, out, tag, log):
    """The loop state at step 0 of law `name`, checkpointed."""
    state = loop.start(
        cfg.method,
        get(cfg.method),
        obj,
        to_params(space, space.base_gains()),
        method_options(cfg),
        rescue_seed=cfg.seed,
        log=log,
    )
    state["controller"] = name
    log(
        f"{tag}{cfg.method} on {space.size} log-gains: step 0 loss {state['history'][0]['loss']:.5g} "
        f"({state['compile_s']:.1f} s with compilation)"
    )
    out.write_json(law_dir(cfg, name) + CHECKPOINT, state)
    return state


def tune_law(
    cfg: Config, pb, out: cli.OutputFolder, state=None, log=_LOG.info, halt_after=None, should_stop=_never
) -> dict | None:
    """Tune the law of Problem pb into `out` (continuing checkpoint `state` if given); returns the
    results of its held-out evaluation, or None when halted or stopped before the end."""
    name, space = pb.controller, pb.space
    sub = law_dir(cfg, name)
    obj = pb.objective()
    tag = f"[{name}] " if len(cfg.controllers) > 1 else ""
    if state is not None:
        log(f"{tag}resuming {cfg.method} at step {state['step']}")
    else:
        state = _start(cfg, name, space, obj, out, tag, log)

    def save(s):
        out.write_json(sub + CHECKPOINT, s)
        with out.open(sub + "history.csv", newline="") as f:
            write_history(f, s["history"])

    # compiles on the core the loop leaves idle (a run halted as if killed never evaluates)
    pre = threading.Thread(target=evaluate.prepare, args=(pb, obj, cfg.plots))
    if halt_after is None:
        pre.start()
    try:
        state = loop.run(
            get(cfg.method),
            obj,
            state,
            cfg.steps,
            opts=method_options(cfg),
            save=save,
            every=cfg.checkpoint_every,
            log=log,
            tag=tag,
            halt_after=halt_after,
            time_limit=cfg.time_limit,
            should_stop=should_stop,
        )
    finally:
        if pre.is_alive():
            pre.join()
    if state["step"] < cfg.steps and state["stopped"] is None:
        return None  # halted or interrupted: the checkpoint holds the last saved step
    if should_stop():
        return None  # interrupted before the evaluation: the checkpoint holds the last step
    if state["stopped"]:
        log(f"{tag}stopped early: {state['stopped']}")
    return _finish(cfg, pb, obj, state, out, log, should_stop)


def _finish(cfg, pb, obj, state, out, log, should_stop):
    """Evaluate the law's best point and write its files; the results (None: stopped)."""
    name, space = pb.controller, pb.space
    best = to_floats(from_params(space, np.asarray(state["best_u"])))
    start = to_floats(from_params(space, np.asarray(state["init_u"])))
    res = evaluate.finish(cfg, pb, obj, start, best, state, log=log, should_stop=should_stop)
    if res is None:
        return None
    files = lambda f: out.path_of(law_dir(cfg, name) + f)
    trained = evaluate.train_text(cfg, pb)
    if cfg.plots:
        ev, keys, before = evaluate.noise_seeds(pb, obj)
        figures.draw(cfg, pb, state, before, best, ev, keys, files, res["tau_max"], trained)
        if res.get("validation"):
            figures.validation(res["validation"], files("validation.png"), res["tau_max"])
    res["provenance"] = cli.provenance(cli.config_to_json(cfg))
    report.write_law(cfg, res, files, trained, schedule=space.schedule)
    for line in report.result_lines(res):
        log(line)
    return res


def tune_all(
    cfg: Config, file, out: cli.OutputFolder, states: dict, log=_LOG.info, halt_after=None, should_stop=_never
) -> bool:
    """Run (or continue) every law of cfg (file: its scenario file, `setup.read_file`) in
    out.partial from checkpoint `states` ({law: state or None}); True when all are finished,
    False when halted or stopped."""
    results = {}
    for name in cfg.controllers:
        done, st = os.path.join(out.partial, law_dir(cfg, name), RESULTS), states.get(name)
        if os.path.exists(done):
            if st is not None and (st["step"] >= cfg.steps or st["stopped"] is not None):
                results[name] = cli.read_json(done, "delete it and resume again")
                continue  # evaluated, and its loop would not step further
            out.forget(law_dir(cfg, name) + RESULTS)
        if should_stop():
            return False
        r = tune_law(
            cfg, problem(cfg, name, file), out, state=st, log=log, halt_after=halt_after, should_stop=should_stop
        )
        if r is None:
            return False
        results[name] = r
    if len(cfg.controllers) > 1:
        report.write_comparison(cfg, results, out.path_of)
    return True
