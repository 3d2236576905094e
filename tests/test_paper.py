"""The paper-reproduction CLI: bad input exits 2 with one line; a diverged law is printed as such."""

import subprocess
import sys

import pytest

from dcaljax.studies import paper


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--controllers", "pid"], "unknown controller 'pid'"),
        (["--scenarios", "S3"], "unknown scenario 'S3'"),
        (["--seeds", "0"], "--seeds: must be a positive integer"),
        (["--k-scale", "-1"], "--k-scale: must be finite and positive"),
    ],
)
@pytest.mark.slow
def test_bad_input_exits_2(tmp_path, args, msg):
    r = subprocess.run(
        [sys.executable, "-m", "dcaljax.cli.paper", "--out", str(tmp_path / "o"), *args],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 2
    assert msg in r.stderr and "Traceback" not in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


def test_table_reports_divergence_not_a_number():
    ok = {
        "rmse_tc_mm": [0.1, 0.01],
        "rmse_j_deg": [0.01, 0.001],
        "diverged": 0,
        "seeds": 3,
        "peak_motor_torque_Nm": 10.0,
        "landing_error_mm": [1.0, 0.1],
    }
    bad = {
        "rmse_tc_mm": None,
        "rmse_j_deg": None,
        "diverged": 3,
        "seeds": 3,
        "peak_motor_torque_Nm": None,
        "landing_error_mm": None,
    }
    res = {"dcal": {"S1": ok}, "arise": {"S1": bad}}
    t3 = paper.table3(res, ["S1"])
    row = next(line for line in t3.splitlines() if line.startswith("| Adaptive RISE"))
    assert "diverged (3/3)" in row and "nan" not in row.lower()
    assert "diverged" in paper.torque_table(res, ["S1"])
    assert paper.study_gains(["dcal"], None, 0.1)["dcal"]["K"] == pytest.approx(
        0.1 * paper.ctl.paper_gains("dcal")["K"]
    )


def test_model_fit_refuses_what_it_cannot_run(tmp_path):
    """--model fit is the calibrated model of the paper's three laws at Table 2's gains."""
    from dcaljax.cli import paper as cli_paper

    for extra in (["--k-scale", "0.5"], ["--controllers", "dcal_sliding"], ["--scenarios", "S1-hw"]):
        assert cli_paper.main(["--model", "fit", "--out", str(tmp_path / "o"), *extra]) == 2
    assert not (tmp_path / "o").exists()
