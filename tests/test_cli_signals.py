"""What a new user breaks (issue 23): signals at every moment, hangs at the coordinator and
tracebacks for bad input. The subprocess tests are few and short (a signal or a refusal
before any computation)."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

import dcaljax as dj
from dcaljax import cli

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _strict_load(path):
    """JSON that a strict reader accepts (no NaN / Infinity)."""

    def refuse(c):
        raise ValueError(f"non-standard JSON constant {c}")

    with open(path) as f:
        return json.load(f, parse_constant=refuse)


# --------------------------------------------------------------------------- signals


def _started(pid) -> bool:
    """Whether process `pid` runs the program's own code: it has begun loading NumPy's C code
    (the program imports NumPy and JAX only after run_main's handler is in place). Python's own
    start-up comes before any line of the program and can outlast 0.3 s on a loaded machine."""
    try:
        with open(f"/proc/{pid}/maps") as f:
            return "numpy" in f.read()
    except OSError:
        return False


def _signal_at(args, sig, delay):
    """Send `sig` `delay` seconds after the program's code started (`_started`): inside its
    imports of NumPy / JAX for 0.3 s, around the backend's start for 1 s."""
    p = subprocess.Popen([sys.executable, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    while not _started(p.pid) and p.poll() is None:
        time.sleep(0.01)
    time.sleep(delay)
    p.send_signal(sig)
    _, err = p.communicate(timeout=300)
    return p.returncode, err


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc to see the program start")
@pytest.mark.parametrize(
    "module, sig, delay, code",
    [
        ("dcaljax.cli.montecarlo", signal.SIGINT, 0.3, 130),
        ("dcaljax.cli.montecarlo", signal.SIGINT, 1.0, 130),
        ("dcaljax.cli.montecarlo", signal.SIGTERM, 1.0, 143),
        ("benchmarks.ablations", signal.SIGINT, 0.3, 130),
    ],
)
@pytest.mark.slow
def test_early_signal_exits_at_once_without_traceback(tmp_path, module, sig, delay, code):
    rc, err = _signal_at(
        ["-m", module, *(["--n", "4", "--out", str(tmp_path / "o")] if "montecarlo" in module else [])], sig, delay
    )
    assert rc == code, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert not (tmp_path / "o").exists()


def test_sigterm_at_a_safe_point_exits_143(capsys):
    def fn(argv):
        with cli.Stop("p") as stop:
            os.kill(os.getpid(), signal.SIGTERM)
            stop.check("continue later")

    assert cli.run_main("p", fn, []) == 143  # argv given: an in-process caller gets its handlers back
    assert "continue later" in capsys.readouterr().err


SECOND_CTRL_C = r"""
import atexit, os, signal, sys, time
from dcaljax import cli

def fn(argv):
    atexit.register(time.sleep, 4)  # an exit handler that takes time, as JAX's do
    with cli.Stop("p") as stop:
        os.kill(os.getpid(), signal.SIGINT)  # the first Ctrl-C: stop at the next safe point
        print("stopping", flush=True)
        stop.check("continue later")

sys.exit(cli.run_main("p", fn))
"""


@pytest.mark.parametrize("case", ["stopped", "finished"])
def test_a_second_ctrl_c_while_exiting_prints_no_traceback(case):
    """Issue 31: after the first Ctrl-C stopped the program (or after it finished), a second
    one during the interpreter's exit printed a KeyboardInterrupt traceback from JAX's exit
    handlers. It quits at once, one line, exit 130."""
    code = SECOND_CTRL_C if case == "stopped" else SECOND_CTRL_C.replace("os.kill(os.getpid(), signal.SIGINT)", "")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([ROOT, os.environ.get("PYTHONPATH", "")])}
    p = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
    )
    assert p.stdout.readline().strip() == "stopping"
    time.sleep(1.0)  # the program has returned: its exit handler sleeps
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=60)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err and "Exception ignored" not in err, err
    assert p.returncode == 130 and time.monotonic() - t0 < 2, (p.returncode, err)


