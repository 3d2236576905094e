"""The output-folder policy: `OutputFolder` (OUT.partial, its manifest, commit) and `check_output_file`."""
from __future__ import annotations

import json
import os
import shutil
from contextlib import contextmanager

from ..io import atomic_open
from .errors import UsageError

MANIFEST = ".dcaljax-output.json"  # {"program": PROG, "files": [relative paths it wrote]}
PARTIAL = ".partial"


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
