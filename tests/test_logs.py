"""Run logs and scenario files: round trips bit for bit, damaged logs refused in one line."""

import csv
import json
import os

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.studies.closed_loop import closed_loop, controller_inertia
from dcaljax.files.log_file import header_path
from dcaljax.model.trajectory import pick_and_throw

N = 120


@pytest.fixture(scope="module")
def log_file(tmp_path_factory):
    """A short S1-hw DCAL log (the encoder on the rotor, counts: q_m from closed_loop)."""
    rb, sc, g = dj.T3KR(), dj.scenario("S1-hw"), dj.paper_gains("dcal")
    task = pick_and_throw(sc.a_max, rb, n_steps=N)
    key = jax.random.key(3)
    roll = dj.simulate(rb, "dcal", g, sc, key, task)
    tr = closed_loop(rb, "dcal", g, sc, key, task, controller_inertia(rb, sc))
    path = str(tmp_path_factory.mktemp("log") / "run.csv")
    dj.save_log(roll, path, controller="dcal", gains=g, scenario=sc, controller_I_arm=1.0)
    return path, roll, tr, sc


@pytest.mark.slow
def test_round_trip_bit_for_bit(log_file):
    path, roll, tr, _ = log_file
    log = dj.load_log(path)
    assert np.array_equal(log.q_m, np.asarray(tr.q_m)) and np.array_equal(log.q, np.asarray(roll.q))
    assert np.array_equal(log.tau_cmd, np.asarray(roll.tau))
    assert np.array_equal(log.tau_app, np.asarray(roll.tau_applied))
    assert np.array_equal(log.t, np.asarray(roll.t)) and np.array_equal(log.q_d, np.asarray(roll.q_d))
    assert np.array_equal(log.e, np.asarray(roll.X - roll.X_d)[:, :3])
    assert log.header["controller"] == "dcal" and log.header["n_samples"] == N
    # the measured joints are the rotor angles: they differ from q by the spring's deflection
    assert np.max(np.abs(log.q_m - log.q)) > 1e-4


@pytest.mark.slow
def test_plain_csv_with_header_row(log_file):
    path = log_file[0]
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == N and float(rows[1]["t"]) == float(dj.load_log(path).t[1])
    with open(header_path(path)) as f:
        assert list(rows[0]) == json.load(f)["columns"]


@pytest.mark.slow
def test_the_log_holds_what_the_encoder_read():
    """Rigid joints: q_m = q plus simulate's noise; the log keeps the Rollout's own reading."""
    rb, sc, g = dj.T3KR(), dj.scenario("S1"), dj.paper_gains("dcal")
    task = pick_and_throw(sc.a_max, rb, n_steps=40)
    key = jax.random.key(5)
    roll = dj.simulate(rb, "dcal", g, sc, key, task)
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "r.csv")
        dj.save_log(roll, p, controller="dcal", gains=g, scenario=sc)
        q_m = dj.load_log(p).q_m
    np.testing.assert_allclose(
        q_m, np.asarray(roll.q) + sc.noise_std * np.asarray(jax.random.normal(key, (40, 4))), rtol=0, atol=1e-15
    )


def _damaged(src, tmp_path, name, edit_rows=None, edit_header=None):
    with open(src, newline="") as f:
        rows = list(csv.reader(f))
    with open(header_path(src)) as f:
        header = json.load(f)
    rows = edit_rows(rows) if edit_rows else rows
    header = edit_header(header) if edit_header else header
    p = tmp_path / f"{name}.csv"
    with open(p, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)
    with open(header_path(p), "w") as f:
        json.dump(header, f)
    return str(p)


def _set(rows, i, col, value):
    rows[i][rows[0].index(col)] = value
    return rows


