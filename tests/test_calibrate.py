"""Adaptation-law options of adaptive RISE and the normalised reading (hand-computed steps),
the default law unchanged, the calibration objective's gradient, paper_fit()."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax import controllers as ctl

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
    integ = sum((DT * (ks1 * g["alpha2"] * e2[j] + g["beta"] * np.tanh(e2[j] / g["eps"])) for j in range(k)),
                np.zeros(4))
    return ks1 * (e2[k] - e2[0]) + integ


def test_default_arise_step_is_eq14_with_m_hat_dot_K_W_e2():
    taus, st, refs, meas = _run("arise", G, 3)
    e2 = [_e2(r, m, G["alpha1"]) for r, m in zip(refs, meas)]
    m = [0.3]
    for k in range(3):
        m.append(m[-1] + DT * G["K"] * refs[k].W @ e2[k])
    for k in range(3):
        np.testing.assert_allclose(taus[k], refs[k].W * m[k] + refs[k].ff + _rise_feedback(refs, meas, G, k),
                                   rtol=1e-12)
    np.testing.assert_allclose(float(st["m_hat"]), m[3], rtol=1e-12)


@pytest.mark.parametrize("name, derivative, norm", [("arise_r", False, False), ("arise_rd", True, False),
                                                    ("arise_r_nrm", False, True), ("arise_rd_nrm", True, True)])
def test_r_driven_rise_equals_euler_of_K_V_r(name, derivative, norm):
    """By parts, m_hat_k = m_hat_k-1 + K V_k-1 . (e2_k - e2_k-1 + dt alpha2 e2_k-1): the Euler step
    of m_hat' = K V^T (e2' + alpha2 e2), with V = W (or its backward difference), / sqrt(1 + |W|^2)."""
    n = 5
    taus, st, refs, meas = _run(name, G, n)
    e2 = [_e2(r, m, G["alpha1"]) for r, m in zip(refs, meas)]
    V = [np.zeros(4) if (derivative and k == 0) else
         ((refs[k].W - refs[k - 1].W) / DT if derivative else refs[k].W) for k in range(n)]
    if norm:
        V = [v / np.sqrt(1 + refs[k].W @ refs[k].W) for k, v in enumerate(V)]
    m = [0.3]  # m_hat_0 = m_hat(t0): the proportional part K (V e2 - V0 e2_0) is zero at t0
    for k in range(1, n):
        m.append(m[-1] + G["K"] * V[k - 1] @ (e2[k] - e2[k - 1] + DT * G["alpha2"] * e2[k - 1]))
    for k in range(n):
        np.testing.assert_allclose(taus[k], refs[k].W * m[k] + refs[k].ff + _rise_feedback(refs, meas, G, k),
                                   rtol=1e-8, atol=1e-12)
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


@pytest.mark.parametrize("variant, base", [("arise_r", "arise"), ("arise_rd", "arise"), ("arise_r_nrm", "arise"),
                                           ("dcal_nrm", "dcal"), ("rdcal_ag_nrm", "rdcal_ag"),
                                           ("arise_nrm", "arise")])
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


def test_objective_gradient_matches_finite_differences():
    """Where the loss is smooth (a short task: rest, then the start of the first move), the
    forward-mode derivative of the calibration loss along a direction of the six parameters
    matches central differences."""
    from tune import calibration as cal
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
    from dcaljax.trajectory import check_geometry, default_geometry
    from tune import calibration as cal
    u = cal.unit(cal.DEFAULT)
    assert np.all((u >= 0) & (u <= 1))
    pr = {p.name: p for p in cal.PARAMS}
    for R in (pr["R"].lo, pr["R"].hi):
        for r in (pr["r"].lo, pr["r"].hi):
            check_geometry(dj.T3KR(R=R, r=r), default_geometry())  # raises if a waypoint is out of reach
    np.testing.assert_allclose({k: float(v) for k, v in cal.params(u).items()}["noise_std"], cal.DEFAULT["noise_std"])


def test_paper_fit_is_the_calibrated_model_and_leaves_the_default_alone():
    from tune import calibration as cal
    fit = dj.paper_fit()
    assert set(fit.scenarios) == {"S1", "S2"} and set(fit.laws) == set(fit.gains) == {"dcal", "arise", "rdcal_ag"}
    for law, name in fit.laws.items():
        ctl.validate_gains(name, fit.gains[law])
        table2 = dj.paper_gains(name)
        assert {k: v for k, v in fit.gains[law].items() if k != "eps"} == {k: v for k, v in table2.items() if k != "eps"}
    # The same model as the calibration's at the fitted point.
    F = dj.fit.FIT
    units = "normalised" if F["units"] else "kg"
    rd = cal.Reading("motor" if F["I_act_factor"] > 1 else "joint", "+10 %" if F["I_arm_error"] > 0 else "-10 %",
                     "clipped" if F["saturate"] else "unclipped", units)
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
        "alpha1": 150.0, "alpha2": 0.3, "Ks": 22.0, "beta": 2.5, "K": 180.0}
    assert dj.T3KR().R == 0.30 and dj.T3KR().I_act == 0.000969 and float(dj.scenario("S1").noise_std) == 1e-5
    task = dj.pick_and_throw(4.2 * 9.81, fit.robot, n_steps=200)
    out = dj.simulate(fit.robot, fit.laws["rdcal_ag"], fit.gains["rdcal_ag"], fit.scenarios["S1"], jax.random.key(0), task)
    assert not bool(out.diverged)


@pytest.mark.parametrize("args, msg", [(["--popsize", "2"], "--popsize"), (["--generations", "0"], "--generations"),
                                       (["--bogus"], "unrecognized"), (["--seeds", "x"], "--seeds"),
                                       (["--n-steps", "99999999999999999999"], "--n-steps")])
def test_cli_bad_input_exits_2_with_one_line(capsys, tmp_path, args, msg):
    from tune import calibrate
    assert calibrate.main(args + ["--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and msg in err[0] and "Traceback" not in err[0], err
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()


def test_missing_cma_is_a_clear_error(monkeypatch):
    import sys
    from tune.methods.cmaes import require_cma
    monkeypatch.setitem(sys.modules, "cma", None)  # import cma raises ImportError
    with pytest.raises(ValueError, match=r"pip install -e \".\[bench\]\""):
        require_cma()
