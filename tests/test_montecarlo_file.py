"""`python -m dcaljax.cli.montecarlo --scenario-file`: a robustness study around a scenario file's
plant (an identified robot), on its robot: the draws centred on its hardware, its robot used."""

import dataclasses
import json

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.cli import montecarlo as mcli


def _file(tmp_path, **hw):
    """A hardware scenario unlike S1-hw, on a robot with another I_r, saved as a file."""
    sc = dj.scenario("S1-hw", **{"joint_stiffness": 4.0e4, "delay_steps": 2, "joint_damping": 9.0, **hw})
    robot = dataclasses.replace(dj.T3KR(), I_r=0.2)
    path = tmp_path / "robot.json"
    dj.save_scenario(path, sc, robot=robot)
    return path


def _cfg(path, **kw):
    a = mcli._parser().parse_args(
        ["--scenario-file", str(path), "--n", "64", "--controllers", "dcal", *kw.get("argv", ())]
    )
    return mcli.config_from_args(a)


def test_draws_are_centred_on_the_files_hardware_and_run_on_its_robot(tmp_path):
    path = _file(tmp_path)
    sc, robot = mcli.draw(_cfg(path), jax.random.key(0))
    k, d = np.asarray(sc.joint_stiffness), np.asarray(sc.delay_steps)
    assert np.all((0.7 * 4e4 <= k) & (k <= 1.3 * 4e4)) and np.ptp(k) > 0
    assert set(d.tolist()) == {1, 2, 3}  # delay +-1 about the file's 2, each drawn in 64 runs
    np.testing.assert_array_equal(np.asarray(sc.joint_damping), 9.0)  # held at the file's value
    np.testing.assert_array_equal(np.asarray(sc.torque_bw_hz), float(dj.scenario("S1-hw").torque_bw_hz))
    assert float(robot.I_r) == 0.2
    # the operating ranges still apply
    sc2, _ = mcli.draw(_cfg(path, argv=("--payload", "0.1", "0.1", "--saturate")), jax.random.key(0))
    np.testing.assert_array_equal(np.asarray(sc2.payloads), 0.1)
    np.testing.assert_array_equal(np.asarray(sc2.saturate), 1.0)


def test_a_file_without_hardware_gets_the_usual_draws(tmp_path):
    path = tmp_path / "rigid.json"
    dj.save_scenario(path, dj.scenario("S1"))
    sc, robot = mcli.draw(_cfg(path), jax.random.key(0))
    ref = dj.sample_scenarios(jax.random.key(0), 64)
    np.testing.assert_array_equal(np.asarray(sc.a_max), np.asarray(ref.a_max))
    assert sc.joint_stiffness is None and robot is not None


def test_conflicts_and_bad_files_are_refused_in_one_line(tmp_path, capsys):
    path = _file(tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    for args in (
        ["--scenario-file", str(path), "--hw"],
        ["--scenario-file", str(path), "--joint-stiffness", "1e4", "2e4"],
        ["--scenario-file", str(tmp_path / "missing.json")],
        ["--scenario-file", str(bad)],
    ):
        capsys.readouterr()
        assert mcli.main([*args, "--n", "2", "--out", str(tmp_path / "o")]) == 2, args
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_the_study_runs_on_the_files_robot_and_records_it(tmp_path):
    path = _file(tmp_path)
    out = tmp_path / "mc"
    argv = ["--scenario-file", str(path), "--n", "2", "--n-steps", "200", "--controllers", "dcal", "--no-plots"]
    assert mcli.main([*argv, "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["scenario_file"] == str(path)
    assert res["provenance"]["config"]["scenario_file"] == str(path)
    # the same runs by hand, on the file's robot: the study used it
    cfg = _cfg(path, argv=("--n", "2", "--n-steps", "200"))
    root = jax.random.key(cfg.seed)
    sc, robot = mcli.draw(cfg, jax.random.fold_in(root, 0))
    want = dj.monte_carlo(["dcal"], None, sc, jax.random.fold_in(root, 1), n_steps=200, robot=robot).runs["dcal"]
    rows = (out / "samples.csv").read_text().splitlines()
    col = rows[0].split(",").index("dcal_rmse_cartesian_mm")
    got = [float(r.split(",")[col]) for r in rows[1:]]
    np.testing.assert_allclose(got, np.asarray(want["rmse_cartesian"]), rtol=1e-9)
    other = dj.monte_carlo(["dcal"], None, sc, jax.random.fold_in(root, 1), n_steps=200).runs["dcal"]
    assert not np.allclose(got, np.asarray(other["rmse_cartesian"]), rtol=1e-6)  # T3KR() would differ