BAD = {
    "nan": (lambda r: _set(r, 5, "q_m2", "nan"), None, "NaN or infinite"),
    "units": (None, lambda h: {**h, "units": {**h["units"], "q_m": "deg"}}, "q_m is in 'deg'"),
    "time": (lambda r: _set(_set(r, 4, "t", r[6][0]), 6, "t", r[4][0]), None, "not strictly increasing"),
    "joints": (
        lambda r: [row + [row[r[0].index("q_m4")]] if i else row + ["q_m5"] for i, row in enumerate(r)],
        lambda h: {**h, "columns": h["columns"] + ["q_m5"]},
        "more than 4 joints",
    ),
    "joints_header": (None, lambda h: {**h, "joints": 5}, "5 joints"),
    "dt": (None, lambda h: {**h, "dt": h["dt"] * 1.5}, "do not match dt"),
    "length": (lambda r: r[:-3], None, "n_samples"),
    # issue 31: "not enough values to unpack", "inhomogeneous shape": the row and the value are named
    "huge": (lambda r: _set(r, 5, "q_m2", "1e300"), None, "row 5, column q_m2: 1e300 rad is beyond"),
    "truncated": (lambda r: r[:5] + [r[5][:7]] + r[6:], None, "row 5 has 7 values, not 24"),
    "text": (lambda r: _set(r, 7, "tau_cmd3", "1,5"), None, "row 7, column tau_cmd3: '1,5' is not a number"),
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(BAD))
def test_bad_logs_refused_in_one_line(log_file, tmp_path, case, capsys):
    rows, header, msg = BAD[case]
    p = _damaged(log_file[0], tmp_path, case, rows, header)
    with pytest.raises(ValueError, match=msg):
        dj.load_log(p)
    from tune.identify import main

    assert main(["--log", p, "--out", str(tmp_path / f"out_{case}")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg.split()[0] in err[0] and not os.path.exists(tmp_path / f"out_{case}.partial")


@pytest.mark.slow
def test_a_byte_order_mark_is_read_past(log_file, tmp_path):
    """Issue 31: a CSV saved with a UTF-8 byte-order mark (spreadsheets) was refused as an
    unknown column "\ufefft"; it is the same log."""
    p = tmp_path / "bom.csv"
    p.write_text(open(log_file[0]).read(), encoding="utf-8-sig")
    with open(header_path(str(p)), "w") as f:
        f.write(open(header_path(log_file[0])).read())
    a, b = dj.load_log(str(p)), dj.load_log(log_file[0])
    assert p.read_bytes()[:3] == b"\xef\xbb\xbf" and np.array_equal(a.q_m, b.q_m) and np.array_equal(a.t, b.t)


def test_scenario_file_round_trip(tmp_path):
    sc = dj.scenario("S1-hw", payloads=np.linspace(0.04, 0.3, 8), viscous=[0.1, 0.2, 0.3, 0.4], torque_bw_hz=np.inf)
    rb = dj.T3KR(I_r=0.18)
    p = str(tmp_path / "sc.json")
    dj.save_scenario(p, sc, rb, source="test")
    back = dj.load_scenario(p)
    for k, a, b in zip(sc._fields, sc, back):
        assert (a is None and b is None) or np.array_equal(np.asarray(a), np.asarray(b)), k
    assert dj.load_robot(p).I_r == 0.18 and dj.load_robot(p).L == rb.L
    assert dj.load_scenario(p).delay_steps.dtype.kind == "i"
    with open(p, "w") as f:
        json.dump({"format": "other"}, f)
    with pytest.raises(ValueError, match="not a dcaljax-scenario file"):
        dj.load_scenario(p)


@pytest.mark.parametrize("bad", ["9.0", True, [1.0]])
@pytest.mark.parametrize("where", ["scenario", "robot", "gains"])
def test_a_json_number_is_one_rule_in_every_file(tmp_path, where, bad):
    """Issue 31: scenario and robot files took "9.0" and true as numbers where T3KR() and gains
    files refuse them; every file now refuses a string, a boolean or a list for a number."""
    from dcaljax.files.gains_file import load_gains

    p = tmp_path / "f.json"
    dj.save_scenario(str(p), dj.scenario("S2-hw"), dj.T3KR(I_r=0.18))
    doc = json.loads(p.read_text())
    if where == "gains":
        doc = {"controller": "dcal", "gains": {**dj.paper_gains("dcal"), "K": bad}}
        load = lambda: load_gains(p)
    elif where == "scenario":
        doc["scenario"]["a_max"] = bad
        load = lambda: dj.load_scenario(str(p))
    else:
        doc["robot"]["I_r"] = bad
        load = lambda: dj.load_robot(str(p))
    p.write_text(json.dumps(doc))
    with pytest.raises(ValueError, match=f"{'K' if where == 'gains' else 'a_max' if where == 'scenario' else 'I_r'}"):
        load()


@pytest.mark.slow
def test_record_cli(tmp_path, capsys):
    from dcaljax.cli.record import main

    out = tmp_path / "rec"
    assert main(["--controller", "dcal", "--scenario", "S1-hw", "--n-steps", "60", "--out", str(out)]) == 0
    log = dj.load_log(str(out / "log.csv"))
    assert log.t.shape == (60,) and log.header["controller_I_arm"] > 0
    prov = log.header["provenance"]  # issue 31: log.json held the versions alone
    assert "commit" in prov and prov["devices"] >= 1 and prov["config"]["n_steps"] == 60 and prov["jax"]
    assert "RMSE_Tc" in capsys.readouterr().out
    assert main(["--controller", "dcal", "--scenario", "S9", "--out", str(tmp_path / "x")]) == 2


@pytest.mark.slow
def test_loaded_scenario_runs_in_simulate_and_monte_carlo(tmp_path):
    """A scenario file's Scenario is an ordinary one: simulate and monte_carlo (stacked) take it."""
    from dcaljax.studies.montecarlo import monte_carlo
    from dcaljax.sim.scenarios import stack

    sc, rb = dj.scenario("S1-hw", payloads=0.12, tau_dist=0.3), dj.T3KR(I_r=0.18)
    p = str(tmp_path / "sc.json")
    dj.save_scenario(p, sc, rb)
    back, rb2 = dj.load_scenario(p), dj.load_robot(p)
    task = pick_and_throw(sc.a_max, rb, n_steps=50)
    a = dj.simulate(rb, "dcal", dj.paper_gains("dcal"), sc, jax.random.key(0), task)
    b = dj.simulate(rb2, "dcal", dj.paper_gains("dcal"), back, jax.random.key(0), task)
    assert np.array_equal(np.asarray(a.q), np.asarray(b.q))
    mc = monte_carlo(
        ("dcal",), {"dcal": dj.paper_gains("dcal")}, stack([back, back]), jax.random.key(0), n_steps=50, robot=rb2
    )
    assert mc.runs["dcal"]["rmse_cartesian"].shape == (2,)
