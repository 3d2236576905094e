"""The command-line layer every `python -m ...` program of the project sits on.

The library never parses arguments, writes files or handles signals; a program does all
three through this module, in this order:

    from dcaljax import cli

    def main(argv=None) -> int:
        return cli.run_main(PROG, _main, argv)     # UsageError -> exit 2, Interrupted -> 130

    def _main(argv):
        a = _parser().parse_args(argv)             # cli.Parser: no abbreviations, errors raise UsageError
        cfg = Config(...); cfg.check()             # a frozen dataclass; UsageError naming the option
        out = cli.OutputFolder(a.out, PROG, overwrite=a.overwrite, resume=False)  # checks, creates nothing
        ...                                        # every other input and output path checked here too
        with cli.Stop(PROG) as stop:              # Ctrl-C / SIGTERM only set stop.requested
            work = out.begin()                    # OUT.partial, with its manifest
            for piece in pieces:                  # safe points: between pieces of work
                ...; out.write_json("piece.json", x)
                stop.check(f"continue with: python -m prog --resume {a.out}")  # raises Interrupted
            out.write_json("results.json", r)
            out.commit()                           # OUT.partial -> OUT (replacing an old OUT of PROG)

Pieces:
- `Parser`: argparse with allow_abbrev=False (`--seed` is never `--seeds`) whose errors raise
  `UsageError`; argument types `positive_int`, `non_negative_int`, `finite_float`,
  `positive_float`, `non_empty`, and `names(text, choices, what, kind)` for comma lists (no
  empty item, no repeat, only known names).
- `UsageError` (a ValueError): bad input. `run_main` prints it as ONE line
  `PROG: error: MESSAGE` on stderr and returns 2; it does the same for any ValueError, returns 1
  with one line for an OSError (a file that cannot be written) and 130 for `Interrupted`.
- `OutputFolder(path, prog, overwrite, resume, resumable)`: the output-folder policy, checked
  in the constructor before any work. A new or empty folder is accepted. A non-empty one is
  refused unless `overwrite`, and `overwrite` replaces only a folder that `prog` wrote: one
  holding the manifest `MANIFEST` naming `prog`, and no file the manifest does not list. Never
  the current folder or one of its parents. The work goes to the sibling `PATH.partial`
  (`begin`), each file written atomically and recorded in the manifest (`path_of`, `open`,
  `write_json`; `forget` drops one, e.g. resume state), and `commit` renames it to PATH at the
  end; an old PATH is removed only then, after a second check. A `PATH.partial` left by an
  interrupted run is refused unless `resume` (continue in it, when `prog` wrote it) or
  `overwrite` (start again); `resumable` makes the refusal advise `--resume PATH`.
  `finished()` tells whether PATH holds a finished run of `prog` (`--resume` of a finished run).
- `check_output_file(path, overwrite)`: an output file outside the folder (e.g. `--json`):
  not a folder, in an existing writable folder, an existing file only with `overwrite`.
- `read_json(path, remedy)`: a JSON file or a UsageError naming the file, the problem and
  `remedy` (what to do); `config_from_json(cls, doc, source)`: a frozen dataclass from a JSON
  object, every field present and of its annotated type (int, float, bool, str, tuple,
  dict, Optional), UsageError naming `source` and the field otherwise; `config_to_json(cfg)`.
- `Progress(label, total, unit, done=0)`: `update(done, elapsed=None)` prints `[label]
  done/total unit, R unit/s, ETA S s` on stderr; the rate counts only the pieces done in this
  process (`done` at the start: those of a resumed run), over `elapsed` or the time since start.
- `compile_cache()`: JAX's persistent compilation cache in ~/.cache/dcaljax/jax (DCALJAX_CACHE_DIR: another
  folder, or off), so a program run again loads what it compiled; `use_devices` calls it.
- `use_devices(n, explicit, what, distributed)`: ask JAX for n host devices (None: one per
  core) and, for a multi-process run, call `jax.distributed.initialize(**distributed)`, both
  before JAX's backend starts; returns the number of devices of all processes. Call it before
  any JAX computation (`check_ranges` and the like compute with jnp).
- `distributed_args(parser)` / `distributed_from_args(a)`: the options `--distributed`,
  `--coordinator HOST:PORT`, `--num-processes N`, `--process-id I`, checked (UsageError) into
  the keyword arguments of `jax.distributed.initialize` (None: one process).
- `Stop(prog)`: a context manager that turns SIGINT and SIGTERM into a request
  (`stop.requested`), honoured at the program's next safe point by `stop.check(hint)`, which
  raises `Interrupted(hint)`; `run_main` prints `PROG: interrupted; HINT` and returns 130. A
  second signal ends the process at once (exit 130; atomic writes leave no torn file).
  No exception is ever raised inside JAX, which is what crashed the programs before.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import time
import typing
from contextlib import contextmanager

from ..gainsio import atomic_open

MANIFEST = ".dcaljax-output.json"  # {"program": PROG, "files": [relative paths it wrote]}
PARTIAL = ".partial"


class UsageError(ValueError):
    """Bad command-line input or a damaged input file: exit 2, one line on stderr."""


class Interrupted(Exception):
    """Raised at a safe point after Ctrl-C / SIGTERM; its message says how to continue."""


# ----------------------------------------------------------------------------- arguments

class Parser(argparse.ArgumentParser):
    """argparse without prefix abbreviations whose errors raise UsageError."""

    def __init__(self, *args, **kw):
        kw.setdefault("allow_abbrev", False)
        super().__init__(*args, **kw)

    def error(self, message):
        raise UsageError(message)


def _number(text, kind):
    try:
        return kind(text)
    except (TypeError, ValueError, OverflowError):
        raise argparse.ArgumentTypeError(f"invalid {kind.__name__} value: {text!r}") from None


def positive_int(text) -> int:
    v = _number(text, int)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive integer, got {v}")
    return v


def non_negative_int(text) -> int:
    v = _number(text, int)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be a non-negative integer, got {v}")
    return v


def finite_float(text) -> float:
    v = _number(text, float)
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be finite, got {text!r}")
    return v


def positive_float(text) -> float:
    v = finite_float(text)
    if v <= 0:
        raise argparse.ArgumentTypeError(f"must be finite and positive, got {text!r}")
    return v


def non_empty(text) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return text


def names(text: str, choices, what: str, kind: str = "name") -> tuple[str, ...]:
    """The comma-separated names of `text`: UsageError for an empty list or item, a repeat, or
    a name outside `choices`; `what` is the option (e.g. "--controllers"), `kind` what a name
    is (e.g. "controller")."""
    items = [s.strip() for s in text.split(",")]
    if not text.strip() or any(not s for s in items):
        raise UsageError(f"{what} {text!r} has an empty {kind}; choose from {', '.join(choices)}")
    bad = [s for s in items if s not in choices]
    if bad:
        raise UsageError(f"{what}: unknown {kind}{'s' if len(bad) > 1 else ''} {', '.join(map(repr, bad))}; "
                         f"choose from {', '.join(choices)}")
    if len(set(items)) != len(items):
        raise UsageError(f"{what} repeats a {kind}: {text}")
    return tuple(items)


# ------------------------------------------------------------------------------- files

def _writable_dir(path) -> bool:
    return os.path.isdir(path) and os.access(path, os.W_OK | os.X_OK)


def _nearest_existing(path) -> str:
    while not os.path.lexists(path):
        path = os.path.dirname(path)
    return path


def check_output_file(path, overwrite: bool = False, what: str = "output file") -> str:
    """The absolute `path` of an output file written at the end; UsageError now if it is empty,
    a folder, in a missing or unwritable folder, or an existing file without `overwrite`."""
    if not path or not str(path).strip():
        raise UsageError(f"{what} is empty")
    a = os.path.abspath(path)
    if os.path.isdir(a) or str(path).endswith(os.sep):
        raise UsageError(f"{what} {path} is a folder; name a file")
    d = os.path.dirname(a)
    if not os.path.isdir(d):
        raise UsageError(f"{what} {path}: folder {os.path.dirname(path) or '.'} does not exist")
    if not _writable_dir(d):
        raise UsageError(f"{what} {path}: folder {os.path.dirname(path) or '.'} is not writable")
    if os.path.lexists(a) and not overwrite:
        raise UsageError(f"{what} {path} exists; pass --overwrite to replace it")
    return a


def read_json(path, remedy: str, what: str = "file"):
    """The JSON document of `path`; UsageError naming the file, the problem and `remedy`."""
    try:
        with open(path) as f:
            return json.load(f)
    except OSError as e:
        raise UsageError(f"cannot read {what} {path}: {e.strerror or e}; {remedy}") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise UsageError(f"{what} {path} is damaged (not valid JSON: {e}); {remedy}") from None


def _manifest(folder):
    """The manifest of `folder` if it is a readable one, else None."""
    try:
        with open(os.path.join(folder, MANIFEST)) as f:
            m = json.load(f)
    except (OSError, ValueError):
        return None
    ok = isinstance(m, dict) and isinstance(m.get("program"), str) and isinstance(m.get("files"), list)
    return m if ok else None


def _contents(folder):
    """Every file and link below `folder`, as relative paths (folders themselves left out)."""
    out = []
    for root, dirs, files in os.walk(folder):
        out += [os.path.relpath(os.path.join(root, f), folder) for f in files]
        out += [os.path.relpath(os.path.join(root, d), folder) for d in dirs if os.path.islink(os.path.join(root, d))]
    return sorted(out)


class OutputFolder:
    """The output folder of one run of program `prog` (see the module docstring)."""

    def __init__(self, path, prog: str, *, overwrite: bool = False, resume: bool = False, resumable: bool = False,
                 option: str = "--out"):
        if not path or not str(path).strip():
            raise UsageError(f"{option} is empty; name an output folder")
        self.given, self.prog, self.overwrite, self.resume, self.option = str(path), prog, overwrite, resume, option
        self.path = os.path.realpath(path)
        self.partial = self.path + PARTIAL
        self._files = []
        cwd = os.path.realpath(os.getcwd())
        if cwd == self.path or cwd.startswith(self.path.rstrip(os.sep) + os.sep):
            raise UsageError(f"{option} {path} is the current folder or one of its parents; name a new folder")
        if os.path.lexists(self.path) and not os.path.isdir(self.path):
            raise UsageError(f"{option} {path} exists and is not a folder")
        anc = _nearest_existing(os.path.dirname(self.path))
        if not _writable_dir(anc):
            raise UsageError(f"{option} {path} is not writable ({anc} is not a writable folder)")
        if resume:
            if not os.path.isdir(self.partial) and not self.finished():
                raise UsageError(f"--resume {path}: no unfinished run there ({self.partial} does not exist)")
            if os.path.isdir(self.partial):
                self._own(self.partial, "--resume")
                self._files = list(_manifest(self.partial)["files"])
            return
        if os.path.lexists(self.partial):
            if not overwrite:
                how = f"continue it with --resume {path}, or " if resumable else ""
                raise UsageError(f"an interrupted run left {self.partial}; {how}pass --overwrite to start again")
            self._own(self.partial, "--overwrite")
        if os.path.isdir(self.path) and os.listdir(self.path):
            if not overwrite:
                raise UsageError(f"{option} {path} exists and is not empty; name a new folder, or pass --overwrite to "
                                 f"replace it (only a folder written by {prog})")
            self._own(self.path, "--overwrite")

    def _own(self, folder, why):
        """UsageError unless `folder` was written by this program and holds nothing else."""
        m = _manifest(folder)
        if m is None or m["program"] != self.prog:
            raise UsageError(f"{why} refused: {folder} was not written by {self.prog} (no {MANIFEST} of it); "
                             "move it away or name another folder")
        foreign = sorted(set(_contents(folder)) - set(m["files"]) - {MANIFEST})
        if foreign:
            more = f" and {len(foreign) - 3} more" if len(foreign) > 3 else ""
            raise UsageError(f"{why} refused: {folder} holds files {self.prog} did not write "
                             f"({', '.join(foreign[:3])}{more}); move them away first")

    def finished(self) -> bool:
        """True when PATH holds a finished run of this program (its manifest)."""
        m = _manifest(self.path) if os.path.isdir(self.path) else None
        return m is not None and m["program"] == self.prog

    def begin(self) -> str:
        """Create PATH.partial (removing an old one of this program when `overwrite`; kept when
        resuming) with its manifest; return its path."""
        if os.path.isdir(self.partial) and self.overwrite and not self.resume:
            self._own(self.partial, "--overwrite")
            shutil.rmtree(self.partial)
        os.makedirs(self.partial, exist_ok=True)
        self._save_manifest()
        return self.partial

    def _save_manifest(self):
        with atomic_open(os.path.join(self.partial, MANIFEST)) as f:
            json.dump({"program": self.prog, "files": sorted(set(self._files))}, f, indent=1)
            f.write("\n")

    def path_of(self, name) -> str:
        """The path of file `name` (relative, '/'-separated) inside PATH.partial, recorded in
        the manifest; its folders are created."""
        rel = os.path.normpath(name)
        if rel.startswith("..") or os.path.isabs(rel) or rel == MANIFEST:
            raise ValueError(f"not a file name inside the output folder: {name!r}")
        p = os.path.join(self.partial, rel)
        os.makedirs(os.path.dirname(p), exist_ok=True)
        if rel not in self._files:
            self._files.append(rel)
            self._save_manifest()
        return p

    @contextmanager
    def open(self, name, mode: str = "w", newline=None):
        """`atomic_open` of file `name` inside PATH.partial."""
        with atomic_open(self.path_of(name), mode, newline=newline) as f:
            yield f

    def write_json(self, name, obj, indent=1) -> str:
        with self.open(name) as f:
            json.dump(obj, f, indent=indent)
            f.write("\n")
        return os.path.join(self.partial, os.path.normpath(name))

    def forget(self, name):
        """Remove file or folder `name` of PATH.partial and its manifest entries (e.g. resume state)."""
        rel = os.path.normpath(name)
        p = os.path.join(self.partial, rel)
        if os.path.isdir(p):
            shutil.rmtree(p)
        elif os.path.lexists(p):
            os.unlink(p)
        self._files = [f for f in self._files if f != rel and not f.startswith(rel + os.sep)]
        self._save_manifest()

    def commit(self) -> str:
        """Rename PATH.partial to PATH. An old PATH is replaced only if it is still empty or
        this program's alone (checked again now); UsageError otherwise, the work kept."""
        self._files = [f for f in self._files if os.path.lexists(os.path.join(self.partial, f))]
        self._save_manifest()
        if os.path.isdir(self.path):
            if os.listdir(self.path):
                if not self.overwrite:
                    raise UsageError(f"{self.given} was filled during the run; the results are in {self.partial}")
                self._own(self.path, "--overwrite")
                old = f"{self.path}.old-{os.getpid()}"
                os.replace(self.path, old)
                os.replace(self.partial, self.path)
                shutil.rmtree(old)
                return self.path
            os.rmdir(self.path)
        os.replace(self.partial, self.path)
        return self.path


