"""The output-folder policy: `OutputFolder` (OUT.partial, its manifest, commit) and `check_output_file`."""

from __future__ import annotations

import json
import os
import sys
from contextlib import contextmanager

from ..files.json_file import TMP_PREFIX, atomic_open, write_json
from .errors import UsageError

MANIFEST = ".dcaljax-output.json"  # {"program": PROG, "files": [relative paths it wrote]}
PARTIAL = ".partial"


def _writable_dir(path) -> bool:
    return os.path.isdir(path) and os.access(path, os.W_OK | os.X_OK)


def _nearest_existing(path) -> str:
    while not os.path.lexists(path):
        path = os.path.dirname(path)
    return path


def _no_link(path, what, given):
    """UsageError if `path` is a symbolic link: a program writes neither through one nor over one."""
    if os.path.islink(path):
        raise UsageError(
            f"{what} {given} is a symbolic link (to {os.readlink(path)}); the programs never write through "
            "or replace a link they did not make: name the file or folder itself"
        )


def check_output_file(
    path, overwrite: bool = False, what: str = "output file", prog: str | None = None, create_folder: bool = False
) -> str:
    """The absolute `path` of an output file written at the end; UsageError now if it is empty,
    a folder, a symbolic link (never written through or replaced), in a missing (unless
    `create_folder`: then its nearest existing folder must be writable, and the caller makes
    the missing ones, `make_folder`) or unwritable folder, or an existing file without
    `overwrite`. With `prog`, `overwrite` replaces only a file `prog` wrote: a JSON object whose
    "program" is `prog` (`written_by`), which is how the programs mark the JSON files they write."""
    if not path or not str(path).strip():
        raise UsageError(f"{what} is empty")
    a = os.path.abspath(path)
    _no_link(a, what, path)
    if os.path.isdir(a) or str(path).endswith(os.sep):
        raise UsageError(f"{what} {path} is a folder; name a file")
    d = os.path.dirname(a)
    if not os.path.isdir(d) and not create_folder:
        raise UsageError(f"{what} {path}: folder {os.path.dirname(path) or '.'} does not exist")
    anc = _nearest_existing(d)
    if not _writable_dir(anc):
        where = (os.path.dirname(path) or ".") if anc == d else anc
        raise UsageError(f"{what} {path}: folder {where} is not {'writable' if os.path.isdir(anc) else 'a folder'}")
    if os.path.lexists(a):
        if not overwrite:
            raise UsageError(
                f"{what} {path} exists; pass --overwrite to replace it"
                + (f" (only a file written by {prog})" if prog else "")
            )
        if prog is not None and written_by(a) != prog:
            other = written_by(a)
            raise UsageError(
                f"--overwrite refused: {what} {path} was not written by {prog} "
                + (f"(it was written by {other})" if other else '(no "program" entry of it)')
                + "; move it away or name another file"
            )
    return a


def make_folder(path) -> None:
    """The folder of output file `path` and those above it that are missing (`check_output_file`
    with create_folder checked that they can be made)."""
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)


def written_by(path) -> str | None:
    """The "program" of the JSON object in file `path` (None: unreadable, not JSON, unmarked)."""
    try:
        if os.path.islink(path) or not os.path.isfile(path) or os.path.getsize(path) > 1 << 26:
            return None
        with open(path) as f:
            doc = json.load(f)
    except (OSError, ValueError, RecursionError):
        return None
    return doc.get("program") if isinstance(doc, dict) and isinstance(doc.get("program"), str) else None


def _manifest(folder):
    """The manifest of `folder` if it is a readable one, else None."""
    try:
        with open(os.path.join(folder, MANIFEST)) as f:
            m = json.load(f)
    except (OSError, ValueError, RecursionError):
        return None
    ok = (
        isinstance(m, dict)
        and isinstance(m.get("program"), str)
        and isinstance(m.get("files"), list)
        and all(isinstance(x, str) and check_name(x) for x in m["files"])
    )
    return m if ok else None


def _contents(folder):
    """Every file, link and folder below `folder`, as relative paths (folders end with "/")."""
    out = []
    for root, dirs, files in os.walk(folder):
        out += [os.path.relpath(os.path.join(root, f), folder) for f in files]
        for d in dirs:
            p = os.path.join(root, d)
            out.append(os.path.relpath(p, folder) + ("" if os.path.islink(p) else "/"))
    return sorted(out)


