"""What a user breaks with --resume and friends (in-process, via main(argv)): a finished run
holding a user's file is refused before anything moves; an interrupted --overwrite run resumed
as the hint says finishes; the steps reported are the steps run; --time-limit changes on
--resume and a resume with nothing to do says so; a NaN in a checkpoint is refused before any
step; --n-steps is in --help; a phase-scheduled gains.json runs under --init with its schedule;
every results file records its provenance. And each method's own rules on problems with known
answers: Levenberg-Marquardt's damping, CMA-ES's state across a checkpoint."""

import json
import os
import shutil

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.files.gains_file import load_schedule
from dcaljax.tuning import loop
from tune import optimize as opt
from dcaljax.tuning.methods import get

SHORT = ("--plant", "rigid", "--n-steps", "400", "--eval-seeds", "1", "--no-plots", "--method", "adam")  # ideal plant


def _main(*args):
    return opt.main([*args, *SHORT]) if "--resume" not in args else opt.main(list(args))


def _tree(folder):
    """{relative path: bytes} of every file below folder, and the folders themselves."""
    out = {}
    for root, ds, fs in os.walk(folder):
        for d in ds:
            out[os.path.relpath(os.path.join(root, d), folder) + "/"] = None
        for f in fs:
            with open(os.path.join(root, f), "rb") as fh:
                out[os.path.relpath(os.path.join(root, f), folder)] = fh.read()
    return out


def _json(path):
    with open(path) as f:
        return json.load(f)


@pytest.fixture(scope="module")
def finished(tmp_path_factory):
    """A finished 2-step run."""
    out = tmp_path_factory.mktemp("fin") / "run"
    assert _main("--steps", "2", "--out", str(out)) == 0
    return out


def _copy(src, tmp_path, name="run"):
    dst = tmp_path / name
    shutil.copytree(src, dst)
    return dst


@pytest.mark.slow
def test_resume_of_a_finished_run_holding_a_user_file_moves_nothing(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    (out / "notes.txt").write_text("mine")
    (out / "empty_dir").mkdir()
    before = _tree(out)
    assert _main("--resume", str(out), "--steps", "4") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "notes.txt" in err[0] and "nothing was changed" in err[0], err
    assert _tree(out) == before and not os.path.exists(str(out) + ".partial")


@pytest.mark.slow
def test_interrupted_overwrite_run_resumed_as_the_hint_says_finishes(finished, tmp_path, capsys):
    out = _copy(finished, tmp_path)
    assert _main("--steps", "3", "--out", str(out), "--overwrite", "--halt-after", "1") == 0
    hint = capsys.readouterr().out
    assert f"--resume {out}" in hint and os.path.isdir(str(out) + ".partial")
    assert _json(out / "results.json")["steps"] == 2  # the old run is still there
    assert _main("--resume", str(out)) == 0
    assert _json(out / "results.json")["steps"] == 3 and not os.path.exists(str(out) + ".partial")


@pytest.mark.slow
def test_resumed_run_reports_the_steps_it_ran(tmp_path):
    """Halted at step 3 of 5, resumed with --steps 2: the history holds steps 0-3, so 3 steps."""
    out = tmp_path / "run"
    assert _main("--steps", "5", "--out", str(out), "--halt-after", "3") == 0
    assert _main("--resume", str(out), "--steps", "2") == 0
    res, ck = _json(out / "results.json"), _json(out / opt.CHECKPOINT)
    assert res["steps"] == ck["step"] == len(ck["history"]) - 1 == 3 and res["steps_requested"] == 2


def test_time_limit_can_change_on_resume_and_an_idle_resume_says_so(tmp_path, capsys):
    out = tmp_path / "run"
    assert _main("--steps", "3", "--time-limit", "0.001", "--out", str(out)) == 0
    assert _json(out / "results.json")["steps"] == 1  # stopped by the limit after the first step
    before = _tree(out)
    capsys.readouterr()
    assert _main("--resume", str(out)) == 0
    said = capsys.readouterr().out
    assert "nothing to do" in said and "time limit" in said and "wrote" not in said, said
    assert _tree(out) == before
    assert _main("--resume", str(out), "--time-limit", "100000") == 0
    res = _json(out / "results.json")
    assert res["steps"] == 3 and res["stopped"] is None


def test_nan_in_a_checkpoint_is_refused_before_any_step(tmp_path, capsys):
    out = tmp_path / "run"
    assert _main("--steps", "3", "--out", str(out), "--halt-after", "1") == 0
    ck = tmp_path / "run.partial" / opt.CHECKPOINT
    s = _json(ck)
    s["m"]["u"][2] = float("nan")
    ck.write_text(json.dumps(s))
    before = _tree(tmp_path / "run.partial")
    capsys.readouterr()
    assert _main("--resume", str(out)) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "non-finite" in err[0] and "m.u[2]" in err[0], err
    assert _tree(tmp_path / "run.partial") == before


def test_n_steps_is_in_the_help(capsys):
    with pytest.raises(SystemExit):
        opt.main(["--help"])
    assert "--n-steps" in capsys.readouterr().out


@pytest.mark.slow
def test_a_scheduled_gains_file_runs_under_init_with_its_schedule(tmp_path):
    g = dj.paper_gains("rdcal_ag")
    sched = {k: [v, 1.5 * v] for k, v in g.items()}  # a value per phase: empty, carrying
    dj.save_gains(tmp_path / "s.json", "rdcal_ag", sched, schedule="carry")
    out = tmp_path / "run"
    assert _main("--init", str(tmp_path / "s.json"), "--steps", "1", "--out", str(out)) == 0
    assert _json(out / "config.json")["schedule"] == "carry"
    res = _json(out / "results.json")
    assert res["start_gains"] == sched  # started from the file's per-phase gains
    name, tuned, schedule = load_schedule(out / "gains.json")
    assert name == "rdcal_ag" and schedule == "carry" and np.shape(tuned["K"]) == (2,)


@pytest.mark.slow
def test_results_record_their_provenance(finished):
    p = _json(finished / "results.json")["provenance"]
    assert p["jax"] == jax.__version__ and p["dcaljax"] and p["devices"] >= 1
    assert p["config"] == _json(finished / "config.json")
    assert p["commit"] is None or len(p["commit"].removesuffix("-dirty")) == 40


@pytest.mark.slow
def test_gains_as_python_lists_work_under_jit():
    robot, sc = dj.T3KR(), dj.scenario("S1")
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=60)
    g = dj.paper_gains("dcal")
    lists = {k: [v] * 4 for k, v in g.items()}
    run = lambda gains: jax.jit(lambda k: dj.simulate(robot, "dcal", gains, sc, k, task).X)(jax.random.key(1))
    np.testing.assert_array_equal(np.asarray(run(lists)), np.asarray(run({k: np.full(4, v) for k, v in g.items()})))


