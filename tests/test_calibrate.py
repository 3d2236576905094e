"""Adaptation-law options of adaptive RISE and the normalised reading (hand-computed steps),
the default law unchanged, the calibration objective's gradient, paper_fit()."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.sim import controllers as ctl

DT = 4e-4
G = {"alpha1": 150.0, "alpha2": 0.3, "Ks": 22.0, "beta": 2.5, "K": 180.0, "eps": 0.05}


def _refs(n, seed=0):
    """n random reference samples and measurements (4 joints)."""
    r = np.random.default_rng(seed)
    refs, meas = [], []
    for _ in range(n):
        refs.append(ctl.Ref(*(r.normal(size=4) * s for s in (1, 1, 1, 3, 1))))
        meas.append(ctl.Meas(refs[-1].q + 1e-3 * r.normal(size=4), refs[-1].qd + 1e-2 * r.normal(size=4)))
    return refs, meas


def _run(name, gains, n, m_hat0=0.3):
    law = ctl.get(name)
    model = ctl.Model(jnp.ones(4), jnp.ones(4), jnp.asarray(m_hat0))
    refs, meas = _refs(n)
    st = law.init(gains, model, refs[0])
    taus = []
    for ref, me in zip(refs, meas):
        tau, st = law.step(gains, st, me, ref, model, DT)
        taus.append(np.asarray(tau))
    return taus, st, refs, meas


def _e2(ref, me, a1):
    return (ref.qd - me.qd) + a1 * (ref.q - me.q)


def _rise_feedback(refs, meas, g, k):
    """(Ks + 1)(e2_k - e2_0) + sum_{j<k} dt [(Ks + 1) alpha2 e2_j + beta tanh(e2_j / eps)]."""
    e2 = [_e2(r, m, g["alpha1"]) for r, m in zip(refs, meas)]
    ks1 = g["Ks"] + 1
    integ = sum(
        (DT * (ks1 * g["alpha2"] * e2[j] + g["beta"] * np.tanh(e2[j] / g["eps"])) for j in range(k)), np.zeros(4)
    )
    return ks1 * (e2[k] - e2[0]) + integ


def test_default_arise_step_is_eq14_with_m_hat_dot_K_W_e2():
    taus, st, refs, meas = _run("arise", G, 3)
    e2 = [_e2(r, m, G["alpha1"]) for r, m in zip(refs, meas)]
    m = [0.3]
    for k in range(3):
        m.append(m[-1] + DT * G["K"] * refs[k].W @ e2[k])
    for k in range(3):
        np.testing.assert_allclose(
            taus[k], refs[k].W * m[k] + refs[k].ff + _rise_feedback(refs, meas, G, k), rtol=1e-12
        )
    np.testing.assert_allclose(float(st["m_hat"]), m[3], rtol=1e-12)


@pytest.mark.parametrize(
    "name, derivative, norm",
    [("arise_r", False, False), ("arise_rd", True, False), ("arise_r_nrm", False, True), ("arise_rd_nrm", True, True)],
)
def test_r_driven_rise_equals_euler_of_K_V_r(name, derivative, norm):
    """By parts, m_hat_k = m_hat_k-1 + K V_k-1 . (e2_k - e2_k-1 + dt alpha2 e2_k-1): the Euler step
    of m_hat' = K V^T (e2' + alpha2 e2), with V = W (or its backward difference), / sqrt(1 + |W|^2)."""
    n = 5
    taus, st, refs, meas = _run(name, G, n)
    e2 = [_e2(r, m, G["alpha1"]) for r, m in zip(refs, meas)]
    V = [
        np.zeros(4) if (derivative and k == 0) else ((refs[k].W - refs[k - 1].W) / DT if derivative else refs[k].W)
        for k in range(n)
    ]
    if norm:
        V = [v / np.sqrt(1 + refs[k].W @ refs[k].W) for k, v in enumerate(V)]
    m = [0.3]  # m_hat_0 = m_hat(t0): the proportional part K (V e2 - V0 e2_0) is zero at t0
    for k in range(1, n):
        m.append(m[-1] + G["K"] * V[k - 1] @ (e2[k] - e2[k - 1] + DT * G["alpha2"] * e2[k - 1]))
    for k in range(n):
        np.testing.assert_allclose(
            taus[k], refs[k].W * m[k] + refs[k].ff + _rise_feedback(refs, meas, G, k), rtol=1e-8, atol=1e-12
        )
    np.testing.assert_allclose(float(st["m_hat"]), m[-1], rtol=1e-8)


@pytest.mark.parametrize("name", ["arise_r", "arise_rd_nrm"])
def test_per_joint_K_equal_on_every_joint_is_the_scalar_K(name):
    g = dict(G)
    t1, s1, _, _ = _run(name, g, 4)
    t2, s2, _, _ = _run(name, {**g, "K": jnp.full(4, g["K"])}, 4)
    np.testing.assert_allclose(np.array(t2), np.array(t1), rtol=1e-12)
    assert np.shape(s2["m_hat"]) == ()


def test_normalised_reading_divides_K_by_one_plus_W2():
    g = dj.paper_gains("dcal")
    taus, st, refs, meas = _run("dcal_nrm", g, 2)
    m = 0.3
    for ref, me in zip(refs, meas):
        e = ref.q - me.q
        ev = (ref.qd - me.qd) + g["lam"] * e
        m = m + DT * g["K"] / (1 + ref.W @ ref.W) * ref.W @ ev
    np.testing.assert_allclose(float(st["m_hat"]), m, rtol=1e-12)
    # Everything but the adaptation is DCAL's: the first torque (same m_hat(0)) is identical.
    t0, _, _, _ = _run("dcal", g, 1)
    np.testing.assert_array_equal(taus[0], t0[0])


@pytest.mark.parametrize(
    "variant, base",
    [
        ("arise_r", "arise"),
        ("arise_rd", "arise"),
        ("arise_r_nrm", "arise"),
        ("dcal_nrm", "dcal"),
        ("rdcal_ag_nrm", "rdcal_ag"),
        ("arise_nrm", "arise"),
    ],
)
@pytest.mark.slow
def test_options_with_K_zero_are_the_law_itself(variant, base):
    """With K = 0 an adaptation option changes nothing: the closed loop is the base law's, bit for bit."""
    robot = dj.T3KR()
    task = dj.pick_and_throw(4.2 * 9.81, robot, n_steps=300)
    sc = dj.scenario("S1")
    g = {**dj.paper_gains(base), "K": 0.0}
    a = dj.simulate(robot, variant, g, sc, jax.random.key(3), task)
    b = dj.simulate(robot, base, g, sc, jax.random.key(3), task)
    np.testing.assert_array_equal(np.asarray(a.X), np.asarray(b.X))
    assert dj.paper_gains(variant) == dj.paper_gains(base)