def _expected(files) -> set:
    """The manifest's files and every folder above them ("/"-terminated), the manifest itself."""
    out = {MANIFEST}
    for f in files:
        out.add(f)
        d = os.path.dirname(f)
        while d:
            out.add(d + "/")
            d = os.path.dirname(d)
    return out


def foreign(folder, prog, ignore=lambda f: False) -> list | None:
    """What in `folder` program `prog` did not write (files, links and folders ("/"-terminated)
    holding none of its files, as relative paths; [] when nothing), or None when it has no
    readable manifest of `prog`'s. ignore(f): entries to leave out (an interrupted write)."""
    m = _manifest(folder)
    if m is None or m["program"] != prog:
        return None
    return [f for f in _contents(folder) if f not in _expected(m["files"]) and not ignore(f)]


def _remove_own(folder, files) -> list:
    """Remove the listed `files` of `folder`, its manifest and its atomic-write leftovers, then
    the folders left empty (the top one included); returns what was kept (not ours)."""
    for f in [*files, MANIFEST]:
        p = os.path.join(folder, f)
        if os.path.lexists(p) and not os.path.isdir(p):
            os.unlink(p)
    for root, dirs, names in os.walk(folder, topdown=False):
        for n in names:
            if n.startswith(TMP_PREFIX):
                os.unlink(os.path.join(root, n))
        for d in dirs:
            p = os.path.join(root, d)
            if not os.path.islink(p) and (os.path.relpath(p, folder) + "/") in _expected(files) and not os.listdir(p):
                os.rmdir(p)
    left = _contents(folder)
    if not left:
        os.rmdir(folder)
    return left


