"""Every process of a multi-process run meets at the coordinator's address before JAX's
distributed runtime starts, within a timeout: XLA's runtime, left to find a missing process
itself, waits 300 s and then aborts the process with a C++ stack trace (SIGABRT).

Process 0 listens on the coordinator's port; each other process connects (retrying while
process 0 starts) and says `dcaljax-rendezvous ID N DIGEST`; when all N - 1 have come, process 0
answers `go` to each and closes the port, which XLA's coordination service then opens. DIGEST is
a digest of the options of the work (a study's seed, horizon, ranges, gains...): when a process's
differs from process 0's, process 0 answers `differ` to every process instead and every process
refuses in one line, rather than pairing one process's conditions with another's results."""

from __future__ import annotations

import os
import socket
import time

from .errors import UsageError

HELLO = b"dcaljax-rendezvous"
TIMEOUT = 28.0  # seconds from the process's start: a refusal within 30 s
MIN_WAIT = 10.0  # but at least this long from the call (a slow start still waits for the others)


def _age() -> float:
    """Seconds since this process started (Linux: /proc; elsewhere 0)."""
    try:
        with open("/proc/self/stat") as f:
            start = int(f.read().rsplit(")", 1)[1].split()[19]) / os.sysconf("SC_CLK_TCK")
        with open("/proc/uptime") as f:
            return max(0.0, float(f.read().split()[0]) - start)
    except (OSError, ValueError, IndexError):
        return 0.0


def _split(address):
    host, _, port = address.rpartition(":")
    return host.strip("[]"), int(port)


def rendezvous(
    address: str, num_processes: int, process_id: int, timeout: float | None = None, digest: str = "-"
) -> None:
    """Return once every process of the run has reached the coordinator with the same `digest`
    (a word: a digest of the options every process must share); UsageError otherwise (port
    taken, unknown host, no coordinator, a process missing, another digest) within `timeout`
    seconds (default: TIMEOUT after the process started, at least MIN_WAIT from now)."""
    if timeout is None:
        timeout = max(MIN_WAIT, TIMEOUT - _age())
    if not digest or len(digest.split()) != 1:
        raise ValueError(f"rendezvous: the digest must be one word, got {digest!r}")
    if num_processes > 1:
        run = _serve if process_id == 0 else _join
        run(address, num_processes, process_id, time.monotonic() + timeout, digest.encode())


def _differ(address, peers, digest):
    """Answer `differ` to every peer when one's digest is not process 0's; UsageError then."""
    other = sorted(pid for pid, (_, d) in peers.items() if d != digest)
    if not other:
        return
    for c, _ in peers.values():
        c.sendall(b"differ\n")
    raise UsageError(
        f"--coordinator {address}: process(es) {', '.join(map(str, other))} of {len(peers) + 1} were started with "
        "other options of the work than process 0 (seed, horizon, ranges, gains, ...); start every process "
        "with the same options, each with its own --process-id"
    )


def _serve(address, n, _, end, digest):
    host, port = _split(address)
    with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            s.bind(("", port))
        except OSError as e:
            raise UsageError(
                f"--coordinator {address}: port {port} cannot be opened on this machine "
                f"({e.strerror or e}); choose another port"
            ) from None
        s.listen(n)
        peers = {}
        try:
            while len(peers) < n - 1:
                left = end - time.monotonic()
                if left <= 0:
                    missing = sorted(set(range(1, n)) - set(peers))
                    raise UsageError(
                        f"--coordinator {address}: process(es) {', '.join(map(str, missing))} of {n} "
                        f"did not join within {TIMEOUT:.0f} s of the start; start every process with "
                        "the same --coordinator and --num-processes, each with its own --process-id"
                    )
                s.settimeout(left)
                try:
                    c, _addr = s.accept()
                except socket.timeout:
                    continue
                c.settimeout(max(0.1, min(5.0, end - time.monotonic())))
                try:
                    words = c.recv(256).split()
                except OSError:
                    c.close()
                    continue
                ok = len(words) == 4 and words[0] == HELLO and words[1].isdigit() and words[2] == str(n).encode()
                pid = int(words[1]) if ok else -1
                if not ok or not 0 < pid < n or pid in peers:
                    c.close()  # not one of ours, or a repeated id: that process is refused (its own message)
                    continue
                peers[pid] = (c, words[3])
            _differ(address, peers, digest)
            for c, _ in peers.values():
                c.sendall(b"go\n")
        finally:
            for c, _ in peers.values():
                c.close()


def _join(address, n, pid, end, digest):
    host, port = _split(address)
    last = "connection refused"
    while time.monotonic() < end:
        try:
            with socket.create_connection((host, port), timeout=max(0.1, min(5.0, end - time.monotonic()))) as c:
                c.sendall(HELLO + f" {pid} {n} ".encode() + digest + b"\n")
                c.settimeout(max(0.1, end - time.monotonic()))
                answer = c.recv(16)
                if answer.startswith(b"go"):
                    return
                if answer.startswith(b"differ"):
                    raise UsageError(
                        f"--coordinator {address}: this process (--process-id {pid}) was started with other "
                        "options of the work than process 0 (seed, horizon, ranges, gains, ...); start every "
                        "process with the same options"
                    )
                last = "the coordinator refused this process (another --num-processes, or --process-id taken)"
        except socket.gaierror as e:
            raise UsageError(f"--coordinator {address}: unknown host {host} ({e.strerror or e})") from None
        except OSError as e:
            last = e.strerror or str(e)
        time.sleep(0.3)
    raise UsageError(
        f"--coordinator {address}: the run did not gather within {TIMEOUT:.0f} s of the start "
        f"({last}); start process 0 there with the same --num-processes, or check the address"
    )
