"""A Monte Carlo study run by 2 processes on JAX's distributed runtime (127.0.0.1, 1 device
each) equals the same study in one process on 2 devices; only process 0 writes. Bad
multi-process options are one line and exit 2, before any work.

The processes run in separate folders (so that what each writes can be told apart, as on hosts
without a shared disk) and import the package through PYTHONPATH.
"""

import json
import os
import socket
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STUDY = [
    "-m",
    "dcaljax.cli.montecarlo",
    "--n",
    "8",
    "--chunk",
    "4",
    "--n-steps",
    "300",
    "--seed",
    "2",
    "--controllers",
    "dcal,rdcal_ag",
    "--no-plots",
    "--out",
    "mc",
]
TIMEOUT = 900  # s for the whole group (compilation on a loaded 2-core machine)


def _env():
    env = {k: v for k, v in os.environ.items() if not k.startswith(("SLURM_", "OMPI_", "PMI_", "JAX_COORDINATOR"))}
    env["PYTHONPATH"] = os.pathsep.join([ROOT] + [p for p in [os.environ.get("PYTHONPATH")] if p])
    return env


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _group(commands, tmp_path):
    """Run {name: (cwd, args)} at once; {name: (returncode, stdout, stderr)}. Every process is
    killed when one fails or the group outlives TIMEOUT (a lone process of a distributed run
    would wait for its peer), and the failure shows what each printed."""
    procs, logs = {}, {}
    try:
        for name, (cwd, args) in commands.items():
            cwd.mkdir(parents=True, exist_ok=True)
            logs[name] = (open(tmp_path / f"{name}.out", "w+"), open(tmp_path / f"{name}.err", "w+"))
            procs[name] = subprocess.Popen(
                [sys.executable, *args], cwd=cwd, env=_env(), stdout=logs[name][0], stderr=logs[name][1], text=True
            )
        end = time.monotonic() + TIMEOUT
        while any(p.poll() is None for p in procs.values()):
            if time.monotonic() > end or any(p.returncode not in (None, 0) for p in procs.values()):
                break
            time.sleep(0.5)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
            p.wait()
    out = {}
    for name, (o, e) in logs.items():
        o.seek(0), e.seek(0)
        out[name] = (procs[name].returncode, o.read(), e.read())
        o.close(), e.close()
    report = "\n".join(f"--- {k}: exit {rc}\n{so[-1500:]}\n{se[-3000:]}" for k, (rc, so, se) in out.items())
    assert all(rc == 0 for rc, _, _ in out.values()), report
    return out


def _results(folder):
    r = json.loads((folder / "results.json").read_text())
    r.pop("timing")
    return r


@pytest.mark.slow
def test_two_processes_equal_one(tmp_path):
    addr = f"127.0.0.1:{_free_port()}"
    dist = ["--devices", "1", "--coordinator", addr, "--num-processes", "2"]
    out = _group(
        {
            "p0": (tmp_path / "p0", STUDY + dist + ["--process-id", "0"]),
            "p1": (tmp_path / "p1", STUDY + dist + ["--process-id", "1"]),
            "one": (tmp_path / "one", STUDY + ["--devices", "2"]),
        },
        tmp_path,
    )
    two, one = _results(tmp_path / "p0" / "mc"), _results(tmp_path / "one" / "mc")
    assert (two["config"]["devices"], two["config"]["processes"]) == (2, 2)
    assert (one["config"]["devices"], one["config"]["processes"]) == (2, 1)
    assert (two["provenance"]["processes"], one["provenance"]["processes"]) == (2, 1)
    for r in (one, two):
        del r["config"]["processes"], r["provenance"]["processes"]
    # the same per-device programs on the same runs: equal to the last bit, every statistic
    assert two == one
    assert (tmp_path / "p0" / "mc" / "samples.csv").read_bytes() == (
        tmp_path / "one" / "mc" / "samples.csv"
    ).read_bytes()
    assert two["summary"]["rdcal_ag"]["n_runs"] == 8 and two["summary"]["rdcal_ag"]["rmse_cartesian_mm"]["mean"] > 0
    # only process 0 wrote anything; process 1 says so
    assert os.listdir(tmp_path / "p1") == [], os.listdir(tmp_path / "p1")
    assert "process 1 of 2" in out["p1"][1] and "wrote mc (2 processes, 2 devices)" in out["p0"][1]
    assert "[rdcal_ag] 8/8 runs" in out["p0"][2] and "runs/s" not in out["p1"][2]