# ----------------------------------------------------------------------- typed configs

def _is(v, tp) -> bool:
    o, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is typing.Any:
        return True
    if o is typing.Union or (o is not None and type(None) in args):
        return any(_is(v, t) for t in args)
    if tp is type(None):
        return v is None
    if tp is float:
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    if tp is int:
        return isinstance(v, int) and not isinstance(v, bool)
    if o is tuple:
        if not isinstance(v, (list, tuple)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_is(x, args[0]) for x in v)
        return len(v) == len(args) and all(_is(x, t) for x, t in zip(v, args))
    if o is dict or tp is dict:
        return isinstance(v, dict)
    return isinstance(v, tp)


def _tupled(v):
    if isinstance(v, dict):
        return {k: _tupled(x) for k, x in v.items()}
    return tuple(_tupled(x) for x in v) if isinstance(v, list) else v


def config_from_json(cls, doc, source: str):
    """The frozen dataclass `cls` from JSON object `doc`; UsageError naming `source` for a
    missing, unknown or wrongly typed field (lists become tuples). Calls `check()` if any."""
    if not isinstance(doc, dict):
        raise UsageError(f"{source} is not a configuration (a JSON object was expected)")
    hints = typing.get_type_hints(cls)
    fields = [f.name for f in dataclasses.fields(cls)]
    missing, extra = [f for f in fields if f not in doc], [k for k in doc if k not in fields]
    if missing or extra:
        raise UsageError(f"{source} does not match this program's configuration"
                         + (f"; missing {', '.join(missing)}" if missing else "")
                         + (f"; unknown {', '.join(extra)}" if extra else ""))
    for k in fields:
        if not _is(doc[k], hints[k]):
            raise UsageError(f"{source}: field {k} has a wrong type or value: {doc[k]!r}")
    cfg = cls(**{k: _tupled(doc[k]) for k in fields})
    if hasattr(cfg, "check"):
        try:
            cfg.check()
        except ValueError as e:
            raise UsageError(f"{source}: {e}") from None
    return cfg


