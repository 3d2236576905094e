"""The JAX runtime of a program: float64, host devices, the distributed runtime, the compilation cache."""

from __future__ import annotations

import argparse
import dataclasses
import os

from .args import non_negative_int, positive_int
from .errors import UsageError
from .rendezvous import rendezvous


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
        os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache"), "dcaljax", "jax"
    )
    if d.lower() in ("off", "0", "none", ""):
        return None
    jax.config.update("jax_compilation_cache_dir", d)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)  # our loops take seconds to compile
    return d


def _check_count(n, what):
    """UsageError naming `what` for a device count above `checks.max_cpu_devices()` (no JAX)."""
    from ..checks import MAX_PER_CORE, max_cpu_devices

    if n is not None and n > max_cpu_devices():
        raise UsageError(
            f"{what} {n}: more host devices than this machine can run; at most {max_cpu_devices()} "
            f"({MAX_PER_CORE} per core, {os.cpu_count() or 1} cores; the default, one per core, is the fastest)"
        )


def use_devices(
    n: int | None = None,
    explicit: bool = False,
    what: str = "--devices",
    distributed: dict | None = None,
    digest: str = "-",
) -> int:
    """Ask for n host devices per process (None: one per core), then start JAX's distributed
    runtime when `distributed` is given (keyword arguments of `jax.distributed.initialize`; {}
    auto-detects a cluster); returns len(jax.devices()), the devices of every process.

    Both must happen before JAX's backend starts. Where it already started (a caller in the same
    process) with another count, an explicit n is refused (UsageError naming `what`: where n
    came from) and a default one takes what there is. `digest`: a word every process of a
    multi-process run must give alike (a digest of the work's options; `rendezvous` refuses
    the run in every process otherwise). A runtime that cannot start (no
    coordinator, a cluster not detected) is a UsageError naming the options, and so is an n
    above `checks.max_cpu_devices()` (refused at once, before the rendezvous)."""
    _check_count(n, what)
    if distributed and "coordinator_address" in distributed:  # every process there within 20 s, or a refusal;
        rendezvous(
            distributed["coordinator_address"],
            distributed["num_processes"],  # before JAX is imported
            distributed["process_id"],
            digest=digest,
        )
    import jax

    from ..devices import use_cpu_devices

    use_float64()
    compile_cache()
    try:
        use_cpu_devices(n)
    except RuntimeError as e:
        if explicit:
            raise UsageError(f"{what} {n}: {e}") from None
    if distributed is not None:
        if getattr(jax.config, "jax_cpu_collectives_implementation", "") is None:  # CPU collectives (jax 0.10: gloo)
            jax.config.update("jax_cpu_collectives_implementation", "gloo")
        try:
            jax.distributed.initialize(**distributed)
        except Exception as e:  # noqa: BLE001 -- XLA's runtime errors have no common type
            opts = " ".join(f"{_OPTION[k]} {v}" for k, v in distributed.items()) or "--distributed"
            first = (str(e).strip().splitlines() or [type(e).__name__])[0]
            how = (
                ""
                if distributed
                else (
                    "; outside a cluster JAX detects (SLURM, Open MPI) pass --coordinator "
                    "HOST:PORT --num-processes N --process-id I"
                )
            )
            raise UsageError(f"{opts}: JAX's distributed runtime did not start ({first}){how}") from None
    return len(jax.devices())


def distributed_args(p: argparse.ArgumentParser) -> None:
    """Add the multi-process options to parser p (see `distributed_from_args`)."""
    p.add_argument(
        "--distributed",
        action="store_true",
        help="one process of a multi-process run on a cluster JAX detects (SLURM, Open MPI)",
    )
    p.add_argument(
        "--coordinator",
        default=None,
        metavar="HOST:PORT",
        help="address of process 0 (every process gives the same), with --num-processes, --process-id",
    )
    p.add_argument("--num-processes", type=positive_int, default=None, metavar="N")
    p.add_argument("--process-id", type=non_negative_int, default=None, metavar="I", help="0 .. N-1")


def distributed_from_args(a) -> dict | None:
    """The keyword arguments of `jax.distributed.initialize` the options ask for: None for one
    process, {} for --distributed (auto-detection), else coordinator, count and id;
    UsageError for an incomplete or inconsistent set."""
    given = [
        o
        for o, v in (
            ("--coordinator", a.coordinator),
            ("--num-processes", a.num_processes),
            ("--process-id", a.process_id),
        )
        if v is not None
    ]
    if a.distributed:
        if given:
            raise UsageError(
                f"--distributed detects the cluster itself; do not pass {', '.join(given)} "
                "(or drop --distributed and pass --coordinator, --num-processes and --process-id)"
            )
        return {}
    if not given:
        return None
    if len(given) < 3:
        missing = [o for o in ("--coordinator", "--num-processes", "--process-id") if o not in given]
        raise UsageError(
            f"{', '.join(given)} needs {' and '.join(missing)} too (one multi-process run: "
            "--coordinator HOST:PORT --num-processes N --process-id I)"
        )
    host, sep, port = a.coordinator.strip().rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise UsageError(f"--coordinator {a.coordinator!r} is not HOST:PORT (a port 1-65535)")
    if a.process_id >= a.num_processes:
        raise UsageError(
            f"--process-id {a.process_id} is out of range for --num-processes {a.num_processes} "
            f"(0 .. {a.num_processes - 1})"
        )
    return dict(coordinator_address=a.coordinator.strip(), num_processes=a.num_processes, process_id=a.process_id)


def use_float64() -> bool:
    """Compute in float64 (the programs' precision), before any JAX array exists;
    DCALJAX_X64=0 keeps JAX's float32 default. Returns whether float64 is on."""
    from ..precision import use_x64, x64

    return use_x64() if os.environ.get("DCALJAX_X64", "1") != "0" else x64()


def git_commit(folder: str | None = None) -> str | None:
    """The commit of the git checkout whose top folder is `folder` (default: the one holding
    this package, not an installed copy inside some other checkout), with "-dirty" when
    tracked files differ from it; None otherwise or without git."""
    import subprocess

    here = os.path.abspath(__file__)  # <checkout>/dcaljax/cli/runtime.py
    folder = os.path.realpath(folder or os.path.dirname(os.path.dirname(os.path.dirname(here))))
    run = lambda *a: subprocess.run(["git", "-C", folder, *a], capture_output=True, text=True, timeout=10)
    try:
        head = run("rev-parse", "--show-toplevel", "HEAD")
        lines = head.stdout.split()
        if head.returncode or len(lines) != 2 or os.path.realpath(lines[0]) != folder:
            return None
        dirty = run("status", "--porcelain", "--untracked-files=no").stdout.strip()
        return lines[1] + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def provenance(config=None) -> dict:
    """What a results file records to be reproduced: the versions of dcaljax, jax, jaxlib, numpy
    and Python, the git commit when known, the precision, the devices and processes, and the
    full configuration `config` (a dataclass or a JSON-able dict). Call after `use_devices`."""
    import jax

    from ..version import versions

    if dataclasses.is_dataclass(config) and not isinstance(config, type):
        config = dataclasses.asdict(config)
    devs = jax.devices()
    return {
        **versions(),
        "commit": git_commit(),
        "x64": bool(jax.config.jax_enable_x64),
        "platform": devs[0].platform,
        "devices": len(devs),
        "device_kind": devs[0].device_kind,
        "processes": jax.process_count(),
        "config": config,
    }
