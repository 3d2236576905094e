"""The gain tuner: gradients against finite differences, step rejection, resume, CLI input checks."""

import csv
import json
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.files.gains_file import load_gains, save_gains
from dcaljax.sim.scenarios import stack
from dcaljax.tuning import Objective, make_space, to_params
from tune import optimize as opt

N_SHORT = 400  # task samples (0.16 s): short enough for tests, long enough to leave the dwell at P0
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


@pytest.fixture(scope="module")
def short_objective():
    """RDCAL-AG, every default-tuned gain, S1 + S2 on the short task, the tuner's default loss
    (RMSE_Tc + torque and chattering penalties); the torque limit of the penalty lowered
    (margin 0.7) so that the torque penalty is active in S2 and every term matters."""
    space = make_space("rdcal_ag", tune=opt.default_tuned("rdcal_ag"))
    obj = Objective(
        space, ("S1", "S2"), n_steps=N_SHORT, tau_margin=0.7, w_tau=opt.DEFAULTS["w_tau"], w_tv=opt.DEFAULTS["w_tv"]
    )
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


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["forward", "reverse"])
def test_gradient_matches_finite_differences(short_objective, finite_differences, mode):
    obj, u = short_objective
    loss, g, terms = obj.value_and_grad(mode)(u)
    assert np.all(np.asarray(terms["pen_tau"]) >= 0) and float(np.max(terms["pen_tau"])) > 0  # penalty active
    np.testing.assert_allclose(float(loss), float(obj.loss(u)[0]), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g), finite_differences, rtol=1e-4, atol=0)


class _Quadratic:
    """A stand-in Objective: loss |u - target|^2, NaN (or x 1000) where u_0 > 1."""

    names = ("toy",)

    def __init__(self, cliff):
        self.target, self.cliff = np.array([3.0, -1.0]), cliff

    def _f(self, u):
        u = np.asarray(u, float)
        d = u - self.target
        if u[0] > 1.0:
            return (np.nan, np.full(2, np.nan)) if self.cliff == "nan" else (float(d @ d) * 1e3, 2 * d)
        return float(d @ d), 2 * d

    def loss(self, u):
        return self._f(u)[0], {}

    def value_and_grad(self, mode):
        return lambda u: (*self._f(u), {})


def _adam_run(obj, steps, save=None, log=None):
    from dcaljax.tuning import loop
    from dcaljax.tuning.methods import get

    m = get("adam")
    opts = {**m.defaults, "lr": 0.4, "clip": 10.0}
    st = loop.start("adam", m, obj, np.zeros(2), opts, log=lambda s: None)
    return loop.run(m, obj, st, steps, opts=opts, save=save, every=1, log=log or (lambda s: None))


def test_nan_step_is_rejected_and_lr_reduced():
    """A loss that is NaN beyond u_0 = 1: the step that gets there is never applied."""
    obj = _Quadratic("nan")
    visited, logged = [], []
    state = _adam_run(obj, 25, save=lambda s: visited.append(list(s["m"]["u"])), log=logged.append)
    h = state["history"]
    rejected = [r for r in h if r["rejected"]]
    assert rejected, "the NaN region was never proposed"
    assert all(u[0] <= 1.0 for u in visited)  # never applied
    assert np.isfinite(state["m"]["loss"]) and state["m"]["u"][0] <= 1.0
    first = rejected[0]["step"]
    assert h[first]["lr"] == pytest.approx(h[first - 1]["lr"] * opt.LR_CUT)
    assert visited[first - 1] == visited[first - 2] if first >= 2 else True  # u unchanged by the rejected step
    assert any("REJECTED" in s for s in logged)
    # it still made progress on the coordinate that is free
    assert abs(state["m"]["u"][1] - obj.target[1]) < abs(0.0 - obj.target[1])


def test_loss_blowup_step_is_rejected():
    """A finite cliff (loss x 1000 beyond u_0 = 1) is treated like a NaN: never applied."""
    state = _adam_run(_Quadratic("cliff"), 25)
    assert any(r["rejected"] for r in state["history"])
    assert all(r["loss"] < 20 for r in state["history"] if r["accepted"]) and state["m"]["u"][0] <= 1.0


