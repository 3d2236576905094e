"""`python -m tune.identify` as a user meets it (issue 31): a log the library wrote is enough, a
log given twice is refused, the results record their provenance, Ctrl-C stops the fit.

One short S1-hw log (the library's `save_log` with only what a user passes) and one short run
of the program are shared by the file's tests (module fixtures)."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import jax
import numpy as np
import pytest

from dcaljax.files import log_file

import dcaljax as dj
from dcaljax.studies.closed_loop import controller_inertia
from dcaljax.model.trajectory import pick_and_throw

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
N = 300
QUICK = ["--starts", "1", "--iters", "2", "--delays", "0,1", "--prefix", "150"]


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """A short DCAL run on S1-hw, written twice: by `dj.save_log(rollout, path, controller=,
    gains=, scenario=)` alone (no robot, no controller_I_arm, no seed), and with the header items
    `python -m dcaljax.cli.record` adds (`log`)."""
    rb, sc, g = dj.T3KR(), dj.scenario("S1-hw"), dj.paper_gains("dcal")
    roll = dj.simulate(rb, "dcal", g, sc, jax.random.key(4), pick_and_throw(sc.a_max, rb, n_steps=N))
    lib, full = (str(tmp_path_factory.mktemp(d) / "run.csv") for d in ("lib", "full"))
    dj.save_log(roll, lib, controller="dcal", gains=g, scenario=sc)
    I_hat = float(controller_inertia(rb, sc))
    dj.save_log(roll, full, controller="dcal", gains=g, scenario=sc, robot=rb, controller_I_arm=I_hat, seed=4)
    return lib, full


@pytest.fixture(scope="module")
def log(logs):
    return logs[1]


@pytest.fixture(scope="module")
def run(logs, tmp_path_factory):
    from tune.identify import main

    out = tmp_path_factory.mktemp("id") / "identified"
    return main(["--log", logs[0], "--out", str(out), *QUICK]), out


@pytest.mark.slow
def test_a_log_the_library_wrote_is_identified(run):
    """Issue 31: tune.identify refused dj.save_log's log ("the header lacks controller_I_arm")."""
    rc, out = run
    assert rc == 0 and (out / "scenario.json").is_file() and (out / "report.md").is_file()
    assert dj.load_scenario(str(out / "scenario.json")).delay_steps is not None


@pytest.mark.slow
def test_results_and_scenario_file_record_their_provenance(run):
    """Issue 31: results.json and scenario.json held no versions, commit or devices."""
    rc, out = run
    assert rc == 0
    for name in ("results.json", "scenario.json"):
        prov = json.loads((out / name).read_text())["provenance"]
        assert prov["dcaljax"] == dj.__version__ and prov["jax"] == jax.__version__ and prov["numpy"], name
        assert "commit" in prov and prov["devices"] >= 1 and prov["platform"] == "cpu", name
        assert prov["config"]["iters"] == 2 and prov["config"]["logs"], name


def _twice(log, tmp_path):
    """Ways to give one log twice: the same path, another spelling, a link, a copy."""
    d = os.path.dirname(log)
    link, copy = tmp_path / "link.csv", tmp_path / "copy.csv"
    os.symlink(log, link)
    shutil.copy(log, copy)
    shutil.copy(log_file.header_path(log), log_file.header_path(str(copy)))
    return {
        "same path": (log, log, "same file"),
        "another spelling": (log, os.path.join(d, ".", "..", os.path.basename(d), "run.csv"), "same file"),
        "a link": (log, str(link), "same file"),
        "a copy": (log, str(copy), "same content"),
    }


@pytest.mark.slow
def test_a_log_given_twice_is_refused(log, tmp_path, capsys):
    """Issue 31: --log A --log A fitted the log twice (residuals doubled, intervals narrowed by
    sqrt 2). Refused in one line, before any work, whatever the spelling."""
    from tune.identify import main

    for case, (a, b, msg) in _twice(log, tmp_path).items():
        out = tmp_path / case.replace(" ", "_")
        assert main(["--log", a, "--log", b, "--out", str(out), *QUICK]) == 2, case
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0] and "given twice" in err[0], (case, err)
        assert not out.exists() and not os.path.exists(str(out) + ".partial"), case


@pytest.mark.slow
def test_ctrl_c_during_the_fit_stops_within_seconds(log, tmp_path):
    """Issue 31: Ctrl-C during the fit printed "stopping at the next safe point", then ran the
    whole fit and exited 0. It stops within a rollout or a Jacobian (exit 130) and writes nothing
    (the fit is one piece: the hint says how to start it again)."""
    out = tmp_path / "o"
    args = ["--log", log, "--out", str(out), "--starts", "3", "--iters", "40", "--prefix", str(N)]
    p = subprocess.Popen(
        [sys.executable, "-m", "tune.identify", *args], cwd=ROOT, stderr=subprocess.PIPE, text=True, bufsize=1
    )
    err = []
    for line in p.stderr:  # the first progress line: the fit has started
        err.append(line)
        if "iteration 1" in line:
            break
    t0 = time.monotonic()
    p.send_signal(signal.SIGINT)
    err += p.stderr.readlines()
    p.wait(timeout=300)
    took = time.monotonic() - t0
    text = "".join(err)
    assert p.returncode == 130, text[-2000:]
    assert took < 10 and "Traceback" not in text and "start again with" in text, (took, text[-2000:])
    assert not out.exists() and not os.path.exists(str(out) + ".partial")
    assert sum("iteration" in s for s in err) < 5, text  # not the whole fit's 4 x 3 x 40 iterations


def test_the_fit_polls_should_stop_before_every_rollout():
    """The hook the program's Ctrl-C uses: once should_stop() is true, no rollout or Jacobian
    more is computed (a Jacobian of the whole logs costs seconds)."""
    from dcaljax.studies import identification as idf

    calls, flag = [], [False]

    def call(kind):
        calls.append(kind)
        flag[0] = len(calls) >= 3  # Ctrl-C during the third rollout or Jacobian

    f = lambda x: (call("f"), np.array([x[0] - 3.0, 10 * (x[1] - x[0] ** 2)]))[1]
    jac = lambda x: (call("J"), np.array([[1.0, 0.0], [-20 * x[0], 10.0]]))[1]
    with pytest.raises(idf.Stopped):
        idf.levenberg_marquardt(
            f, jac, np.zeros(2), -10 * np.ones(2), 10 * np.ones(2), iters=50, should_stop=lambda: flag[0]
        )
    assert calls == ["f", "J", "f"], calls  # the start, a Jacobian, a step: nothing after the stop


def test_report_warns_where_the_model_does_not_reproduce_the_logs():
    """A log of the MuJoCo robot left the residual at 12.9 x the noise floor and report.md said only
    the ratio; gains tuned on that model were worse on the robot than the default's (docs/RESULTS.md
    section 11). Beyond MISFIT x the floor the report says the model does not reproduce the logs."""
    from tune.identify_report import MISFIT, misfit_note

    assert misfit_note(1.43) == "" and misfit_note(MISFIT) == ""
    note = misfit_note(12.85)
    assert "does not reproduce these logs" in note and "judged on the robot" in note
