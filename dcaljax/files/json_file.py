"""Reading JSON and atomic file writes, shared by the gains files and every output of the command-line tools.

    with atomic_open(path) as f: ...      # appears at `path` only when the block ends without error
    write_json(path, obj)                  # strict JSON, atomically: no NaN or Infinity in it
    read_json(path, "gains file")          # the document, or a ValueError in one line
    json_number(v, "gain K")               # a JSON number as a float, or a ValueError naming it

JSON has no NaN or Infinity (Python's json writes them anyway, and other readers refuse
the file): `strict` writes NaN as null and +-inf as the strings "inf" / "-inf", which
`dcaljax.cli.config_from_json` reads back as floats.
"""

from __future__ import annotations

import errno
import json
import math
import os
import tempfile
from contextlib import contextmanager

TMP_PREFIX = ".dcaljax-tmp-"  # the temporary file of an atomic write (left only by a killed process)
INF = ("inf", "-inf")  # non-finite floats as strict JSON holds them (`strict`)


class MissingFolder(FileNotFoundError, ValueError):
    """The folder of a file to write does not exist: an OSError naming the file the caller gave
    (not the temporary file of the atomic write), and bad input (a ValueError)."""

    def __init__(self, path, folder):
        super().__init__(errno.ENOENT, f"cannot write {path}: folder {folder} does not exist", os.fspath(path))

    def __str__(self):
        return self.strerror


def is_number(v, inf: bool = False) -> bool:
    """Whether JSON value `v` is a number: an int or a float, never a bool or a string (with
    `inf`, also "inf" / "-inf", as `strict` writes the infinities). The one rule of every file."""
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) or (inf and isinstance(v, str) and v in INF)


def json_number(v, what: str, inf: bool = False) -> float:
    """The float of JSON number `v` (`is_number`); ValueError naming `what` and the value otherwise
    (a string such as "9.0" or a boolean is not a number)."""
    if not is_number(v, inf):
        allowed = ' or "inf"' if inf else ""
        raise ValueError(f"{what} must be a number{allowed}, got {json.dumps(v, default=repr)[:40]}")
    try:
        return float(v)
    except OverflowError:  # an integer too large for a float
        raise ValueError(f"{what} is too large for a float: {str(v)[:40]}") from None


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


@contextmanager
def atomic_open(path, mode: str = "w", newline=None):
    """A file for writing ("w" text, "wb" binary) that appears at `path` only when the block
    ends without error: written to a temporary file in the same folder, fsynced, moved into
    place by os.replace (removed on error). A reader never sees a half-written file. The file
    gets the permissions of a plain `open` (0666 less the umask), not mkstemp's 0600."""
    if mode not in ("w", "wb"):
        raise ValueError(f"atomic_open writes with mode 'w' or 'wb', got {mode!r}")
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise MissingFolder(path, os.path.dirname(os.fspath(path)) or ".")
    try:
        fd, tmp = tempfile.mkstemp(dir=folder, prefix=TMP_PREFIX)
    except OSError as e:  # named after the caller's file, not the temporary one
        raise type(e)(e.errno, e.strerror, os.fspath(path)) from None
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, mode, newline=newline) if mode == "w" else os.fdopen(fd, mode) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def check_out_folder(path) -> None:
    """ValueError unless `path` is a folder or can be created as one: it must not be a file,
    and its nearest existing ancestor must be a writable folder. Creates nothing."""
    a = os.path.abspath(path)
    if os.path.exists(a) and not os.path.isdir(a):
        raise ValueError(f"output folder {path} exists and is not a folder")
    anc = a
    while not os.path.exists(anc):
        anc = os.path.dirname(anc)
    if not os.path.isdir(anc) or not os.access(anc, os.W_OK | os.X_OK):
        raise ValueError(f"output folder {path} is not writable ({anc} is not a writable folder)")


def strict(obj):
    """`obj` with every non-finite float made JSON: NaN -> None, +-inf -> "inf" / "-inf"
    (numpy scalars and arrays become Python numbers and lists; tuples lists)."""
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):  # numpy / JAX scalars and arrays
        return strict(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None if math.isnan(obj) else ("inf" if obj > 0 else "-inf")
    return obj


def dumps(obj, indent=1) -> str:
    """Strict JSON text of `obj` (`strict`), ending with a newline."""
    return json.dumps(strict(obj), indent=indent, allow_nan=False) + "\n"


def read_json(path, what: str = "file"):
    """The JSON document at `path`; ValueError in one line naming `what`, the file and the problem
    (unreadable; not JSON: a decoding error, an integer too long, nesting too deep)."""
    try:
        with open(path) as f:
            return json.load(f)
    except OSError as e:
        raise ValueError(f"cannot read {what} {path}: {e.strerror or e}") from None
    except (ValueError, RecursionError) as e:  # JSONDecodeError, UnicodeDecodeError, a too long integer
        raise ValueError(f"{what} {path} is not valid JSON: {e}") from None


def write_json(path, obj, indent=1) -> None:
    """`obj` as a strict JSON file (`strict`: no NaN or Infinity) at `path`, written atomically."""
    text = dumps(obj, indent)  # before the file is opened: an unserialisable object leaves nothing
    with atomic_open(path) as f:
        f.write(text)
