"""Happy paths of every command line, each on a small problem, and the numbers they report
checked against a direct `dj.simulate` of the same run.

`python -m dcaljax.cli.paper` has no horizon option: it runs one law on S1 with one noise seed on
the full task. The tuner runs on its hidden short horizon (--n-steps, as tests/test_tune.py).
The commands start together (one fixture) so that their imports and compilations overlap.
"""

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
from dcaljax.studies import montecarlo as mc
from dcaljax.studies import paper
from dcaljax.files.gains_file import load_gains, save_gains
from dcaljax.model.trajectory import default_horizon
from dcaljax.tuning import Objective, make_space, to_params
from dcaljax.tuning import loop
from dcaljax.tuning.methods import get
from dcaljax.tuning.objective import training_keys, truncate_task

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
N_TUNE, N_MC = 400, 600
RTOL = 1e-9  # the same program compiled in another process / batch shape: reassociation only
INIT = {**dj.paper_gains("rdcal_ag"), "K": 30.0, "Lambda_pm": 1500.0}  # a good start (K x 0.1: smooth loss)
TUNED = ("Lambda_pm", "Lambda_p_bar", "K")
BOX = 1.5


def _commands(tmp):
    common = ["--n-steps", str(N_TUNE), "--eval-seeds", "1", "--no-plots"]
    return {
        "paper": [
            "-m",
            "dcaljax.cli.paper",
            "--scenarios",
            "S1",
            "--controllers",
            "rdcal_ag",
            "--seeds",
            "1",
            "--no-figures",
            "--out",
            str(tmp / "paper"),
        ],
        "mc": [
            "-m",
            "dcaljax.cli.montecarlo",
            "--n",
            "2",
            "--controllers",
            "dcal_sliding",
            "--n-steps",
            str(N_MC),
            "--seed",
            "3",
            "--no-plots",
            "--out",
            str(tmp / "mc"),
        ],
        "tune": [
            "-m",
            "tune.optimize",
            "--plant",
            "rigid",
            "--init",
            str(tmp / "init.json"),
            "--tune",
            ",".join(TUNED),
            "--box",
            str(BOX),
            "--steps",
            "3",
            "--out",
            str(tmp / "tune"),
            *common,
        ],
        "mc_tune": [
            "-m",
            "tune.optimize",
            "--controller",
            "dcal_sliding",
            "--monte-carlo",
            "2",
            "--steps",
            "1",
            "--out",
            str(tmp / "mc_tune"),
            *common,
        ],
    }


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("cli")
    save_gains(tmp / "init.json", "rdcal_ag", INIT)
    procs = {
        k: subprocess.Popen([sys.executable, *c], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        for k, c in _commands(tmp).items()
    }
    yield tmp, procs
    for p in procs.values():  # a test that failed early leaves no command running
        if p.poll() is None:
            p.kill()
            p.communicate()


def _ok(runs, name):
    tmp, procs = runs
    out, err = procs[name].communicate(timeout=1800)
    rc = procs[name].returncode
    assert rc == 0, (name, out[-2000:], err[-3000:])
    return tmp, out, err


def _history(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.mark.slow
def test_paper_study_reports_the_simulated_rmse(runs, robot):
    tmp, out, _ = _ok(runs, "paper")
    assert "Table 3" in out
    with open(tmp / "paper" / "table3.json") as f:
        doc = json.load(f)
    r = doc["results"]["rdcal_ag"]["S1"]
    assert doc["devices"] == os.cpu_count()  # the default: one host device per core
    sc = dj.scenario("S1")
    key = jax.random.split(jax.random.key(paper.SEED0), 1)[0]  # the study's first noise seed
    direct = dj.simulate(robot, "rdcal_ag", dj.paper_gains("rdcal_ag"), sc, key, record=False)
    assert r["seeds"] == 1 and r["diverged"] == 0
    assert r["rmse_tc_mm"][0] == pytest.approx(float(dj.rmse_cartesian(direct)), rel=RTOL)
    assert r["rmse_j_deg"][0] == pytest.approx(float(dj.rmse_joint(direct)), rel=RTOL)


@pytest.mark.slow
def test_montecarlo_reports_the_simulated_runs(runs, robot):
    tmp, _, _ = _ok(runs, "mc")
    rows = list(csv.DictReader(open(tmp / "mc" / "samples.csv")))
    assert len(rows) == 2
    cfg = json.load(open(tmp / "mc" / "results.json"))["config"]
    assert (cfg["devices"], cfg["processes"]) == (os.cpu_count(), 1)  # one host device per core by default
    root = jax.random.key(3)
    scs = mc.sample_scenarios(jax.random.fold_in(root, 0), 2)
    for i, row in enumerate(rows):
        sc = jax.tree_util.tree_map(lambda a: a[i], scs)
        task = dj.pick_and_throw(sc.a_max, robot, n_steps=N_MC)
        out = dj.simulate(
            robot,
            "dcal_sliding",
            dj.paper_gains("dcal_sliding"),
            sc,
            jax.random.fold_in(jax.random.fold_in(root, 1), i),
            task,
            record=False,
        )
        assert float(row["a_max_g"]) == pytest.approx(float(sc.a_max) / 9.81, rel=1e-9)
        assert float(row["dcal_sliding_rmse_cartesian_mm"]) == pytest.approx(float(dj.rmse_cartesian(out)), rel=RTOL)


@pytest.mark.slow
def test_tuner_init_tune_box(runs, robot):
    """--init (a good start), --tune (three gains), --box: the untuned gains are the start's,
    bit for bit; the tuned ones moved and stay within [g0 / F, g0 F]; step 0 of history.csv is
    the training RMSE of the start gains, which a direct simulation reproduces."""
    tmp, _, _ = _ok(runs, "tune")
    name, g = load_gains(tmp / "tune" / "gains.json")
    assert name == "rdcal_ag"
    for k, v in INIT.items():
        if k in TUNED:
            assert INIT[k] / BOX * (1 - 1e-12) <= g[k] <= INIT[k] * BOX * (1 + 1e-12), (k, g[k])
        else:
            assert g[k] == v, k
    assert any(g[k] != INIT[k] for k in TUNED)
    h = _history(tmp / "tune" / "history.csv")
    assert len(h) >= 2 and int(h[0]["step"]) == 0
    keys = training_keys(0, 2)
    for i, s in enumerate(("S1", "S2")):
        sc = dj.scenario(s)
        task = truncate_task(dj.pick_and_throw(sc.a_max, robot, n_steps=default_horizon()), N_TUNE)
        out = dj.simulate(robot, "rdcal_ag", INIT, sc, keys[i], task, record=False)
        assert float(h[0][f"rmse_tc_{s}"]) == pytest.approx(float(dj.rmse_cartesian(out)), rel=1e-8)  # 10 digits


@pytest.mark.slow
def test_tuner_controller_all(tmp_path, monkeypatch):
    """--controller all, in this process with the list of laws cut to two (every law of
    dcaljax.sim.controllers.NAMES, 11 with the RISE variants, would take minutes): one folder per law
    with its gains, and the comparison."""
    from tune import optimize as opt

    laws = ("dcal", "dcal_sliding")
    monkeypatch.setattr(dj.sim.controllers, "NAMES", laws)
    out = tmp_path / "all"
    assert (
        opt.main(
            [
                "--controller",
                "all",
                "--steps",
                "1",
                "--scenarios",
                "S1",
                "--out",
                str(out),
                "--n-steps",
                str(N_TUNE),
                "--eval-seeds",
                "1",
                "--no-plots",
            ]
        )
        == 0
    )
    for law in laws:
        name, g = load_gains(out / law / "gains.json")
        assert name == law and set(g) == set(dj.sim.controllers.gain_names(law))
        assert all(np.isfinite(v).all() for v in map(np.asarray, g.values()))
    assert (out / "comparison.md").stat().st_size > 100


@pytest.mark.slow
def test_tuner_monte_carlo(runs):
    tmp, _, _ = _ok(runs, "mc_tune")
    name, g = load_gains(tmp / "mc_tune" / "gains.json")
    assert name == "dcal_sliding"
    h = _history(tmp / "mc_tune" / "history.csv")
    assert len(h) >= 2 and all(np.isfinite(float(r["loss"])) for r in h if int(r.get("accepted", 1)))


@pytest.fixture(scope="module")
def short_objective():
    space = make_space("dcal_sliding", tune=("Lambda_p", "Lambda_v", "beta"))
    return Objective(space, ("S1",), n_steps=N_TUNE), np.asarray(to_params(space, space.base_gains()))


def _search(obj, u0, method, steps, **opts):
    """`steps` iterations of a derivative-free method of tune/methods in tune/loop."""
    m = get(method)
    o = {**m.defaults, **opts}
    st = loop.start(method, m, obj, u0, o, log=lambda s: None)
    return loop.run(m, obj, st, steps, opts=o, log=lambda s: None)


def _check_search(st, obj, u0):
    """Rollouts grow, the best loss never rises, and it is the loss at the best point."""
    h = st["history"]
    assert np.all(np.diff([r["rollouts"] for r in h]) > 0)
    best = np.minimum.accumulate([r["loss"] for r in h])
    assert np.all(np.diff(best) <= 0) and np.isfinite(best[-1])
    assert float(obj.loss(jnp.asarray(st["best_u"]))[0]) == pytest.approx(st["best_loss"], rel=RTOL)
    assert st["best_loss"] <= float(obj.loss(jnp.asarray(u0))[0])


@pytest.mark.slow
def test_random_search(short_objective):
    obj, u0 = short_objective
    st = _search(obj, u0, "random", 5, sigma=0.3, popsize=8, seed=1)
    assert st["rollouts"] == 1 + 5 * 8  # the start, then 8 candidates x 1 scenario per iteration
    _check_search(st, obj, u0)


@pytest.mark.slow
def test_cma_es(short_objective):
    pytest.importorskip("cma")  # the bench extra
    obj, u0 = short_objective
    st = _search(obj, u0, "cmaes", 5, sigma0=0.3, popsize=8, seed=1)
    _check_search(st, obj, u0)