@pytest.mark.slow
def test_objective_gradient_matches_finite_differences():
    """Where the loss is smooth (a short task: rest, then the start of the first move), the
    forward-mode derivative of the calibration loss along a direction of the six parameters
    matches central differences."""
    from dcaljax.studies import calibration as cal

    rd = cal.Reading("joint", "+10 %", "unclipped", "kg")
    keys = jax.random.split(jax.random.key(0), 1)
    f = jax.jit(lambda u: cal.objective(u, rd, "e2", keys, 300, laws=("rdcal_ag",), scenarios=("S1",)))
    u0 = jnp.asarray(cal.unit(cal.DEFAULT)) * 0.8 + 0.1
    d = jnp.asarray(np.random.default_rng(1).normal(size=6))
    _, jv = jax.jit(lambda u: jax.jvp(f, (u,), (d,)))(u0)
    h = 1e-4
    fd = (f(u0 + h * d) - f(u0 - h * d)) / (2 * h)
    assert abs(float(jv)) > 1e-3  # the loss does depend on the parameters here
    np.testing.assert_allclose(float(jv), float(fd), rtol=1e-4)


def test_bounds_are_admissible_and_reach_the_task():
    """Every corner of the (R, r) bounds reaches every waypoint; the default lies inside the bounds."""
    from dcaljax.model.trajectory import check_geometry, default_geometry
    from dcaljax.studies import calibration as cal

    u = cal.unit(cal.DEFAULT)
    assert np.all((u >= 0) & (u <= 1))
    pr = {p.name: p for p in cal.PARAMS}
    for R in (pr["R"].lo, pr["R"].hi):
        for r in (pr["r"].lo, pr["r"].hi):
            check_geometry(dj.T3KR(R=R, r=r), default_geometry())  # raises if a waypoint is out of reach
    np.testing.assert_allclose({k: float(v) for k, v in cal.params(u).items()}["noise_std"], cal.DEFAULT["noise_std"])