def config_to_json(cfg) -> dict:
    """The JSON object of a dataclass config (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


# ---------------------------------------------------------------------------- progress

class Progress:
    """Progress lines `[label] done/total unit, rate unit/s, ETA s` on stderr."""

    def __init__(self, label: str, total: int, unit: str = "runs", done: int = 0, stream=None):
        self.label, self.total, self.unit, self.start_done = label, total, unit, done
        self.t0, self.stream = time.perf_counter(), stream

    def restart(self, done: int | None = None):
        """Measure the rate from now on (e.g. after a compilation)."""
        self.t0 = time.perf_counter()
        if done is not None:
            self.start_done = done

    def line(self, done: int, elapsed: float | None = None) -> str:
        """The line for `done` pieces; the rate counts the pieces done since the start (or
        `restart`) over `elapsed` seconds (default: the time since then)."""
        el = time.perf_counter() - self.t0 if elapsed is None else elapsed
        n = done - self.start_done
        rate = n / el if el > 0 and n > 0 else float("nan")
        eta = f"{(self.total - done) / rate:.0f} s" if math.isfinite(rate) else "?"
        return f"[{self.label}] {done}/{self.total} {self.unit}, {rate:.1f} {self.unit}/s, ETA {eta}"

    def update(self, done: int, elapsed: float | None = None):
        print(self.line(done, elapsed), file=self.stream or sys.stderr, flush=True)


# ----------------------------------------------------------------------------- devices

_OPTION = {"coordinator_address": "--coordinator", "num_processes": "--num-processes", "process_id": "--process-id"}


def compile_cache() -> str | None:
    """Compile through JAX's persistent compilation cache, so that a program run again loads its
    compiled programs instead of compiling them (the same executables: the same numbers). The
    folder is $DCALJAX_CACHE_DIR, else $XDG_CACHE_HOME/dcaljax/jax (default ~/.cache/dcaljax/jax);
    DCALJAX_CACHE_DIR=off disables it; a JAX_COMPILATION_CACHE_DIR set by the caller wins.
    Returns the folder in use (None: off). Called by `use_devices`, before JAX compiles."""
    import jax
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    d = os.environ.get("DCALJAX_CACHE_DIR") or os.path.join(
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "dcaljax", "jax")
    if d.lower() in ("off", "0", "none", ""):
        return None
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)  # our loops take seconds to compile
    return d


def use_devices(n: int | None = None, explicit: bool = False, what: str = "--devices",
                distributed: dict | None = None) -> int:
    """Ask for n host devices per process (None: one per core), then start JAX's distributed
    runtime when `distributed` is given (keyword arguments of `jax.distributed.initialize`; {}
    auto-detects a cluster); returns len(jax.devices()), the devices of every process.

    Both must happen before JAX's backend starts. Where it already started (a caller in the same
    process) with another count, an explicit n is refused (UsageError naming `what`: where n
    came from) and a default one takes what there is. A runtime that cannot start (no
    coordinator, a cluster not detected) is a UsageError naming the options."""
    import jax
    from ..devices import use_cpu_devices
    compile_cache()
    try:
        use_cpu_devices(n)
    except RuntimeError as e:
        if explicit:
            raise UsageError(f"{what} {n}: {e}") from None
    if distributed is not None:
        if getattr(jax.config, "jax_cpu_collectives_implementation", "") is None:  # CPU collectives (jax 0.10: gloo)
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        if "coordinator_address" in distributed:
            _reach_coordinator(distributed["coordinator_address"], distributed["process_id"])
        try:
            jax.distributed.initialize(**distributed)
        except Exception as e:  # noqa: BLE001 -- XLA's runtime errors have no common type
            opts = " ".join(f"{_OPTION[k]} {v}" for k, v in distributed.items()) or "--distributed"
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            how = "" if distributed else ("; outside a cluster JAX detects (SLURM, Open MPI) pass --coordinator "
                                          "HOST:PORT --num-processes N --process-id I")
            raise UsageError(f"{opts}: JAX's distributed runtime did not start ({first}){how}") from None
    return len(jax.devices())


def _reach_coordinator(address: str, process_id: int, timeout: float = 300.0) -> None:
    """UsageError now for what would make XLA's runtime abort the process later (a C++ trace
    after its 300 s): process 0's port already taken, or no coordinator reachable at `address`
    within `timeout` seconds from another process (it waits for process 0 to start)."""
    import socket
    host, _, port = address.rpartition(":")
    host, port = host.strip("[]"), int(port)
    if process_id == 0:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
            try:
                s.bind(("", port))
            except OSError as e:
                raise UsageError(f"--coordinator {address}: port {port} cannot be opened on this machine "
                                 f"({e.strerror or e}); choose another port") from None
        return
    end = time.monotonic() + timeout
    while True:
        try:
            socket.create_connection((host, port), timeout=5).close()
            return
        except socket.gaierror as e:
            raise UsageError(f"--coordinator {address}: unknown host {host} ({e.strerror or e})") from None
        except OSError as e:
            if time.monotonic() > end:
                raise UsageError(f"--coordinator {address}: no coordinator answered in {timeout:.0f} s "
                                 f"({e.strerror or e}); start process 0 there, or check the address") from None
            time.sleep(0.5)


def distributed_args(p: argparse.ArgumentParser) -> None:
    """Add the multi-process options to parser p (see `distributed_from_args`)."""
    p.add_argument("--distributed", action="store_true",
                   help="one process of a multi-process run on a cluster JAX detects (SLURM, Open MPI)")
    p.add_argument("--coordinator", default=None, metavar="HOST:PORT",
                   help="address of process 0 (every process gives the same), with --num-processes, --process-id")
    p.add_argument("--num-processes", type=positive_int, default=None, metavar="N")
    p.add_argument("--process-id", type=non_negative_int, default=None, metavar="I", help="0 .. N-1")


def distributed_from_args(a) -> dict | None:
    """The keyword arguments of `jax.distributed.initialize` the options ask for: None for one
    process, {} for --distributed (auto-detection), else coordinator, count and id;
    UsageError for an incomplete or inconsistent set."""
    given = [o for o, v in (("--coordinator", a.coordinator), ("--num-processes", a.num_processes),
                            ("--process-id", a.process_id)) if v is not None]
    if a.distributed:
        if given:
            raise UsageError(f"--distributed detects the cluster itself; do not pass {', '.join(given)} "
                             "(or drop --distributed and pass --coordinator, --num-processes and --process-id)")
        return {}
    if not given:
        return None
    if len(given) < 3:
        missing = [o for o in ("--coordinator", "--num-processes", "--process-id") if o not in given]
        raise UsageError(f"{', '.join(given)} needs {' and '.join(missing)} too (one multi-process run: "
                         "--coordinator HOST:PORT --num-processes N --process-id I)")
    host, sep, port = a.coordinator.strip().rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--coordinator {a.coordinator!r} is not HOST:PORT (a port 1-65535)")
    if a.process_id >= a.num_processes:
        raise UsageError(f"--process-id {a.process_id} is out of range for --num-processes {a.num_processes} "
                         f"(0 .. {a.num_processes - 1})")
    return dict(coordinator_address=a.coordinator.strip(), num_processes=a.num_processes, process_id=a.process_id)


# ------------------------------------------------------------------------ interruption

class Stop:
    """Context manager: SIGINT / SIGTERM set `requested` (first one) or end the process at once
    with exit 130 (second one); the program stops at its next `check`."""

    def __init__(self, prog: str):
        self.prog, self.requested, self._old = prog, False, {}

    def _handle(self, signum, frame):
        if self.requested:
            os.write(2, f"{self.prog}: interrupted again; quitting now\n".encode())
            os._exit(130)
        self.requested = True
        os.write(2, f"{self.prog}: interrupt received; stopping at the next safe point "
                    "(press Ctrl-C again to quit at once)\n".encode())

    def __enter__(self):
        for s in (signal.SIGINT, signal.SIGTERM):
            self._old[s] = signal.signal(s, self._handle)
        return self

    def __exit__(self, *exc):
        for s, h in self._old.items():
            signal.signal(s, h)
        return False

    def check(self, hint: str):
        """Raise Interrupted(hint) if a stop was requested."""
        if self.requested:
            raise Interrupted(hint)


def run_main(prog: str, fn, argv=None) -> int:
    """fn(argv) -> exit code, with UsageError / ValueError -> 2, OSError -> 1, Interrupted ->
    130 (and KeyboardInterrupt outside a `Stop` block -> 130), each as one line on stderr."""
    try:
        return int(fn(argv) or 0)
    except Interrupted as e:
        sys.stderr.write(f"{prog}: interrupted; {e}\n")
        return 130
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: interrupted before any work was saved\n")
        return 130
    except ValueError as e:
        sys.stderr.write(f"{prog}: error: {' '.join(str(e).split())}\n")
        return 2
    except OSError as e:
        where = f" {e.filename}" if e.filename else ""
        sys.stderr.write(f"{prog}: error: cannot write the output{where}: {e.strerror or e}\n")
        return 1


__all__ = ["UsageError", "Interrupted", "Parser", "positive_int", "non_negative_int", "finite_float",
           "positive_float", "non_empty", "names", "check_output_file", "read_json", "OutputFolder",
           "config_from_json", "config_to_json", "Progress", "Stop", "run_main", "MANIFEST", "use_devices",
           "distributed_args", "distributed_from_args"]