class OutputFolder:
    """The output folder of one run of program `prog` (see the `dcaljax.cli` docstring)."""

    def __init__(
        self,
        path,
        prog: str,
        *,
        overwrite: bool = False,
        resume: bool = False,
        resumable: bool = False,
        option: str = "--out",
    ):
        if not path or not str(path).strip():
            raise UsageError(f"{option} is empty; name an output folder")
        self.given, self.prog, self.overwrite, self.resume, self.option = str(path), prog, overwrite, resume, option
        _no_link(os.path.normpath(os.path.abspath(path)), option, path)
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
        _no_link(self.partial, "the run's work folder", self.partial)
        if resume:
            if not os.path.isdir(self.partial) and not self.finished():
                raise UsageError(f"--resume {path}: no unfinished run there ({self.partial} does not exist)")
            if os.path.isdir(self.partial):
                m = self._own(self.partial, "--resume")
                self._files = list(m["files"])
                self.overwrite = m.get("overwrite") is True  # the run was started with --overwrite
                self._check_target("--resume", resumed=True)
            return
        if os.path.lexists(self.partial):
            if not overwrite:
                how = f"continue it with --resume {path}, or " if resumable else ""
                raise UsageError(f"an interrupted run left {self.partial}; {how}pass --overwrite to start again")
            self._own(self.partial, "--overwrite")
        self._check_target(option)

    def _check_target(self, option, resumed=False):
        """UsageError now unless PATH is missing, empty, or (with overwrite) this program's alone."""
        if os.path.isdir(self.path) and os.listdir(self.path):
            if not self.overwrite:
                if resumed:
                    raise UsageError(
                        f"--resume {self.given}: {self.given} is not empty, so the results could not be "
                        "moved there; move its contents away first"
                    )
                raise UsageError(
                    f"{option} {self.given} exists and is not empty; name a new folder, or pass "
                    f"--overwrite to replace it (only a folder written by {self.prog})"
                )
            self._own(self.path, "--overwrite")

    def _own(self, folder, why) -> dict:
        """The manifest of `folder`; UsageError unless this program wrote it and it holds nothing
        else (no other file, no folder of the user's, empty or not)."""
        m = _manifest(folder)
        if m is None or m["program"] != self.prog:
            whose = f"it was written by {m['program']}" if m is not None else f"no {MANIFEST} of it"
            raise UsageError(
                f"{why} refused: {folder} was not written by {self.prog} ({whose}); move it away or name another folder"
            )
        tmp = lambda f: folder == self.partial and os.path.basename(f).startswith(TMP_PREFIX)  # an interrupted write
        other = foreign(folder, self.prog, tmp)
        if other:
            more = f" and {len(other) - 3} more" if len(other) > 3 else ""
            raise UsageError(
                f"{why} refused: {folder} holds files or folders {self.prog} did not write "
                f"({', '.join(other[:3])}{more}); move them away first"
            )
        return m

    def finished(self) -> bool:
        """True when PATH holds a finished run of this program (its manifest)."""
        m = _manifest(self.path) if os.path.isdir(self.path) else None
        return m is not None and m["program"] == self.prog

    def begin(self) -> str:
        """Create PATH.partial (removing an old one of this program when `overwrite`; kept when
        resuming) with its manifest; return its path."""
        if os.path.isdir(self.partial) and self.overwrite and not self.resume:
            left = _remove_own(self.partial, self._own(self.partial, "--overwrite")["files"])
            if left:
                raise UsageError(
                    f"--overwrite refused: {self.partial} holds files {self.prog} did not write "
                    f"({', '.join(left[:3])}); move them away first"
                )
        os.makedirs(self.partial, exist_ok=True)
        self._save_manifest()
        return self.partial

    def _save_manifest(self):
        write_json(
            os.path.join(self.partial, MANIFEST),
            {"program": self.prog, "files": sorted(set(self._files)), "overwrite": bool(self.overwrite)},
        )

    def path_of(self, name) -> str:
        """The path of file `name` (relative, '/'-separated) inside PATH.partial, recorded in
        the manifest; its folders are created."""
        rel = os.path.normpath(name)
        if not check_name(name):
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
        """`obj` as strict JSON (`dcaljax.files.json_file.write_json`) in file `name` of PATH.partial."""
        write_json(self.path_of(name), obj, indent=indent)
        return os.path.join(self.partial, os.path.normpath(name))

    def forget(self, name):
        """Remove file or folder `name` of PATH.partial and its manifest entries (e.g. resume
        state): only the files this program wrote there, then the folders they leave empty."""
        rel = os.path.normpath(name)
        mine = [f for f in self._files if f == rel or f.startswith(rel + os.sep)]
        for f in mine:
            p = os.path.join(self.partial, f)
            if os.path.lexists(p) and not os.path.isdir(p):
                os.unlink(p)
        d = os.path.join(self.partial, rel)
        for root, _, _ in sorted(os.walk(d), reverse=True) if os.path.isdir(d) and not os.path.islink(d) else ():
            if not os.listdir(root):
                os.rmdir(root)
        self._files = [f for f in self._files if f not in mine]
        self._save_manifest()

    def commit(self) -> str:
        """Rename PATH.partial to PATH. An old PATH is replaced only if it is still empty or
        this program's alone (checked again now); UsageError otherwise, the work kept. Of the
        old PATH only the files its manifest lists are removed."""
        self._files = [f for f in self._files if os.path.lexists(os.path.join(self.partial, f))]
        self._save_manifest()
        for root, _, names in os.walk(self.partial):  # what a killed earlier process left of an atomic write
            for n in names:
                if n.startswith(TMP_PREFIX):
                    os.unlink(os.path.join(root, n))
        if os.path.isdir(self.path):
            if os.listdir(self.path):
                if not self.overwrite:
                    raise UsageError(f"{self.given} was filled during the run; the results are in {self.partial}")
                old_files = self._own(self.path, "--overwrite")["files"]
                old, k = f"{self.path}.old-{os.getpid()}", 0
                while os.path.lexists(old):
                    old, k = f"{self.path}.old-{os.getpid()}-{k}", k + 1
                os.rename(self.path, old)
                os.rename(self.partial, self.path)
                left = _remove_own(old, old_files)
                if left:  # filled between the check and the move: kept, named
                    print(
                        f"{self.prog}: kept {old}: it holds files {self.prog} did not write ({', '.join(left[:3])})",
                        file=sys.stderr,
                    )
                return self.path
            os.rmdir(self.path)
        os.rename(self.partial, self.path)
        return self.path


def check_name(name) -> bool:
    """Whether `name` is a file name inside an output folder (relative, not above it, not the manifest)."""
    rel = os.path.normpath(str(name))
    return bool(str(name).strip()) and not (
        rel == "." or rel == ".." or rel.startswith(".." + os.sep) or os.path.isabs(rel) or rel == MANIFEST
    )
