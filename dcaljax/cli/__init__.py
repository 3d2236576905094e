"""The command-line layer every `python -m ...` program of the project sits on.

The library never parses arguments, writes files or handles signals; a program does all
three through this module, in this order:

    from dcaljax import cli

    def main(argv=None) -> int:
        return cli.run_main(PROG, _main, argv)     # UsageError -> exit 2, Interrupted -> 130 / 143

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

Pieces, one module per concern (all re-exported here: `cli.OutputFolder` etc.):
- `args`: `Parser` and the argument types; `errors`: `UsageError`, `Interrupted`, `Stop`,
  `run_main`; `output`: `OutputFolder`, `check_output_file`, `MANIFEST`; `config`: `read_json`,
  `config_from_json`, `config_to_json`; `progress`: `Progress`; `runtime`: `use_float64`,
  `use_devices`, `compile_cache`, the distributed options, `provenance`. Atomic writes
  (`atomic_open`, `write_json`) live in `dcaljax.files.json_file`.
- `Parser`: argparse with allow_abbrev=False (`--seed` is never `--seeds`) whose errors raise
  `UsageError`; argument types `positive_int`, `non_negative_int`, `finite_float`,
  `positive_float`, `non_empty`, and `names(text, choices, what, kind)` for comma lists (no
  empty item, no repeat, only known names).
- `UsageError` (a ValueError): bad input. `run_main` prints it as ONE line
  `PROG: error: MESSAGE` on stderr and returns 2; it does the same for any ValueError, returns 1
  with one line for an OSError (a file that cannot be written) and 128 + signum for
  `Interrupted` (130 SIGINT, 143 SIGTERM). Its handler is in place before the program imports
  JAX (import the library inside `_main`): a signal outside `Stop` ends the process at once.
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
- `check_output_file(path, overwrite, what, prog, create_folder)`: an output file outside the
  folder (e.g. `--json`): not a folder, not a symbolic link, in an existing writable folder
  (`create_folder`: or one `make_folder` can create), an existing file only with `overwrite`
  and, given `prog`, only a JSON file whose "program" is `prog` (`written_by`). Every program
  and benchmark that writes a file goes through it or `OutputFolder`: nothing is replaced
  without `--overwrite`, and nothing is written through or over a link (an `--out` folder that
  is a link is refused too).
- `read_json(path, remedy)`: a JSON file or a UsageError naming the file, the problem and
  `remedy` (what to do); `config_from_json(cls, doc, source)`: a frozen dataclass from a JSON
  object, every field present and of its annotated type (int, float, bool, str, tuple,
  dict, Optional), UsageError naming `source` and the field otherwise; `config_to_json(cfg)`.
- `Progress(label, total, unit, done=0)`: `update(done, elapsed=None)` prints `[label]
  done/total unit, R unit/s, ETA S s` on stderr; the rate counts only the pieces done in this
  process (`done` at the start: those of a resumed run), over `elapsed` or the time since start.
- `compile_cache()`: JAX's persistent compilation cache in ~/.cache/dcaljax/jax (DCALJAX_CACHE_DIR: another
  folder, or off), so a program run again loads what it compiled; `use_devices` calls it.
- `use_float64()`: the programs compute in float64 (DCALJAX_X64=0: float32); `use_devices`
  calls it, before any JAX array exists.
- `provenance(config)`: the versions (dcaljax, jax, jaxlib, numpy, Python), the git commit
  when known, the precision, the devices and the configuration, for every results file.
- `use_devices(n, explicit, what, distributed)`: ask JAX for n host devices (None: one per
  core) and, for a multi-process run, call `jax.distributed.initialize(**distributed)`, both
  before JAX's backend starts; returns the number of devices of all processes. Call it before
  any JAX computation (`check_ranges` and the like compute with jnp).
- `distributed_args(parser)` / `distributed_from_args(a)`: the options `--distributed`,
  `--coordinator HOST:PORT`, `--num-processes N`, `--process-id I`, checked (UsageError) into
  the keyword arguments of `jax.distributed.initialize` (None: one process).
- `Stop(prog)`: a context manager that turns SIGINT and SIGTERM into a request
  (`stop.requested`), honoured at the program's next safe point by `stop.check(hint)`, which
  raises `Interrupted(hint)`; `run_main` prints `PROG: interrupted; HINT` and returns 130
  (143 for SIGTERM). A second signal ends the process at once (atomic writes leave no torn file).
  No exception is ever raised inside JAX, which is what crashed the programs before.
"""

from __future__ import annotations

from ..files.json_file import atomic_open, write_json
from .args import (
    MASSES,
    MAX_COUNT,
    PLANTS,
    MAX_SEED,
    Parser,
    finite_float,
    float_or_inf,
    names,
    non_empty,
    non_negative_int,
    output_options,
    plant_of,
    plant_options,
    positive_float,
    positive_int,
)
from .config import config_from_json, config_to_json, read_json
from .errors import Interrupted, Stop, UsageError, quit_on_signal, run_main
from .output import MANIFEST, PARTIAL, OutputFolder, check_name, check_output_file, foreign, make_folder, written_by
from .progress import Progress
from .runtime import (
    compile_cache,
    distributed_args,
    distributed_from_args,
    git_commit,
    provenance,
    use_devices,
    use_float64,
)

__all__ = [
    "UsageError",
    "Interrupted",
    "Parser",
    "positive_int",
    "non_negative_int",
    "finite_float",
    "positive_float",
    "non_empty",
    "output_options",
    "plant_options",
    "plant_of",
    "PLANTS",
    "MASSES",
    "names",
    "check_output_file",
    "foreign",
    "read_json",
    "OutputFolder",
    "config_from_json",
    "config_to_json",
    "Progress",
    "Stop",
    "run_main",
    "MANIFEST",
    "PARTIAL",
    "use_devices",
    "distributed_args",
    "distributed_from_args",
    "compile_cache",
    "use_float64",
    "provenance",
    "git_commit",
    "atomic_open",
    "write_json",
    "float_or_inf",
    "MAX_COUNT",
    "MAX_SEED",
    "check_name",
    "written_by",
    "make_folder",
    "quit_on_signal",
]