@pytest.fixture(scope="module")
def smooth_objective():
    """The short task at K x 0.1, where the loss is smooth (no ringing adaptation mode)."""
    space = make_space("rdcal_ag", tune=opt.default_tuned("rdcal_ag"))
    obj = Objective(
        space, ("S1", "S2"), n_steps=N_SHORT, tau_margin=0.7, w_tau=opt.DEFAULTS["w_tau"], w_tv=opt.DEFAULTS["w_tv"]
    )
    u = to_params(space, space.base_gains())
    u[space.names.index("K")] -= np.log(10.0)
    return obj, jnp.asarray(u)


@pytest.mark.slow
def test_gauss_newton_gradient_equals_loss_gradient(smooth_objective):
    """J^T r accumulated from the residual Jacobian is the gradient of the tuner's loss (all three
    terms active: the torque limit is lowered so the torque penalty is non-zero)."""
    obj, u = smooth_objective
    loss, g, H, terms = obj.gauss_newton(u)
    l_ref, g_ref, _ = obj.value_and_grad("forward")(u)
    assert float(np.max(terms["pen_tau"])) > 0 and float(np.min(terms["pen_tv"])) > 0
    np.testing.assert_allclose(float(loss), float(l_ref), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-6, atol=1e-6 * float(np.max(np.abs(g_ref))))
    H = np.asarray(H)
    np.testing.assert_allclose(H, H.T, rtol=1e-12, atol=0)
    assert np.min(np.linalg.eigvalsh(H)) >= -1e-10 * np.max(np.abs(H))  # positive semi-definite


@pytest.mark.slow
def test_least_squares_step_decreases_the_loss(smooth_objective):
    from dcaljax.tuning.methods import get

    obj, u = smooth_objective
    m = get("lm")
    opts = {**m.defaults, "warmup": 0}
    st, ev0 = m.init(obj, u, opts)
    losses = [ev0.loss]
    for _ in range(3):
        st, ev = m.step(obj, st, opts)
        assert ev.accepted and not ev.rejected
        losses.append(ev.loss)
    assert np.all(np.diff(losses) < 0), losses
    assert losses[-1] < 0.9 * losses[0], losses  # and by a margin, not round-off
    np.testing.assert_allclose(losses[-1], float(obj.loss(jnp.asarray(st["u"]))[0]), rtol=1e-9)


@pytest.mark.slow
def test_per_joint_equal_gains_give_the_shared_rollout():
    """Per-joint gains equal on all joints: the same rollout as the shared gains, for each law
    (to round-off: K W^T s and W^T (K s) differ in the last bits, which RDCAL-AG's rollout
    amplifies to ~1e-9; a wrong joint index would change the RMSE at the 1e-2 level)."""
    from dcaljax.tuning import from_params
    from dcaljax.tuning.objective import build_tasks

    sc, key = dj.scenario("S2"), jax.random.key(3)
    task = jax.tree_util.tree_map(lambda a: a[0], build_tasks(dj.T3KR(), stack([sc]), 1500))
    for law in ("dcal", "rdcal_ag", "dcal_sliding", "arise"):
        shared, pj = make_space(law), make_space(law, per_joint=True)
        assert pj.size == 4 * shared.size
        g1 = from_params(shared, to_params(shared, shared.base_gains()))
        g4 = from_params(pj, to_params(pj, pj.base_gains()))
        assert all(np.shape(g4[k]) == (4,) for k in pj.names)
        a = dj.simulate(dj.T3KR(), law, g1, sc, key, task)
        b = dj.simulate(dj.T3KR(), law, g4, sc, key, task)
        np.testing.assert_allclose(np.asarray(b.X), np.asarray(a.X), rtol=0, atol=1e-9)
        np.testing.assert_allclose(np.asarray(b.tau), np.asarray(a.tau), rtol=1e-7, atol=1e-6)