# ------------------------------------------------------------------ the methods' own rules


class _LeastSquares:
    """loss |A u - b|^2 with its exact Gauss-Newton model: minimum at u* = A^-1 b."""

    names = ("toy",)
    A = np.array([[2.0, 0.5], [0.0, 1.0]])
    b = np.array([1.0, -0.5])

    def _r(self, u):
        return self.A @ np.asarray(u, float) - self.b

    def loss(self, u):
        return float(self._r(u) @ self._r(u)), {}

    def batch_loss(self, U):
        return np.array([self.loss(u)[0] for u in np.asarray(U)])

    def gauss_newton(self, u):
        r = self._r(u)
        return float(r @ r), 2 * self.A.T @ r, 2 * self.A.T @ self.A, {}


def test_lm_damping_falls_after_an_accepted_step_and_rises_after_a_rejected_one():
    obj, m = _LeastSquares(), get("lm")
    opts = {**m.defaults, "warmup": 0, "popsize": 8}
    u_star = np.linalg.solve(obj.A, obj.b)
    st, _ = m.init(obj, u_star + np.array([0.6, -0.4]), opts)
    mu0 = st["mu"]
    st, ev = m.step(obj, st, opts)  # the least damped (Gauss-Newton) step reaches the minimum
    assert ev.accepted and st["mu"] < mu0
    np.testing.assert_allclose(st["u"], u_star, atol=1e-3)
    st, _ = m.init(obj, u_star, opts)  # at the minimum no candidate lowers the loss
    st, ev = m.step(obj, st, opts)
    assert ev.rejected and st["mu"] == pytest.approx(mu0 * opts["mu_up"])


class _Bowl:
    """A quadratic bowl that records every candidate it scores."""

    names = ("toy",)

    def __init__(self):
        self.asked = []

    def loss(self, u):
        return float(np.sum((np.asarray(u) - 1.0) ** 2)), {}

    def batch_loss(self, U):
        self.asked.append(np.asarray(U).tolist())
        return np.sum((np.asarray(U) - 1.0) ** 2, 1)


def test_cma_es_state_survives_a_checkpoint():
    """4 generations in one go, and 2 + 2 with the loop state through JSON (as checkpoint.json):
    the same candidates, bit for bit, and the same best point."""
    pytest.importorskip("cma")
    m = get("cmaes")
    opts = {**m.defaults, "popsize": 6, "seed": 3}
    quiet = lambda s: None
    full = _Bowl()
    a = loop.run(m, full, loop.start("cmaes", m, full, np.zeros(3), opts, log=quiet), 4, opts=opts, log=quiet)
    cut = _Bowl()
    s = loop.run(m, cut, loop.start("cmaes", m, cut, np.zeros(3), opts, log=quiet), 2, opts=opts, log=quiet)
    np.random.seed(12345)  # anything in between that draws from NumPy's global generator
    np.random.standard_normal(7)
    s = json.loads(json.dumps(s))
    b = loop.run(m, cut, s, 4, opts=opts, log=quiet)
    assert cut.asked == full.asked and len(full.asked) == 4
    assert b["best_u"] == a["best_u"] and b["best_loss"] == a["best_loss"]
