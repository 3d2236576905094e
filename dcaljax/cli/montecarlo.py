"""`python -m dcaljax.cli.montecarlo`: a Monte Carlo robustness study written to a folder.

    python -m dcaljax.cli.montecarlo --n 1000 --controllers dcal,arise,rdcal_ag --seed 0 --out out/mc
    python -m dcaljax.cli.montecarlo --resume out/mc      # continue an interrupted study
    python -m dcaljax.cli.montecarlo ... --coordinator HOST:PORT --num-processes N --process-id I   # one of N processes

Writes OUT/results.json (config, summary, timing, rank correlations), OUT/samples.csv (one
row per run: its sampled conditions and every law's metrics) and three figures. The study
runs in OUT.partial, which keeps each finished chunk (OUT.partial/resume/); Ctrl-C or SIGTERM
stops after the current chunk, and `--resume OUT` runs only the missing chunks and ends with
the same files as an uninterrupted study (timing aside).

The runs are spread over one host device per core (`--devices N`: N per process); run i always
uses the noise key fold_in(key, i), so the numbers do not depend on the device count (to float
reassociation across batch shapes), but a resumed study must use as many devices as it started
with. Several processes (on one machine or several: docs/DISTRIBUTED.md) form one run on JAX's
distributed runtime: `--coordinator/--num-processes/--process-id`, or `--distributed` where JAX
detects the cluster (SLURM, Open MPI). Every process is given the same options (their digest,
`study_digest`, is compared at the rendezvous: all refuse otherwise) and runs its
share of every chunk; process 0 alone writes OUT (a resumed one must see OUT: a shared disk).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import sys
from typing import Optional

from .. import cli  # the rest (numpy, JAX, the library) inside the functions: after run_main's signal handler

PROG = "python -m dcaljax.cli.montecarlo"
NAME = "montecarlo"
DEFAULTS = dict(n=100, controllers="dcal,arise,rdcal_ag", seed=0, out=os.path.join("out", "montecarlo"), chunk=128)
STATE = "resume"  # OUT.partial/resume/: config.json and one .npz per finished chunk (montecarlo_files.STATE)
MUJOCO_CHUNK = 128  # --plant mujoco's default chunk: the runs one MuJoCo batch steps together (mujoco.loop.BATCH)
RUNTIME = ("resume", "devices", "distributed", "coordinator", "num_processes", "process_id")  # not study settings


@dataclasses.dataclass(frozen=True)
class Config:
    """One study: n runs per law of `controllers` with `gains` ({law: {gain: value}}, Table 2
    where no file was given), scenarios drawn from `ranges` ({name: (lo, hi)}) with `seed`,
    `chunk` runs per vmapped call on `devices` devices, task horizon `n_steps` (None: full);
    `hw`: the hardware plant of S1-hw, joint stiffness and delay drawn from `ranges` too;
    `scenario_file`: the runs drawn around that file's scenario on its robot (`draws_around`);
    `plant`: "dcaljax" (the library's plant) or "mujoco" (the MuJoCo robot of mass model `masses`,
    an engine nobody here wrote: `dcaljax.mujoco.loop`)."""

    n: int
    controllers: tuple[str, ...]
    gains: dict
    gains_files: tuple[str, ...]
    seed: int
    chunk: int
    n_steps: Optional[int]
    saturate: bool
    ranges: dict
    plots: bool
    devices: int
    hw: bool = False
    scenario_file: Optional[str] = None
    plant: str = "dcaljax"
    masses: str = "full"

    def check(self):
        from ..sim import controllers as ctl
        from ..studies.montecarlo import check_ranges

        for k in ("n", "chunk", "devices"):
            if getattr(self, k) <= 0:
                raise ValueError(f"{k} must be positive, got {getattr(self, k)}")
        if self.n_steps is not None and self.n_steps <= 0:
            raise ValueError(f"n_steps must be positive, got {self.n_steps}")
        if self.seed < 0:
            raise ValueError(f"seed must be non-negative, got {self.seed}")
        cli.names(",".join(self.controllers), ctl.NAMES, "controllers")
        if set(self.gains) != set(self.controllers):
            raise ValueError("gains must hold exactly the controllers' gains")
        for c in self.controllers:
            ctl.validate_gains(c, self.gains[c])
        check_ranges(hw=self.hw, **{k: tuple(v) for k, v in self.ranges.items()})
        if self.scenario_file is not None and self.hw:
            raise ValueError("--scenario-file brings its own plant; it cannot be combined with --hw")
        if self.plant not in cli.PLANTS or self.masses not in cli.MASSES:
            raise ValueError(f"plant must be one of {', '.join(cli.PLANTS)}, masses one of {', '.join(cli.MASSES)}")


def _parser():
    from ..studies import montecarlo

    p = cli.Parser(prog=PROG, description=montecarlo.__doc__.split("\n\n")[0])
    D = DEFAULTS
    p.add_argument("--n", type=cli.positive_int, default=None, help=f"number of runs (default {D['n']})")
    p.add_argument("--controllers", default=None, help=f"comma-separated laws (default {D['controllers']})")
    p.add_argument(
        "--gains",
        nargs="+",
        default=None,
        metavar="FILE",
        help='{"controller": ..., "gains": {...}} files, at most one per law',
    )
    p.add_argument("--seed", type=cli.non_negative_int, default=None, help=f"(default {D['seed']})")
    cli.output_options(p, PROG, D["out"], resume="continue the interrupted study of DIR with its own settings")
    p.add_argument(
        "--chunk",
        type=cli.positive_int,
        default=None,
        help=f"runs per vmapped call (memory bound; default {D['chunk']})",
    )
    p.add_argument("--n-steps", type=cli.positive_int, default=None, help="task horizon (default: the full task)")
    p.add_argument("--saturate", action="store_true", default=None, help="clip torques at the actuator limit")
    p.add_argument(
        "--devices",
        type=cli.positive_int,
        default=None,
        metavar="N",
        help="host devices of this process the runs are spread over (default: one per core; "
        "--resume uses the study's own)",
    )
    cli.distributed_args(p)
    p.add_argument("--no-plots", action="store_true", default=None)
    _range_args(p)
    p.add_argument(
        "--scenario-file",
        type=cli.non_empty,
        default=None,
        metavar="FILE",
        help="draw the runs around the scenario of FILE (python -m tune.identify, dcaljax.save_scenario), "
        "on its robot: its stiffness +-30 %%, delay +-1 sample, its encoder, damping and sensing; "
        "payloads, a_max, ... as usual (the range options above apply); not with --hw",
    )
    cli.plant_options(p)
    return p


def _range_args(p):
    """--NAME LO HI of every sampled condition, --hw and the hardware ranges."""
    from ..studies.montecarlo import HW_RANGES, RANGES

    for name, (lo, hi) in RANGES.items():
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=cli.finite_float,
            nargs=2,
            metavar=("LO", "HI"),
            default=None,
            help=f"range of {name} (default {lo:g} {hi:g})",
        )
    p.add_argument(
        "--hw",
        action="store_true",
        default=None,
        help="the hardware plant of S1-hw, joint stiffness and delay drawn per run (docs/MODEL.md)",
    )
    for name, (lo, hi) in HW_RANGES.items():
        p.add_argument(
            "--" + name.replace("_", "-"),
            type=cli.float_or_inf,
            nargs=2,
            metavar=("LO", "HI"),
            default=None,
            help=f"with --hw: range of {name} (default {lo:g} {hi:g}"
            + (" N m/rad; inf inf: rigid joints)" if name == "joint_stiffness" else ", integers)"),
        )


def _study_options(a):
    return [k for k, v in vars(a).items() if v not in (None, False) and k not in RUNTIME]


def _file_digest(path) -> str:
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError as e:
        return f"unreadable: {e.strerror}"  # refused later, with its own message


def study_digest(a, resumed=None) -> str:
    """A digest of the study a command line asks for, which every process of a multi-process run
    must share (compared at the rendezvous, before any work): the study options (defaults filled
    in; not the runtime ones, --out or --overwrite), with the contents of the gains and scenario
    files rather than their paths; for --resume, the `resumed` study configuration."""
    if resumed is not None:
        doc = {"resume": resumed}
    else:
        doc = {k: v for k, v in vars(a).items() if k not in (*RUNTIME, "out", "overwrite")}
        doc.update({k: DEFAULTS[k] for k in ("n", "controllers", "seed", "chunk") if doc.get(k) is None})
        doc["gains"] = sorted(map(_file_digest, a.gains or ()))
        doc["scenario_file"] = a.scenario_file and _file_digest(a.scenario_file)
    return hashlib.sha256(json.dumps(doc, sort_keys=True, default=str).encode()).hexdigest()[:16]


def config_from_args(a) -> Config:
    """The Config of a fresh study (devices filled in later); UsageError on bad input."""
    from ..sim import controllers as ctl
    from ..files.gains_file import gains_to_json
    from ..studies.montecarlo import HW_RANGES, RANGES, check_ranges

    names = cli.names(
        a.controllers if a.controllers is not None else DEFAULTS["controllers"],
        ctl.NAMES,
        "--controllers",
        "controller",
    )
    gains = _gains_files(a.gains or (), names)
    used = {c: gains_to_json(gains[c][1] if c in gains else ctl.paper_gains(c)) for c in names}
    ranges = {k: tuple(getattr(a, k)) for k in (*RANGES, *HW_RANGES) if getattr(a, k) is not None}
    plant, masses = cli.plant_of(a)
    if a.scenario_file is not None:
        hw_given = [k for k in ("hw", *HW_RANGES) if getattr(a, k) not in (None, False)]
        if hw_given:
            raise cli.UsageError(
                "--scenario-file brings its own plant (its stiffness +-30 %, delay +-1 sample); it "
                f"cannot be combined with {', '.join('--' + k.replace('_', '-') for k in hw_given)}"
            )
        _scenario_file(a.scenario_file)  # refused here, before any work, if unreadable
    try:
        full = check_ranges(hw=bool(a.hw), **ranges)
    except ValueError as e:
        raise cli.UsageError(str(e)) from None
    pick = lambda k: getattr(a, k) if getattr(a, k) is not None else DEFAULTS[k]
    cfg = Config(
        n=pick("n"),
        controllers=names,
        gains=used,
        gains_files=tuple(a.gains or ()),
        seed=pick("seed"),
        chunk=a.chunk if a.chunk is not None else MUJOCO_CHUNK if plant == "mujoco" else DEFAULTS["chunk"],
        n_steps=a.n_steps,
        saturate=bool(a.saturate),
        ranges={k: tuple(v) for k, v in full.items()},
        plots=not a.no_plots,
        devices=1,
        hw=bool(a.hw),
        scenario_file=a.scenario_file,
        plant=plant,
        masses=masses,
    )
    cfg.check()
    return cfg


def _gains_files(paths, names) -> dict:
    """{law: (path, gains)} of the --gains files, at most one per law of `names`; UsageError."""
    from ..files.gains_file import load_schedule

    gains = {}
    for path in paths:
        c, g, schedule = load_schedule(path)  # ValueError naming the file
        if schedule is not None:
            raise cli.UsageError(
                f"gains file {path} holds gains scheduled over the task's phases ({schedule!r}); a "
                "Monte Carlo study runs constant gains: give a file of constant gains, or run the "
                f"schedule on the paper's scenarios with python -m dcaljax.cli.paper --gains {path}"
            )
        if c not in names:
            raise cli.UsageError(f"gains file {path} is for {c!r}, which is not in --controllers {','.join(names)}")
        if c in gains:
            raise cli.UsageError(f"two gains files for {c!r}: {gains[c][0]} and {path}")
        gains[c] = (path, g)
    return gains


def _scenario_file(path):
    """(Scenario, robot) of a scenario file; UsageError naming it if it cannot be read."""
    from ..files.scenario_file import load_robot, load_scenario

    try:
        return load_scenario(path), load_robot(path)
    except ValueError as e:
        raise cli.UsageError(f"--scenario-file: {' '.join(str(e).split())}") from None


def draw(cfg, key):
    """(batched Scenario, robot or None) of a study: `sample_scenarios` from cfg.ranges, or with
    cfg.scenario_file `draws_around` its scenario (the current loop's bandwidth held, as the
    tuner's validation does) on its robot; a file without hardware fields: the usual draws."""
    from ..studies.montecarlo import sample_scenarios
    from ..studies.sampling import RANGES, draws_around
    from ..sim.scenarios import is_hardware

    if cfg.scenario_file is None:
        return sample_scenarios(key, cfg.n, saturate=cfg.saturate, hw=cfg.hw, **cfg.ranges), None
    sc0, robot = _scenario_file(cfg.scenario_file)
    if not is_hardware(sc0):
        return sample_scenarios(key, cfg.n, saturate=cfg.saturate, **cfg.ranges), robot
    ops = {k: v for k, v in cfg.ranges.items() if k in RANGES}
    return draws_around(sc0, key, cfg.n, bandwidth=False, saturate=cfg.saturate, **ops), robot


def _resume_devices(a, doc, dist):
    """(n, explicit, what) of `cli.use_devices` for --resume: --devices, else the study's own
    count (split over --num-processes), else one per core."""
    nd_run = doc.get("devices") if isinstance(doc, dict) else None
    if not isinstance(nd_run, int) or isinstance(nd_run, bool) or nd_run <= 0 or a.devices is not None:
        return a.devices, a.devices is not None, "--devices"
    what = f"--resume {a.resume}: the study ran on devices"
    if dist is None:
        return nd_run, True, what
    k = dist.get("num_processes")
    return (nd_run // k, True, f"{what} split over {k} processes") if k and nd_run % k == 0 else (None, False, what)


def _agree(flag: int):
    """flag of every process (one process: [flag]); a collective, so every process calls it."""
    import jax
    import numpy as np

    if jax.process_count() == 1:
        return np.array([flag])
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(np.int32(flag))).ravel()


def _setup(a, dist):
    """(OutputFolder, Config, devices, the folder's name) of a fresh or a resumed study, every
    input checked; the devices (and the distributed runtime) are started here, before any JAX
    computation: the checks before it are pure Python, those that compute come after it."""
    if a.resume is not None:
        given = _study_options(a)
        if given:
            opts = ", ".join("--" + k.replace("_", "-") for k in given)
            raise cli.UsageError(f"--resume takes every setting from the study's folder; do not pass {opts}")
        out = cli.OutputFolder(a.resume, PROG, resume=True, option="--resume")
        if not os.path.isdir(out.partial):
            return out, None, 0, a.resume
        src = os.path.join(out.partial, STATE, "config.json")
        remedy = f"the study cannot be resumed; delete {out.partial} and start it again"
        doc = cli.read_json(src, remedy, "study configuration")
        nd = cli.use_devices(*_resume_devices(a, doc, dist), distributed=dist, digest=study_digest(a, doc))
        cfg = cli.config_from_json(Config, doc, src)
        if cfg.devices != nd:
            raise cli.UsageError(
                f"--resume {a.resume}: the study ran on {cfg.devices} device(s), this run has {nd}; "
                "resume it on as many (chunks must be computed alike)"
            )
        return out, cfg, nd, a.resume
    if a.plant == "mujoco" and dist is not None:
        raise cli.UsageError(
            "--plant mujoco runs in one process (a thread per core); leave out the distributed options"
        )
    out = cli.OutputFolder(a.out or DEFAULTS["out"], PROG, overwrite=a.overwrite, resumable=True)
    nd = cli.use_devices(a.devices, a.devices is not None, distributed=dist, digest=study_digest(a))
    return out, dataclasses.replace(config_from_args(a), devices=nd), nd, a.out or DEFAULTS["out"]


def _main(argv) -> int:
    a = _parser().parse_args(argv)
    out, cfg, nd, target = _setup(a, cli.distributed_from_args(a))
    if cfg is None:
        print(f"{a.resume} is already finished; nothing to do")
        return 0
    import jax

    from ..studies.montecarlo import check_scenarios

    root = jax.random.key(cfg.seed)
    sc, robot = draw(cfg, jax.random.fold_in(root, 0))
    check_scenarios(sc)
    with cli.Stop(NAME) as stop:
        res = _run(a, out, cfg, nd, target, sc, jax.random.fold_in(root, 1), stop, robot)
    if res is None:
        return 0
    if stop.requested:
        print(f"{NAME}: the interrupt came after the last safe point; the run is finished", file=sys.stderr)
    for c in cfg.controllers:
        s = res.summary[c]
        fmt = lambda d: (
            "n/a" if d["mean"] is None else f"{d['mean']:.3g}/{d['median']:.3g}/{d['p95']:.3g}/{d['max']:.3g}"
        )
        print(
            f"{c}: diverged {s['n_diverged']}/{s['n_runs']}; RMSE_Tc mm mean/median/p95/max "
            f"{fmt(s['rmse_cartesian_mm'])} (through FK of the measured joints {fmt(s['rmse_cartesian_measured_mm'])}); "
            f"RMSE_J deg {fmt(s['rmse_joint_deg'])}"
        )
    n_proc = jax.process_count()
    print(f"wrote {target}" + (f" ({n_proc} processes, {nd} devices)" if n_proc > 1 else ""))
    return 0


def _run(a, out, cfg, nd, target, sc, key, stop, robot=None):
    """The study inside `stop`: OUT.partial, the chunks (each kept as it finishes), the files;
    the MonteCarlo result (None in a process other than 0)."""
    import jax
    import numpy as np

    from ..studies.batch import chunk_size
    from . import montecarlo_files as files

    lead, n_proc = jax.process_index() == 0, jax.process_count()
    hint = f"continue with: {PROG} --resume {target}"
    if lead:
        out.begin()
        if a.resume is None:
            out.write_json(f"{STATE}/config.json", cli.config_to_json(cfg))
    done = files.load_done(out.partial, cfg) if a.resume is not None else {}
    n_chunks = len(cfg.controllers) * -(-cfg.n // chunk_size(cfg.n, cfg.chunk, nd))
    kept = [_kept(done, out, target, lead)]
    stop.check(hint)
    bars = {}

    def progress(name, k, total, elapsed):
        if not lead:
            return
        if name not in bars:
            bars[name] = cli.Progress(
                name, total, "runs", done=sum(len(m["diverged"]) for m in done.get(name, {}).values())
            )
        bars[name].update(k, elapsed)

    def on_chunk(name, start, metrics):
        if lead:
            with out.open(files.chunk_file(name, start), "wb") as f:
                np.savez(f, **metrics)
        kept[0] += 1
        stop.requested = bool(_agree(int(stop.requested)).any())  # every process stops at the same chunk
        stop.check(f"{kept[0]} of {n_chunks} chunks kept {'' if lead else 'by process 0 '}in {out.partial}; {hint}")

    from ..mujoco.loop import Stopped

    try:
        res = _study(cfg, sc, key, robot, progress, done, on_chunk, lambda: stop.requested)
    except Stopped:  # within a MuJoCo chunk: those finished are kept
        stop.check(f"{kept[0]} of {n_chunks} chunks kept in {out.partial}; {hint}")
    if not lead:
        print(f"process {jax.process_index()} of {n_proc}: ran its share of the runs; process 0 writes {target}")
        return None
    files.write_outputs(out, cfg, sc, res, jax.__version__, jax.devices()[0].platform, n_proc, robot)
    out.forget(STATE)
    out.commit()
    return res


def _study(cfg, sc, key, robot, progress, done, on_chunk, should_stop):
    """The MonteCarlo of cfg on the plant it names (`monte_carlo`)."""
    from ..studies.montecarlo import monte_carlo

    return monte_carlo(
        list(cfg.controllers), cfg.gains, sc, key, cfg.chunk, n_steps=cfg.n_steps, robot=robot,
        mujoco=cfg.masses if cfg.plant == "mujoco" else None, progress=progress, done=done, on_chunk=on_chunk,
        should_stop=should_stop,
    )  # fmt: skip


def _kept(done, out, target, lead) -> int:
    """The chunks a resumed study finds done, which every process must find alike (UsageError)."""
    kept = sum(len(v) for v in done.values())
    seen = _agree(kept)
    if len(set(seen.tolist())) > 1:
        raise cli.UsageError(
            f"--resume {target}: the processes found {', '.join(map(str, seen))} finished "
            f"chunk(s) in {out.partial}; every process must see that folder (a shared filesystem)"
        )
    if kept and lead:
        print(f"resuming {target}: {kept} chunk(s) already done", file=sys.stderr, flush=True)
    return kept


def main(argv=None) -> int:
    return cli.run_main(NAME, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