@pytest.mark.slow
@pytest.mark.parametrize(
    "change",
    [
        ["--seed", "3"],  # each process would draw other conditions
        ["--n-steps", "200"],
        ["--a-max-g", "4.2", "6"],
        ["--gains", "{gains}"],  # the same law, other gains
    ],
)
def test_processes_started_with_other_study_options_all_refuse(tmp_path, change):
    """Issue 31: processes of one study started with different options (seed, horizon, ranges,
    gains) all exited 0 and the results paired process 0's conditions with process 1's RMSEs.
    The study's digest is compared at the rendezvous: every process refuses in one line, exit 2,
    nothing written."""
    import dcaljax as dj

    gains = tmp_path / "g.json"
    dj.save_gains(gains, "dcal", {**dj.paper_gains("dcal"), "K": 123.0})
    addr = f"127.0.0.1:{_free_port()}"
    dist = ["--devices", "1", "--coordinator", addr, "--num-processes", "2"]
    procs = {}
    for i, extra in ((0, []), (1, [a.format(gains=gains) for a in change])):
        (tmp_path / f"p{i}").mkdir()
        procs[i] = subprocess.Popen(
            [sys.executable, *STUDY, *dist, "--process-id", str(i), *extra],
            cwd=tmp_path / f"p{i}",
            env=_env(),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
    out = {i: p.communicate(timeout=300) for i, p in procs.items()}
    for i, p in procs.items():
        err = out[i][1].strip().splitlines()
        assert p.returncode == 2 and len(err) == 1 and "other options" in err[0], (i, p.returncode, out[i][1][-2000:])
        assert os.listdir(tmp_path / f"p{i}") == []


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--num-processes", "2"], "needs --coordinator and --process-id"),
        (["--coordinator", "127.0.0.1:1234", "--process-id", "0"], "needs --num-processes"),
        (["--coordinator", "127.0.0.1:1234", "--num-processes", "2", "--process-id", "2"], "out of range"),
        (["--coordinator", "127.0.0.1", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
        (["--coordinator", "127.0.0.1:99999", "--num-processes", "2", "--process-id", "0"], "HOST:PORT"),
        (["--num-processes", "0"], "positive"),
        (["--distributed", "--coordinator", "127.0.0.1:1234"], "detects the cluster itself"),
        (["--distributed"], "did not start"),  # no cluster here to detect
        (["--coordinator", "no.such.host.invalid:1234", "--num-processes", "2", "--process-id", "1"], "unknown host"),
        (["--coordinator", "127.0.0.1:{taken}", "--num-processes", "2", "--process-id", "0"], "cannot be opened"),
    ],
)
@pytest.mark.slow
def test_bad_multiprocess_options(tmp_path, args, msg):
    taken = socket.socket()  # a port in use: process 0 could not start the coordinator there
    taken.bind(("", 0))
    taken.listen()
    args = [a.format(taken=taken.getsockname()[1]) for a in args]
    with taken:
        p = subprocess.run(
            [sys.executable, "-m", "dcaljax.cli.montecarlo", "--n", "2", "--out", str(tmp_path / "o"), *args],
            cwd=ROOT,
            env=_env(),
            capture_output=True,
            text=True,
            timeout=300,
        )
    assert p.returncode == 2, (p.returncode, p.stderr[-2000:])
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr
    assert msg in p.stderr, p.stderr
    assert not os.listdir(tmp_path)
