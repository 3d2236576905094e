"""The gain tuner: gradients against finite differences, step rejection, resume, CLI input checks."""
import csv
import json
import os
import subprocess
import sys

import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.gainsio import load_gains, save_gains
from tune import Objective, make_space, to_params
from tune import optimize as opt

N_SHORT = 400  # task samples (0.16 s): short enough for tests, long enough to leave the dwell at P0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def short_objective():
    """RDCAL-AG, every default-tuned gain, S1 + S2 on the short task, the tuner's default loss
    (RMSE_Tc + torque and chattering penalties); the torque limit of the penalty lowered
    (margin 0.7) so that the torque penalty is active in S2 and every term matters."""
    space = make_space("rdcal_ag", tune=opt.default_tuned("rdcal_ag"))
    obj = Objective(space, ("S1", "S2"), n_steps=N_SHORT, tau_margin=0.7, w_tau=opt.DEFAULTS["w_tau"],
                    w_tv=opt.DEFAULTS["w_tv"])
    return obj, jnp.asarray(to_params(space, space.base_gains()))


@pytest.fixture(scope="module")
def finite_differences(short_objective):
    """Central differences of the loss in each log-gain, Richardson-extrapolated (O(h^4))."""
    obj, u = short_objective
    n = u.size

    def central(h):
        E = np.eye(n) * h
        L = np.asarray(obj.batch_loss(np.concatenate([u + E, u - E])))
        return (L[:n] - L[n:]) / (2 * h)

    return (4 * central(1e-4) - central(2e-4)) / 3


@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_gradient_matches_finite_differences(short_objective, finite_differences, mode):
    obj, u = short_objective
    loss, g, terms = obj.value_and_grad(mode)(u)
    assert np.all(np.asarray(terms["pen_tau"]) >= 0) and float(np.max(terms["pen_tau"])) > 0  # penalty active
    np.testing.assert_allclose(float(loss), float(obj.loss(u)[0]), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g), finite_differences, rtol=1e-4, atol=0)


def test_nan_step_is_rejected_and_lr_reduced():
    """A loss that is NaN beyond u_0 = 1: the step that gets there is never applied."""
    target = np.array([3.0, -1.0])

    def vg(u):
        u = np.asarray(u)
        d = u - target
        if u[0] > 1.0:
            return np.nan, np.full(2, np.nan), {}
        return float(d @ d), 2 * d, {}

    state = opt.init_state(vg, np.zeros(2), lr=0.4, clip=10.0)
    visited = []
    logged = []

    def record(s):
        visited.append(list(s["u"]))

    state = opt.run_loop(vg, state, 25, save=record, every=1, log=logged.append)
    h = state["history"]
    rejected = [r for r in h if not r["accepted"]]
    assert rejected, "the NaN region was never proposed"
    assert all(u[0] <= 1.0 for u in visited)  # never applied
    assert np.isfinite(state["loss"]) and state["u"][0] <= 1.0
    first = rejected[0]["step"]
    assert h[first]["lr"] == pytest.approx(h[first - 1]["lr"] * opt.LR_CUT)
    assert visited[first - 1] == visited[first - 2] if first >= 2 else True  # u unchanged by the rejected step
    assert any("REJECTED" in s for s in logged)
    # it still made progress on the coordinate that is free
    assert abs(state["u"][1] - target[1]) < abs(0.0 - target[1])


def test_loss_blowup_step_is_rejected():
    """A finite cliff (loss x 1000 beyond u_0 = 1) is treated like a NaN: never applied."""
    target = np.array([3.0, -1.0])

    def vg(u):
        d = np.asarray(u) - target
        return float(d @ d) * (1e3 if u[0] > 1.0 else 1.0), 2 * d, {}

    state = opt.run_loop(vg, opt.init_state(vg, np.zeros(2), lr=0.4, clip=10.0), 25, log=lambda m: None)
    assert any(not r["accepted"] for r in state["history"])
    assert all(r["loss"] < 20 for r in state["history"] if r["accepted"]) and state["u"][0] <= 1.0


def _cli(*args):
    return opt.main([*args, "--n-steps", str(N_SHORT), "--eval-seeds", "1", "--no-plots"])


def _history(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in csv.DictReader(f)]


def test_resume_equals_uninterrupted_run(tmp_path):
    full, cut = tmp_path / "full", tmp_path / "cut"
    common = ("--steps", "5", "--checkpoint-every", "2", "--lr", "0.2")
    assert _cli("--out", str(full), *common) == 0
    assert _cli("--out", str(cut), *common, "--halt-after", "3") == 0  # killed after step 3, checkpoint at 2
    assert not cut.exists() and (tmp_path / "cut.partial" / opt.CHECKPOINT).exists()
    with open(tmp_path / "cut.partial" / opt.CHECKPOINT) as f:
        assert json.load(f)["step"] == 2
    assert opt.main(["--resume", str(cut)]) == 0
    assert not (tmp_path / "cut.partial").exists()
    c1, g1 = load_gains(full / "gains.json")
    c2, g2 = load_gains(cut / "gains.json")
    assert c1 == c2 == "rdcal_ag"
    assert g1 == g2  # bit for bit
    assert g1 != dj.paper_gains("rdcal_ag")
    assert _history(full / "history.csv") == _history(cut / "history.csv")
    for f in ("report.md", "results.json", "history.csv", "config.json"):
        assert (cut / f).exists()


def test_gains_json_round_trip(tmp_path):
    g = {k: v * 1.2345678901234567 for k, v in dj.paper_gains("dcal").items()}
    p = tmp_path / "g.json"
    save_gains(p, "dcal", g)
    name, back = load_gains(p)
    assert name == "dcal" and back == g
    with open(p) as f:
        doc = json.load(f)
    assert set(doc) == {"controller", "gains"}


def test_cli_bad_input_exits_2_with_one_line(tmp_path):
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps({"controller": "rdcal_ag", "gains": {**dj.paper_gains("rdcal_ag"), "K": -1.0}}))
    a_file = tmp_path / "file"
    a_file.write_text("x")
    out = tmp_path / "o"
    o = ["--out", str(out)]
    cases = [["--controller", "nope", *o], ["--scenarios", "S1,S9", *o], ["--steps", "0", *o], ["--steps", "-3", *o],
             ["--lr", "nan", *o], ["--lr", "-0.1", *o], ["--lr", "inf", *o], ["--lr", "0", *o],
             ["--init", str(bad_json), *o], ["--init", str(neg), *o], ["--init", str(tmp_path / "missing.json"), *o],
             ["--grad", "sideways", *o], ["--steps", "ten", *o], ["--resume", str(tmp_path / "nothing")],
             ["--out", str(a_file / "sub")], ["--monte-carlo", "0", *o]]
    procs = [subprocess.Popen([sys.executable, "-m", "tune.optimize", *c], cwd=ROOT, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for c in cases]
    for c, p in zip(cases, procs):
        _, err = p.communicate(timeout=120)
        lines = [ln for ln in err.splitlines() if ln.strip() and "Warning" not in ln and "warn(" not in ln]
        assert p.returncode == 2, (c, err)
        assert len(lines) == 1 and "Traceback" not in err and "error" in lines[0], (c, err)
    assert not out.exists() and not os.path.exists(str(out) + ".partial")