def _cli(*args):  # the ideal-plant study (--plant rigid: S1, S2, the mean, no validation)
    return opt.main([*args, "--plant", "rigid", "--n-steps", str(N_SHORT), "--eval-seeds", "1", "--no-plots"])


def _history(path):
    with open(path) as f:
        return [{k: v for k, v in r.items() if k != "elapsed_s"} for r in csv.DictReader(f)]


METHOD_ARGS = {
    "lm": ("--warmup", "2", "--popsize", "6"),
    "adam": ("--lr", "0.2"),
    "cmaes": ("--popsize", "6"),
    "random": ("--popsize", "6"),
}


@pytest.mark.slow
@pytest.mark.parametrize("method", list(METHOD_ARGS))
def test_resume_equals_uninterrupted_run(tmp_path, method):
    """Killed after step 3 (checkpoint at step 2), resumed: the same gains and history bit for
    bit, for every method (lm: killed inside its warm-up, resumed into its LM phase)."""
    full, cut = tmp_path / "full", tmp_path / "cut"
    common = ("--method", method, "--steps", "5", "--checkpoint-every", "2", *METHOD_ARGS[method])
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


@pytest.mark.slow
def test_cli_bad_input_exits_2_with_one_line(tmp_path, capsys):
    """Each bad input: exit 2, one line naming the error, no traceback, nothing written. The
    first case runs the program itself (`python -m tune.optimize`: the exit code reaches the
    shell); the others call its main() in this process (the same code path after the import)."""
    bad_json = tmp_path / "bad.json"
    bad_json.write_text("{not json")
    neg = tmp_path / "neg.json"
    neg.write_text(json.dumps({"controller": "rdcal_ag", "gains": {**dj.paper_gains("rdcal_ag"), "K": -1.0}}))
    a_file = tmp_path / "file"
    a_file.write_text("x")
    out = tmp_path / "o"
    o = ["--out", str(out)]
    cases = [
        ["--controller", "nope", *o],
        ["--scenarios", "S1,S9", *o],
        ["--steps", "0", *o],
        ["--steps", "-3", *o],
        ["--lr", "nan", *o],
        ["--lr", "-0.1", *o],
        ["--lr", "inf", *o],
        ["--lr", "0", *o],
        ["--init", str(bad_json), *o],
        ["--init", str(neg), *o],
        ["--init", str(tmp_path / "missing.json"), *o],
        ["--grad", "sideways", *o],
        ["--steps", "ten", *o],
        ["--resume", str(tmp_path / "nothing")],
        ["--out", str(a_file / "sub")],
        ["--monte-carlo", "0", *o],
    ]
    p = subprocess.run(
        [sys.executable, "-m", "tune.optimize", *cases[0]], cwd=ROOT, capture_output=True, text=True, timeout=300
    )
    results = [(cases[0], p.returncode, p.stderr)]
    capsys.readouterr()
    for c in cases[1:]:
        code = opt.main(c)
        results.append((c, code, capsys.readouterr().err))
    for c, code, err in results:
        lines = [ln for ln in err.splitlines() if ln.strip() and "Warning" not in ln and "warn(" not in ln]
        assert code == 2, (c, err)
        assert len(lines) == 1 and "Traceback" not in err and "error" in lines[0], (c, err)
    assert not out.exists() and not os.path.exists(str(out) + ".partial")


@pytest.mark.slow
@pytest.mark.parametrize("method", ["lm", "cmaes"])
def test_plots_with_steps_that_score_no_terms(tmp_path, method):
    """The default run draws its plots: LM's warm-up and CMA-ES's generations record a loss but no
    per-scenario RMSE, and the RMSE panel must skip those rows (a KeyError crashed the default run)."""
    out = tmp_path / "o"
    assert (
        opt.main(
            [
                "--plant",
                "rigid",
                "--method",
                method,
                "--steps",
                "3",
                *METHOD_ARGS[method],
                "--n-steps",
                str(N_SHORT),
                "--eval-seeds",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    assert (out / "loss.png").stat().st_size > 0 and (out / "errors.png").stat().st_size > 0