@pytest.mark.slow
def test_paper_fit_is_the_calibrated_model_and_leaves_the_default_alone():
    from dcaljax.studies import calibration as cal

    fit = dj.paper_fit()
    assert set(fit.scenarios) == {"S1", "S2"} and set(fit.laws) == set(fit.gains) == {"dcal", "arise", "rdcal_ag"}
    for law, name in fit.laws.items():
        ctl.validate_gains(name, fit.gains[law])
        table2 = dj.paper_gains(name)
        assert {k: v for k, v in fit.gains[law].items() if k != "eps"} == {
            k: v for k, v in table2.items() if k != "eps"
        }
    # The same model as the calibration's at the fitted point.
    from dcaljax.studies.paper_fit import FIT as F

    units = "normalised" if F["units"] else "kg"
    rd = cal.Reading(
        "motor" if F["I_act_factor"] > 1 else "joint",
        "+10 %" if F["I_arm_error"] > 0 else "-10 %",
        "clipped" if F["saturate"] else "unclipped",
        units,
    )
    robot, scen, eps = cal.model({k: F[k] for k in cal.NAMES}, rd)
    la, lb = jax.tree_util.tree_leaves(robot), jax.tree_util.tree_leaves(fit.robot)
    assert len(la) == len(lb) and all(np.allclose(a, b) for a, b in zip(la, lb))
    for s in ("S1", "S2"):
        la, lb = jax.tree_util.tree_leaves(scen[s]), jax.tree_util.tree_leaves(fit.scenarios[s])
        assert len(la) == len(lb) and all(np.allclose(a, b) for a, b in zip(la, lb))
    rise = {v: k for k, v in cal.RISE.items()}[fit.laws["arise"].removesuffix("_nrm")]
    assert fit.laws == {law: cal.controller(law, units, rise) for law in cal.LAWS}
    # Table 2 as printed (adaptive RISE) and the default robot are untouched.
    assert {k: v for k, v in dj.paper_gains("arise").items() if k != "eps"} == {
        "alpha1": 150.0,
        "alpha2": 0.3,
        "Ks": 22.0,
        "beta": 2.5,
        "K": 180.0,
    }
    assert dj.T3KR().R == 0.30 and dj.T3KR().I_act == 0.000969 and float(dj.scenario("S1").noise_std) == 1e-5
    task = dj.pick_and_throw(4.2 * 9.81, fit.robot, n_steps=200)
    out = dj.simulate(
        fit.robot, fit.laws["rdcal_ag"], fit.gains["rdcal_ag"], fit.scenarios["S1"], jax.random.key(0), task
    )
    assert not bool(out.diverged)


