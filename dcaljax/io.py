"""Atomic file writes, shared by the gains files and every output of the command-line tools.

    with atomic_open(path) as f: ...      # appears at `path` only when the block ends without error
    write_json(path, obj)                  # a JSON file, atomically
"""
from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager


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
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".tmp-")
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


def write_json(path, obj, indent=1) -> None:
    """`obj` as a JSON file at `path`, written atomically (`atomic_open`)."""
    with atomic_open(path) as f:
        json.dump(obj, f, indent=indent)
        f.write("\n")


