"""Errors and signals of a program: `UsageError` (exit 2), `Interrupted` (130), `Stop`, `run_main`."""

from __future__ import annotations

import os
import signal
import sys


class UsageError(ValueError):
    """Bad command-line input or a damaged input file: exit 2, one line on stderr."""


class Interrupted(Exception):
    """Raised at a safe point after Ctrl-C / SIGTERM; its message says how to continue.
    `signum`: the signal (the exit status is 128 + signum: 130 for SIGINT, 143 for SIGTERM)."""

    def __init__(self, hint: str = "", signum: int = signal.SIGINT):
        super().__init__(hint)
        self.signum = int(signum)


SIGNALS = (signal.SIGINT, signal.SIGTERM)


def _install(handler) -> dict:
    """Install `handler` for SIGINT and SIGTERM; the previous handlers (none outside the main thread)."""
    try:
        return {s: signal.signal(s, handler) for s in SIGNALS}
    except ValueError:  # not the main thread: signals are not ours to handle
        return {}


def _restore(old: dict) -> None:
    for s, h in old.items():
        signal.signal(s, h if h is not None else signal.SIG_DFL)


class Stop:
    """Context manager: SIGINT / SIGTERM set `requested` (first one) or end the process at once
    with exit 128 + signum (second one); the program stops at its next `check`."""

    def __init__(self, prog: str):
        self.prog, self.requested, self.signum, self._old = prog, False, int(signal.SIGINT), {}

    def _handle(self, signum, frame):
        if self.requested:
            os.write(2, f"{self.prog}: interrupted again; quitting now\n".encode())
            os._exit(128 + signum)
        self.requested, self.signum = True, signum
        os.write(
            2,
            f"{self.prog}: interrupt received; stopping at the next safe point "
            "(press Ctrl-C again to quit at once)\n".encode(),
        )

    def __enter__(self):
        self._old = _install(self._handle)
        return self

    def __exit__(self, *exc):
        _restore(self._old)
        return False

    def check(self, hint: str):
        """Raise Interrupted(hint) if a stop was requested."""
        if self.requested:
            raise Interrupted(hint, self.signum)


def _quit_early(prog):
    """The handler outside a `Stop` block: nothing is being saved, so end now (no traceback
    from inside an import or a JAX callback), exit 128 + signum."""

    def handle(signum, frame):
        os.write(2, f"{prog}: interrupted before any work was saved\n".encode())
        os._exit(128 + signum)

    return handle


def _quit_exiting(prog):
    """The handler once the program has returned: the interpreter's exit (JAX's exit handlers
    among others) runs Python code that a KeyboardInterrupt would interrupt with a traceback."""

    def handle(signum, frame):
        os.write(2, f"{prog}: interrupted while exiting; quitting now\n".encode())
        os._exit(128 + signum)

    return handle


def quit_on_signal(prog: str) -> dict:
    """Until a `Stop` block or `run_main` takes over, SIGINT / SIGTERM end the process at once
    (exit 130 / 143, one line): for a program's first moments, before it imports JAX. Returns
    the previous handlers."""
    return _install(_quit_early(prog))


def _one_line(e) -> str:
    return " ".join(str(e).split())


def run_main(prog: str, fn, argv=None) -> int:
    """fn(argv) -> exit code, with UsageError / ValueError -> 2, OSError or MemoryError -> 1,
    Interrupted -> 128 + signum, each as one line on stderr. SIGINT / SIGTERM outside a `Stop`
    block end the process at once with 130 / 143 (nothing is saved there). A program's module
    imports JAX only inside `fn`, after this handler is in place. With argv None (the process's
    own command line: the program is the process) the signals keep ending the process at once
    after fn returns, through the interpreter's exit: a second Ctrl-C there (JAX's exit handlers)
    quits without a KeyboardInterrupt traceback. A caller passing argv gets its handlers back."""
    old = quit_on_signal(prog)
    try:
        return int(fn(argv) or 0)
    except Interrupted as e:
        sys.stderr.write(f"{prog}: interrupted; {e}\n")
        return 128 + e.signum
    except KeyboardInterrupt:
        sys.stderr.write(f"{prog}: interrupted before any work was saved\n")
        return 130
    except ValueError as e:
        sys.stderr.write(f"{prog}: error: {_one_line(e)}\n")
        return 2
    except MemoryError:
        sys.stderr.write(f"{prog}: error: out of memory; ask for less work (fewer runs, a smaller chunk)\n")
        return 1
    except OSError as e:
        where = f" {e.filename}" if e.filename else ""
        sys.stderr.write(f"{prog}: error: cannot write the output{where}: {e.strerror or e}\n")
        return 1
    except Exception as e:  # noqa: BLE001 -- XLA's own errors (XlaRuntimeError) have no common type
        if type(e).__name__ != "XlaRuntimeError" or "RESOURCE_EXHAUSTED" not in str(e):
            raise
        sys.stderr.write(
            f"{prog}: error: out of memory ({_one_line(e)[:160]}); ask for less work (fewer runs, a smaller chunk)\n"
        )
        return 1
    finally:
        if argv is None:
            _install(_quit_exiting(prog))
        else:
            _restore(old)
