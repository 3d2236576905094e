"""Errors and signals of a program: `UsageError` (exit 2), `Interrupted` (130), `Stop`, `run_main`."""
from __future__ import annotations

import os
import signal
import sys


class UsageError(ValueError):
    """Bad command-line input or a damaged input file: exit 2, one line on stderr."""


class Interrupted(Exception):
    """Raised at a safe point after Ctrl-C / SIGTERM; its message says how to continue."""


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
