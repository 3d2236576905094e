"""The programs on the MuJoCo robot (--plant mujoco, tune.optimize --validate-mujoco): with the
paper's masses they give dcaljax's numbers, they say which robot ran, and bad combinations are
refused in one line before any work."""

import csv
import json
import os
import subprocess
import sys
from types import SimpleNamespace

import numpy as np
import pytest

import dcaljax as dj
from dcaljax.files.log_file import load_log
from dcaljax.tuning import deployability, families
from dcaljax.tuning.problem import Validation

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MC = [sys.executable, "-m", "dcaljax.cli.montecarlo", "--controllers", "dcal", "--n", "2", "--n-steps", "400"]


def _run(args):
    return subprocess.run(args, capture_output=True, text=True, cwd=ROOT, timeout=900)


def _samples(folder):
    with open(os.path.join(folder, "samples.csv")) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_montecarlo_on_the_mujoco_robot_with_paper_masses_gives_dcaljax_s(tmp_path):
    """The same draws on both plants: RMSE_Tc (true and measured) and RMSE_J to 1e-4 relative,
    results.json saying which plant ran. Without Coulomb friction: MuJoCo's dry friction is its
    own model (a friction-loss constraint, where dcaljax smooths the sign by tanh(qd / 0.01 rad/s)),
    which moves RMSE_Tc by 0.6 % at 0.2-0.5 N m and 2 % over the study's 0-5 N m (measured)."""
    ours, theirs = str(tmp_path / "dj"), str(tmp_path / "mj")
    for args, out in (([], ours), (["--plant", "mujoco", "--masses", "paper"], theirs)):
        p = _run([*MC, *args, "--coulomb", "0", "0", "--no-plots", "--out", out])
        assert p.returncode == 0, p.stderr[-2000:]
    a, b = _samples(ours), _samples(theirs)
    for col in ("dcal_rmse_cartesian_mm", "dcal_rmse_cartesian_measured_mm", "dcal_rmse_joint_deg"):
        np.testing.assert_allclose([float(r[col]) for r in b], [float(r[col]) for r in a], rtol=1e-4)
    cfg = json.load(open(os.path.join(theirs, "results.json")))["config"]
    assert cfg["plant"] == "mujoco" and cfg["masses"] == "paper"


def test_bad_plant_options_are_one_line(tmp_path):
    for args, msg in (
        (["--masses", "paper"], "--plant mujoco"),
        (
            ["--plant", "mujoco", "--coordinator", "localhost:1", "--num-processes", "2", "--process-id", "0"],
            "one process",
        ),
        (["--plant", "bullet"], "invalid choice"),
    ):
        p = _run([*MC, *args, "--out", str(tmp_path / "x")])
        assert p.returncode == 2 and msg in p.stderr and "Traceback" not in p.stderr, p.stderr
        assert not (tmp_path / "x").exists()
    p = _run(
        [
            sys.executable,
            "-m",
            "tune.optimize",
            "--validate-mujoco",
            "full",
            "--validate",
            "0",
            "--out",
            str(tmp_path / "t"),
        ]
    )
    assert p.returncode == 2 and "--validate N" in p.stderr, p.stderr


def test_record_on_the_mujoco_robot_writes_a_log_that_says_so(tmp_path):
    out = tmp_path / "rec"
    p = _run([sys.executable, "-m", "dcaljax.cli.record", "--controller", "dcal", "--scenario", "S1", "--n-steps", "300",
              "--plant", "mujoco", "--out", str(out)])  # fmt: skip
    assert p.returncode == 0, p.stderr[-2000:]
    assert "on the MuJoCo robot (full masses)" in p.stdout
    head = json.load(open(out / "log.json"))
    assert head["plant"] == "mujoco:full" and head["provenance"]["config"]["masses"] == "full"
    assert load_log(str(out / "log.csv")).q_m.shape == (300, 4)


def test_the_tuner_s_validation_on_the_mujoco_robot(monkeypatch):
    """deployability.check with a MuJoCo mass model runs the same draws there too: with the
    paper's masses, every gain set's mean RMSE_Tc is dcaljax's to 0.5 % (hardware draws: the
    current loop's response is held as its mean over each step on MuJoCo, tests/test_mujoco_loop.py);
    report.md shows both."""
    from tune import report

    monkeypatch.setattr(
        deployability, "margins", lambda *a, **k: dict(delay=3, stiffness=0.3, alpha_lo=0.1, alpha_hi=9)
    )
    scs, key = families.validation_draws(0, 2)
    scs = scs._replace(coulomb=0 * scs.coulomb)  # MuJoCo's dry friction is its own model (test above)
    g = dj.paper_gains("dcal")
    pr = SimpleNamespace(
        validation=Validation(2, scs, key, families.NOMINAL["hw"], "paper"), robot=dj.T3KR(), controller="dcal",
        seed=0, n_steps=300, space=SimpleNamespace(schedule=None),
    )  # fmt: skip
    v = deployability.check(pr, g, {**g, "Lambda_p": 0.3 * g["Lambda_p"]})
    for lab, s in v["mujoco"]["sets"].items():
        np.testing.assert_allclose(s["rmse_tc_mean"], v["sets"][lab]["rmse_tc_mean"], rtol=5e-3)
        assert s["n_diverged"] == v["sets"][lab]["n_diverged"] == 0
    text = "\n".join(report._validation_md(v, deployability.verdict(v), 28.9, ["S1-hw", "S2-hw"]))
    assert "The same draws on the MuJoCo robot (paper masses)" in text
    assert "| tuned | 0/2 |" in text.split("MuJoCo robot")[1]


@pytest.mark.slow
def test_ctrl_c_stops_a_mujoco_study_within_its_chunk(tmp_path):
    """SIGINT in the middle of a MuJoCo chunk (64 full-task runs, one chunk): exit 130 within 10 s,
    and the hint to resume (resume itself: tests/test_cli.py, the same code path)."""
    import signal
    import time

    out = str(tmp_path / "mc")
    args = [sys.executable, "-m", "dcaljax.cli.montecarlo", "--controllers", "dcal", "--n", "64", "--plant", "mujoco"]
    p = subprocess.Popen([*args, "--no-plots", "--out", out], stderr=subprocess.PIPE, text=True, cwd=ROOT)
    time.sleep(15)
    p.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    err = p.communicate(timeout=120)[1]
    assert p.returncode == 130 and time.monotonic() - t0 < 10, (p.returncode, time.monotonic() - t0, err[-2000:])
    assert f"--resume {out}" in err and "Traceback" not in err, err