@pytest.mark.slow
def test_montecarlo_signal_during_the_final_write(tmp_path, monkeypatch, capsys):
    """SIGINT while the results are written: the run finishes, every file complete, strict JSON
    with the versions of the provenance."""
    commit = cli.OutputFolder.commit

    def interrupted_commit(self):
        os.kill(os.getpid(), signal.SIGINT)
        return commit(self)

    monkeypatch.setattr(cli.OutputFolder, "commit", interrupted_commit)
    from dcaljax.cli.montecarlo import main

    rc = main(
        [
            "--n",
            "2",
            "--chunk",
            "2",
            "--n-steps",
            "30",
            "--controllers",
            "dcal",
            "--no-plots",
            "--devices",
            "1",
            "--hw",
            "--joint-stiffness",
            "inf",
            "inf",
            "--out",
            str(tmp_path / "o"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 0 and "after the last safe point" in err, err
    r = _strict_load(tmp_path / "o" / "results.json")
    assert r["config"]["ranges"]["joint_stiffness"] == ["inf", "inf"]
    prov = r["provenance"]
    assert prov["dcaljax"] == dj.__version__ and prov["jax"] and prov["jaxlib"] and prov["numpy"] == np.__version__
    assert prov["config"]["n"] == 2 and prov["devices"] >= 1
    assert (tmp_path / "o" / "samples.csv").read_text().count("\n") == 3


# ----------------------------------------------------------------------------- hangs


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_closed_coordinator_port_and_missing_peer_are_refused():
    from dcaljax.cli.rendezvous import rendezvous

    addr = f"127.0.0.1:{_free_port()}"
    with pytest.raises(cli.UsageError, match="did not gather"):
        rendezvous(addr, 2, 1, timeout=1.0)  # nobody listens there
    with pytest.raises(cli.UsageError, match="process\\(es\\) 1 of 2 did not join"):
        rendezvous(addr, 2, 0, timeout=1.0)  # process 0 alone


def test_rendezvous_gathers_every_process():
    from dcaljax.cli.rendezvous import rendezvous

    addr, errors = f"127.0.0.1:{_free_port()}", []
    peers = [threading.Thread(target=lambda i=i: errors.append(rendezvous(addr, 3, i, timeout=20))) for i in (1, 2)]
    for t in peers:
        t.start()
    rendezvous(addr, 3, 0, timeout=20)
    for t in peers:
        t.join()
    assert errors == [None, None]


def test_rendezvous_refuses_every_process_when_a_digest_differs():
    """Issue 31: the processes of one run must agree on the work's options; one digest apart,
    every process gets a UsageError (none goes on to pair its results with another's)."""
    from dcaljax.cli.rendezvous import rendezvous

    addr, errors = f"127.0.0.1:{_free_port()}", {}

    def peer(i, digest):
        try:
            rendezvous(addr, 3, i, timeout=20, digest=digest)
        except cli.UsageError as e:
            errors[i] = str(e)

    peers = [threading.Thread(target=peer, args=(i, d)) for i, d in ((1, "abc"), (2, "xyz"))]
    for t in peers:
        t.start()
    peer(0, "abc")
    for t in peers:
        t.join()
    assert sorted(errors) == [0, 1, 2], errors
    assert "process(es) 2 of 3" in errors[0] and all("other options" in e for e in errors.values()), errors


@pytest.mark.slow
def test_program_refuses_a_closed_coordinator_port(tmp_path):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "dcaljax.cli.montecarlo",
            "--n",
            "4",
            "--out",
            str(tmp_path / "o"),
            "--coordinator",
            f"127.0.0.1:{_free_port()}",
            "--num-processes",
            "2",
            "--process-id",
            "1",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=240,
    )
    assert r.returncode == 2 and "did not gather" in r.stderr and "Traceback" not in r.stderr, r.stderr


# ------------------------------------------------------------------------ tracebacks


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--n", "99999999999999999999"], "positive integer up to"),
        (["--seed", "9" * 30], "non-negative integer up to"),
        (["--tau-dist", "-1e-3", "1e-3", "--n", "0"], "--n"),
        (["--hw", "--joint-stiffness", "nan", "1"], "must be a number"),
    ],
)
def test_montecarlo_refuses_in_one_line(tmp_path, capsys, args, msg):
    from dcaljax.cli.montecarlo import main

    assert main([*args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert msg in err and len(err.strip().splitlines()) == 1, err


def test_negative_scientific_notation_is_a_value():
    p = cli.Parser()
    p.add_argument("--tau-dist", type=cli.finite_float, nargs=2)
    assert p.parse_args(["--tau-dist", "-1e-3", "1E-3"]).tau_dist == [-1e-3, 1e-3]
    with pytest.raises(cli.UsageError, match="must be finite"):
        p.parse_args(["--tau-dist", "-inf", "1"])


@pytest.mark.parametrize(
    "module, args, code, text",
    [
        ("ablations", ["--help"], 0, "usage: python -m benchmarks.ablations"),
        ("reference_numpy", ["--help"], 0, "usage: python -m benchmarks.reference_numpy"),
        ("gradients", ["--controller", "foo"], 2, "invalid choice: 'foo'"),
        ("throughput", ["--json", "missing/x.json"], 2, "does not exist"),
        ("compute_limit", ["--batch", "0"], 2, "positive integer"),
        ("roundoff", ["--json", "foreign.json", "--overwrite"], 2, "not written by"),
    ],
)
def test_benchmarks_command_lines(tmp_path, monkeypatch, capsys, module, args, code, text):
    import importlib

    monkeypatch.chdir(tmp_path)
    (tmp_path / "foreign.json").write_text('{"mine": true}')  # a results file of the user's: never replaced
    main = importlib.import_module(f"benchmarks.{module}").main
    try:
        rc = main(args)
    except SystemExit as e:  # --help
        rc = e.code
    out = capsys.readouterr()
    assert rc == code and text in out.out + out.err and "Traceback" not in out.err, out
    if code == 2:
        assert len(out.err.strip().splitlines()) == 1
    assert json.loads((tmp_path / "foreign.json").read_text()) == {"mine": True}