@pytest.mark.parametrize(
    "args, msg",
    [
        (["--popsize", "2"], "--popsize"),
        (["--generations", "0"], "--generations"),
        (["--bogus"], "unrecognized"),
        (["--seeds", "x"], "--seeds"),
        (["--n-steps", "99999999999999999999"], "--n-steps"),
    ],
)
def test_cli_bad_input_exits_2_with_one_line(capsys, tmp_path, args, msg):
    from tune import calibrate

    assert calibrate.main(args + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and "Traceback" not in err[0], err
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()


def test_missing_cma_is_a_clear_error(monkeypatch):
    import sys
    from dcaljax.tuning.methods.cmaes import require_cma

    monkeypatch.setitem(sys.modules, "cma", None)  # import cma raises ImportError
    with pytest.raises(ValueError, match=r"pip install -e \".\[bench\]\""):
        require_cma()


@pytest.mark.slow
def test_ctrl_c_checkpoints_and_resume_finishes(tmp_path, monkeypatch):
    """SIGINT during CMA-ES: exit 130, one line naming --resume, no traceback, the loop's
    checkpoint in OUT.partial; --resume (in this process, the final stage on a short task) then
    finishes every stage and records the provenance."""
    import json
    import os
    import signal
    import subprocess
    import sys
    from tune import calibrate
    from dcaljax.studies import calibration

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    out = tmp_path / "cal"
    args = [
        "--out",
        str(out),
        "--n-steps",
        "100",
        "--popsize",
        "8",
        "--generations",
        "3",
        "--starts",
        "1",
        "--grad-steps",
        "1",
        "--seeds",
        "1",
        "--top",
        "1",
    ]
    p = subprocess.Popen(
        [sys.executable, "-m", "tune.calibrate", *args],
        cwd=root,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,
    )
    try:
        for line in p.stdout:
            if line.strip().startswith("step 1/3"):
                p.send_signal(signal.SIGINT)
                break
        _, err = p.communicate(timeout=1800)
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 130 and "Traceback" not in err, err[-3000:]
    last = [ln for ln in err.splitlines() if "interrupted" in ln]
    assert len(last) == 1 and f"--resume {out}" in last[0], err
    partial = tmp_path / "cal.partial"
    with open(partial / "cma-0.checkpoint.json") as f:
        assert json.load(f)["loop"]["step"] >= 1
    assert not out.exists()
    monkeypatch.setattr(calibrate, "default_horizon", lambda: 300)
    monkeypatch.setattr(calibration, "default_horizon", lambda: 300)
    assert calibrate.main(["--resume", str(out)]) == 0
    with open(out / "result.json") as f:
        r = json.load(f)
    with open(out / "cma.json") as f:
        assert [h["generation"] for h in json.load(f)[0]["history"]] == [0, 1, 2]
    assert r["provenance"]["jax"] == jax.__version__ and r["provenance"]["config"]["generations"] == 3
    assert not partial.exists()


@pytest.mark.parametrize("stop_at", [1, 25])
def test_a_stop_comes_within_one_batch(tmp_path, monkeypatch, stop_at):
    """Issue 31: tune.calibrate stopped 259 s after Ctrl-C: the screen (20 compilations and
    batched runs) and the first CMA-ES generation ran on before the first safe point. Every
    table now polls the flag between its batches: no batch starts after it (here a batch is a
    stand-in that counts itself: during the screen, and during a CMA-ES generation)."""
    from dcaljax import cli
    from dcaljax.studies import calibration
    from tune import calibrate

    calls, flag = [], [False]

    def batch(name, scen, n_steps):
        def run(U, D, keys):
            calls.append(name)
            flag[0] = len(calls) >= stop_at  # Ctrl-C during this batch
            return (
                np.ones((U.shape[0], keys.shape[0])),
                np.ones((U.shape[0], keys.shape[0])),
                np.zeros((U.shape[0], 1), bool),
            )

        return run

    monkeypatch.setattr(calibration, "_batch", batch)
    out = cli.OutputFolder(tmp_path / "cal", calibrate.NAME)
    out.begin()
    cfg = calibrate.Config(n_steps=50, popsize=4, generations=5, starts=1, grad_steps=0, seeds=1, top=1)
    assert calibrate.calibrate(cfg, out, log=lambda s: None, should_stop=lambda: flag[0]) is None
    assert len(calls) == stop_at, (stop_at, len(calls))  # not one batch after the stop
    assert (tmp_path / "cal.partial" / "bounds.json").is_file()
    assert (tmp_path / "cal.partial" / "screen.json").is_file() == (stop_at > 20)  # a finished screen is kept


def _fake_partial(folder, files):
    """An interrupted calibration's folder: its manifest, config.json and `files` ({name: doc})."""
    import json
    from dcaljax import cli
    from tune import calibrate

    folder.mkdir()
    files = {"config.json": cli.config_to_json(calibrate.Config()), **files}
    for name, doc in files.items():
        (folder / name).write_text(json.dumps(doc))
    (folder / cli.MANIFEST).write_text(json.dumps({"program": calibrate.NAME, "files": sorted(files)}))


def test_resume_refuses_a_nan_in_a_checkpoint_before_any_work(tmp_path, capsys):
    from tune import calibrate

    _fake_partial(tmp_path / "cal.partial", {"cma-0.checkpoint.json": {"loop": {"best_loss": float("nan")}}})
    assert calibrate.main(["--resume", str(tmp_path / "cal")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "non-finite" in err[0] and "loop.best_loss" in err[0], err


def test_resume_next_to_a_folder_holding_a_user_file_changes_nothing(tmp_path, capsys):
    """An interrupted --overwrite of DIR, and a user's file put into the old DIR meanwhile:
    --resume refuses before any work, and both folders stay as they were."""
    import json
    from dcaljax import cli
    from tune import calibrate

    _fake_partial(tmp_path / "cal.partial", {})
    old = tmp_path / "cal"
    old.mkdir()
    (old / "result.json").write_text("{}")
    (old / cli.MANIFEST).write_text(json.dumps({"program": calibrate.NAME, "files": ["result.json"]}))
    (old / "bounds_mine.json").write_text("mine")
    before = sorted(p.name for p in old.iterdir()), sorted(p.name for p in (tmp_path / "cal.partial").iterdir())
    assert calibrate.main(["--resume", str(old)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(old) in err[0] and ("bounds_mine.json" in err[0] or "not empty" in err[0]), err
    assert (
        sorted(p.name for p in old.iterdir()),
        sorted(p.name for p in (tmp_path / "cal.partial").iterdir()),
    ) == before


def test_resume_of_a_finished_run_says_so_and_changes_nothing(tmp_path, capsys):
    import json
    from dcaljax import cli
    from tune import calibrate

    done = tmp_path / "cal"
    done.mkdir()
    (done / "result.json").write_text("{}")
    (done / cli.MANIFEST).write_text(json.dumps({"program": calibrate.NAME, "files": ["result.json"]}))
    assert calibrate.main(["--resume", str(done)]) == 0
    assert "nothing to do" in capsys.readouterr().out
    assert sorted(p.name for p in done.iterdir()) == sorted([cli.MANIFEST, "result.json"])
    assert not (tmp_path / "cal.partial").exists()
