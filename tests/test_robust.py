"""Robust tuning: risk measures by hand, divergence and the torque constraint in the loss, the
margin bisection, the held-out summary, and the hardware sampler's opt-in draws."""

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.studies.montecarlo import sample_scenarios
from dcaljax.tuning import Objective, make_space, to_params
from dcaljax.tuning import loop
from dcaljax.tuning import margins as mg
from tune import optimize as opt
from dcaljax.tuning import risk
from dcaljax.tuning import validation as validate
from dcaljax.tuning.methods import get

N_SHORT = 400  # task samples: short rollouts, as tests/test_tune.py


# ------------------------------------------------------------------------------ risk


def test_risk_specs():
    assert risk.parse("mean") == 1.0 and risk.parse("max") == 0.0 and risk.parse("cvar:0.25") == 0.25
    for bad in ("cvar:0", "cvar:1.5", "cvar:x", "median", "cvar"):
        with pytest.raises(ValueError, match="risk"):
            risk.parse(bad)


def test_cvar_of_a_known_vector_by_hand():
    v = np.array([1.0, 5.0, 3.0, 2.0])
    assert float(risk.aggregate(v, 1.0)) == pytest.approx(11 / 4)  # mean
    assert float(risk.aggregate(v, 0.0)) == pytest.approx(5.0)  # max
    assert float(risk.aggregate(v, 0.5)) == pytest.approx((5 + 3) / 2)  # the worst 2 of 4
    # alpha S = 1.2: the worst with weight 1/1.2, the next with 0.2/1.2
    assert float(risk.aggregate(v, 0.3)) == pytest.approx((5 + 0.2 * 3) / 1.2)
    assert float(risk.aggregate(v, 0.25)) == pytest.approx(5.0)  # alpha S = 1: the worst alone
    w = np.asarray(risk.weights(v, 0.3))
    assert w.sum() == pytest.approx(1.0) and w[0] == 0 and w[3] == 0


@pytest.mark.parametrize("alpha", [1.0, 0.5, 0.0])
def test_a_non_finite_scenario_makes_every_risk_nan(alpha):
    assert np.isnan(float(risk.aggregate(np.array([1.0, np.nan, 0.5]), alpha)))


def test_risk_gradient_is_the_weighted_scenario_gradient():
    """d CVaR / dv = the weights (the subgradient the Gauss-Newton model uses)."""
    v = np.array([1.0, 5.0, 3.0, 2.0])
    g = np.asarray(jax.grad(lambda x: risk.aggregate(x, 0.3))(v))
    np.testing.assert_allclose(g, np.asarray(risk.weights(v, 0.3)), atol=1e-15)


def test_smooth_risk_specs():
    assert risk.smooth("softcvar:0.25:0.1") == ("softcvar", 0.25, 0.1) and risk.parse("softcvar:0.25:0.1") == 0.25
    assert risk.smooth("entropic:2") == ("entropic", 2.0) and risk.smooth("cvar:0.25") is None
    assert risk.label(0.25, risk.smooth("softcvar:0.25:0.1")) == "softcvar:0.25:0.1"
    for bad in ("softcvar:1:0.1", "softcvar:0:0.1", "softcvar:0.5", "softcvar:0.5:0", "entropic:0", "entropic:inf"):
        with pytest.raises(ValueError, match="risk"):
            risk.parse(bad)


def _softcvar_by_grid(v, alpha, tau):
    """min over t of t + 1/(alpha S) sum tau log(1 + exp((v - t)/tau)), on a fine grid of t (numpy)."""
    t = np.linspace(v.min() - 5, v.max() + 5, 2_000_001)[:, None]
    return np.min(t[:, 0] + np.sum(tau * np.logaddexp(0.0, (v - t) / tau), axis=1) / (alpha * v.size))


def test_smooth_risks_by_hand():
    """Soft CVaR: at v = (0, 0, 2, 2), alpha 1/2 the minimiser is t = 1 by symmetry, so R = 1 +
    tau (log(1 + e^(-1/tau)) + log(1 + e^(1/tau))); at an asymmetric v, a grid search over t.
    Entropic: log mean exp(theta v) / theta and its weights softmax(theta v)."""
    sym = np.array([0.0, 0.0, 2.0, 2.0])
    for tau in (1.0, 0.3):
        hand = 1 + tau * (np.log1p(np.exp(-1 / tau)) + np.log1p(np.exp(1 / tau)))
        assert float(risk.smooth_aggregate(sym, ("softcvar", 0.5, tau))) == pytest.approx(hand, rel=1e-12)
    v = np.array([1.0, 5.0, 3.0, 2.0])
    for alpha, tau in ((0.3, 1.0), (0.6, 0.2)):
        got = float(risk.smooth_aggregate(v, ("softcvar", alpha, tau)))
        assert got == pytest.approx(_softcvar_by_grid(v, alpha, tau), rel=1e-10)
    th = 1.5
    assert float(risk.smooth_aggregate(v, ("entropic", th))) == pytest.approx(np.log(np.mean(np.exp(th * v))) / th)
    e = np.exp(th * v)
    np.testing.assert_allclose(np.asarray(risk.smooth_weights(v, ("entropic", th))), e / e.sum(), rtol=1e-12)


@pytest.mark.parametrize("sm", [("softcvar", 0.3, 0.5), ("softcvar", 0.5, 1.0), ("entropic", 0.7)])
def test_smooth_risk_weights_and_curvature(sm):
    """The weights are dR/dl (central differences), sum to 1 and are >= 0; the curvature is
    d2R/dl2 (differences of the weights), PSD, and R(l + c) = R(l) + c makes its rows sum to 0."""
    v = np.array([1.0, 5.0, 3.0, 2.0])
    R = lambda x: float(risk.smooth_aggregate(x, sm))
    w, C = np.asarray(risk.smooth_weights(v, sm)), np.asarray(risk.smooth_curvature(v, sm))
    h, E = 1e-5, np.eye(4)
    np.testing.assert_allclose(w, [(R(v + h * e) - R(v - h * e)) / (2 * h) for e in E], rtol=1e-6)
    W = lambda x: np.asarray(risk.smooth_weights(x, sm))
    np.testing.assert_allclose(C, np.array([(W(v + h * e) - W(v - h * e)) / (2 * h) for e in E]), atol=1e-7)
    assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)
    np.testing.assert_allclose(C.sum(axis=1), 0.0, atol=1e-12)
    assert np.min(np.linalg.eigvalsh(C)) > -1e-12 and np.max(np.linalg.eigvalsh(C)) > 1e-3
    assert np.isnan(float(risk.smooth_aggregate(np.array([1.0, np.nan, 2.0]), sm)))


def test_smooth_risks_reach_the_hard_ones_in_their_limits():
    """softcvar -> CVaR_alpha as tau -> 0 (within tau log 2 / alpha: softplus exceeds (x)_+ by at
    most tau log 2 at one point), with fractional weights; entropic -> the mean as theta -> 0 and
    -> the max as theta -> inf (within log(S) / theta)."""
    v = np.array([1.0, 5.0, 3.0, 2.0, 4.5, 0.5])
    for alpha in (0.25, 0.3, 0.5, 0.75):
        hard = float(risk.aggregate(v, alpha))
        for tau in (1e-2, 1e-4, 1e-7):
            soft = float(risk.smooth_aggregate(v, ("softcvar", alpha, tau)))
            assert hard <= soft <= hard + tau * np.log(2) / alpha + 1e-12, (alpha, tau, soft, hard)
        w = np.asarray(risk.smooth_weights(v, ("softcvar", alpha, 1e-7)))
        np.testing.assert_allclose(w, np.asarray(risk.weights(v, alpha)), atol=1e-9)
    assert float(risk.smooth_aggregate(v, ("entropic", 1e-8))) == pytest.approx(v.mean(), rel=1e-7)
    for th in (10.0, 1e3):
        ent = float(risk.smooth_aggregate(v, ("entropic", th)))
        assert v.max() - np.log(v.size) / th <= ent <= v.max() + 1e-12


def test_smooth_risk_under_jit_vmap_grad():
    sm = ("softcvar", 0.25, 0.1)
    V = np.array([[1.0, 5.0, 3.0, 2.0], [0.0, 0.0, 2.0, 2.0]])
    f = jax.jit(jax.vmap(jax.value_and_grad(lambda x: risk.smooth_aggregate(x, sm))))
    val, g = f(V)
    for i in range(2):
        assert float(val[i]) == pytest.approx(float(risk.smooth_aggregate(V[i], sm)), rel=1e-14)
        np.testing.assert_allclose(np.asarray(g[i]), np.asarray(risk.smooth_weights(V[i], sm)), rtol=1e-12)


# ------------------------------------------------------------------ the robust objective


@pytest.fixture(scope="module")
def rigid_pair():
    space = make_space("rdcal_ag", tune=opt.default_tuned("rdcal_ag"))
    return space, np.asarray(to_params(space, space.base_gains()))


@pytest.mark.slow
def test_a_diverged_training_scenario_rejects_the_step(rigid_pair):
    """S1 with Table 2 is stable, S1 with 4 samples of delay diverges: the loss is NaN for every
    risk (the worst-case ranking must not drop it), and an LM step whose candidates all land
    there is refused even though it would lower S1's error and the loss it compares with is huge."""
    space, u = rigid_pair
    scs = (dj.scenario("S1"), dj.scenario("S1", delay_steps=4))
    for r in ("mean", "cvar:0.5", "max"):
        obj = Objective(space, scs, names=("S1", "S1-delay4"), n_steps=N_SHORT, risk=r)
        loss, t = obj.loss(u)
        assert list(np.asarray(t["diverged"])) == [False, True], "the planted divergence did not happen"
        assert np.isfinite(float(t["total"][0])) and np.isnan(float(loss))
        assert np.isnan(np.asarray(obj.batch_loss(u[None]))).all()
    m = get("lm")
    opts = dict(m.defaults, warmup=0, popsize=4, max_step=1e-3)
    st = dict(
        u=u.tolist(),
        loss=1e9,
        g=np.full(u.size, 1e-3).tolist(),
        H=np.eye(u.size).tolist(),
        mu=1.0,
        sigma=1.0,
        warmup_left=0,
        terms={},
    )
    st2, ev = m.step(obj, st, opts)
    assert ev.rejected and not ev.accepted and st2["u"] == st["u"]


@pytest.mark.slow
def test_torque_constraint_holds_on_every_training_scenario(rigid_pair):
    """From Table 2 with the feedback gains x 0.3 (a low peak torque), a short LM run without a
    torque term raises the peak above 1.02 x the start's (so the check can fail); with the torque
    limit lowered to that and the constraint on, every accepted point keeps every training
    scenario within it, and the run still lowers the loss."""
    space, u = rigid_pair
    u = u.copy()
    u[:6] -= np.log(1 / 0.3)
    m = get("lm")
    opts = dict(m.defaults, warmup=1, popsize=8)

    def run(robot, constrain):
        obj = Objective(space, ("S1", "S2"), robot=robot, n_steps=N_SHORT, w_tau=0.0, constrain_torque=constrain)
        st = loop.start("lm", m, obj, u, opts, log=lambda s: None)
        st = loop.run(m, obj, st, 5, opts=opts, log=lambda s: None)
        acc = [r["step"] for r in st["history"] if r["accepted"]]
        return obj, st, acc

    obj, free, _ = run(dj.T3KR(), False)
    peak0 = float(np.max(np.asarray(obj.loss(u)[1]["peak_motor"])))
    cap = 1.02 * peak0
    assert np.max(np.asarray(obj.loss(np.asarray(free["best_u"]))[1]["peak_motor"])) > cap, (
        "without the constraint the peak stayed below the cap: the test is vacuous"
    )
    obj, st, acc = run(dj.T3KR().replace(tau_max=cap), True)
    assert st["best_step"] > 0 and st["best_loss"] < st["history"][0]["loss"], "the constrained run made no progress"
    for p in (np.asarray(st["best_u"]), np.asarray(st["m"]["u"])):
        peaks = np.asarray(obj.loss(p)[1]["peak_motor"])
        assert peaks.shape == (2,) and np.all(peaks <= cap), peaks
    scored = [r["peak_motor"] for r in st["history"] if r["accepted"] and "peak_motor" in r]
    assert scored and max(scored) <= cap  # every accepted LM point (its max over the scenarios)


@pytest.mark.slow
def test_smooth_risk_gauss_newton_gradient_is_the_loss_gradient(rigid_pair):
    """With a smooth risk the Gauss-Newton model's gradient is the loss's (forward mode), its
    matrix PSD and its curvature term G^T (d2R/dl2) G non-zero: three scenarios of different
    losses (S1, S2, S1 with a delay) so that the soft CVaR's weights are spread."""
    space, u = rigid_pair
    scs = (dj.scenario("S1"), dj.scenario("S2"), dj.scenario("S1", delay_steps=1))
    kw = dict(names=("S1", "S2", "S1-d1"), n_steps=N_SHORT, w_tv=0.1)
    obj = Objective(space, scs, risk="softcvar:0.5:0.05", **kw)
    loss, g, H, t = obj.gauss_newton(u)
    l_ref, g_ref, _ = obj.value_and_grad("forward")(u)
    np.testing.assert_allclose(float(loss), float(l_ref), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-6, atol=1e-6 * float(np.max(np.abs(g_ref))))
    w = np.asarray(risk.smooth_weights(t["total"], obj.cfg.smooth))
    assert np.sum((w > 1e-3) & (w < 0.9)) >= 2, w  # not one scenario alone: the risk is smooth here
    H = np.asarray(H)
    np.testing.assert_allclose(H, H.T, rtol=1e-12, atol=1e-14 * np.max(np.abs(H)))
    assert np.min(np.linalg.eigvalsh(H)) >= -1e-10 * np.max(np.abs(H))
    hard = Objective(space, scs, risk="cvar:0.5", **kw)
    assert hard.cfg.smooth is None and obj.risk == "softcvar:0.5:0.05"


@pytest.mark.slow
def test_torque_residual_keeps_every_training_scenario_within_the_limit(rigid_pair):
    """The torque limit as least squares (no barrier): from Table 2 with the feedback gains x 0.3,
    a short LM run without any torque term raises the peak above 1.02 x the start's; with the
    limit lowered to that and the torque residual on, the loss stays finite beyond the limit
    (no +inf: the residual is what holds it), and the run ends, and accepts every point, with
    every training scenario within the limit while lowering the loss."""
    space, u = rigid_pair
    u = u.copy()
    u[:6] -= np.log(1 / 0.3)
    m = get("lm")
    opts = dict(m.defaults, warmup=1, popsize=8)

    def run(robot, w_c):
        obj = Objective(space, ("S1", "S2"), robot=robot, n_steps=N_SHORT, w_tau=0.0, torque_residual=w_c)
        st = loop.start("lm", m, obj, u, opts, log=lambda s: None)
        return obj, loop.run(m, obj, st, 5, opts=opts, log=lambda s: None)

    obj, free = run(dj.T3KR(), 0.0)
    peak0 = float(np.max(np.asarray(obj.loss(u)[1]["peak_motor"])))
    cap = 1.02 * peak0
    over = np.asarray(free["best_u"])
    assert np.max(np.asarray(obj.loss(over)[1]["peak_motor"])) > cap, "without a torque term the peak stayed low"
    obj, st = run(dj.T3KR().replace(tau_max=cap), 1e3)
    assert obj.tau_cap is None and obj.cfg.tau_res == (1e3, cap)
    loss_over, t_over = obj.loss(over)
    assert np.isfinite(float(loss_over)) and float(np.sum(t_over["con"])) > 0  # finite beyond the cap
    assert float(loss_over) > float(risk.aggregate(t_over["total"], 1.0))  # the residual term counts
    assert st["best_step"] > 0 and st["best_loss"] < st["history"][0]["loss"], "the run made no progress"
    for p in (np.asarray(st["best_u"]), np.asarray(st["m"]["u"])):
        peaks = np.asarray(obj.loss(p)[1]["peak_motor"])
        assert peaks.shape == (2,) and np.all(peaks <= cap), (peaks, cap)
    scored = [r["peak_motor"] for r in st["history"] if r["accepted"] and "peak_motor" in r]
    assert scored and max(scored) <= cap, (scored, cap)


@pytest.mark.slow
def test_torque_residual_gauss_newton_gradient_is_the_loss_gradient(rigid_pair):
    """The residuals' Jacobian gives the loss's gradient (forward mode) with the residual active."""
    space, u = rigid_pair
    obj0 = Objective(space, ("S1", "S2"), n_steps=N_SHORT)
    cap = 0.9 * float(np.max(np.asarray(obj0.loss(u)[1]["peak_motor"])))
    obj = Objective(space, ("S1", "S2"), robot=dj.T3KR().replace(tau_max=cap), n_steps=N_SHORT, torque_residual=10.0)
    loss, g, H, t = obj.gauss_newton(u)
    l_ref, g_ref, _ = obj.value_and_grad("forward")(u)
    assert float(np.sum(t["con"])) > 0
    np.testing.assert_allclose(float(loss), float(l_ref), rtol=1e-10)  # two programs: round-off (1.1e-12 seen)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g_ref), rtol=1e-6, atol=1e-6 * float(np.max(np.abs(g_ref))))


# ------------------------------------------------------------------------ the margins


def test_bisection_finds_a_planted_threshold():
    x = mg.bisect(lambda v: v > 0.37, 1.0, 0.0, 1e-4)
    assert 0.37 <= x <= 0.37 + 1e-4
    a = mg.bisect(lambda v: v < 2.5, 1.0, 16.0, 1e-3, log=True)
    assert 2.5 * np.exp(-1e-3) <= a < 2.5
    assert mg.bisect_int(lambda d: d <= 3, 1, 8) == 3
    assert mg.bisect_int(lambda d: d <= 1, 1, 8) == 1
    calls = []
    mg.bisect_int(lambda d: calls.append(d) or d <= 5, 1, 8)
    assert len(calls) <= 3  # a bisection, not a scan


def test_feedback_gains_leave_out_the_adaptation_and_the_filter():
    assert mg.feedback_names("rdcal_ag") == ("Lambda_pm", "Lambda_p_bar", "Lambda_vm", "Lambda_v_bar", "sigma", "beta")


# ------------------------------------------------------------------------ validation


def test_held_out_summary_by_hand():
    runs = {
        "rmse_tc": np.array([1.0, 2.0, np.nan, 4.0]),
        "peak_motor": np.array([10.0, 30.0, np.nan, 20.0]),
        "diverged": np.array([False, False, True, False]),
    }
    s = validate.summarize(runs, 28.9)
    assert s["n_diverged"] == 1 and s["rmse_tc_mean"] == pytest.approx(7 / 3)
    assert s["rmse_tc_max"] == 4.0 and s["rmse_tc_p95"] == pytest.approx(np.percentile([1, 2, 4], 95))
    assert s["within_limit"] == pytest.approx(2 / 4)  # the diverged run is not within the limit


@pytest.mark.slow
def test_sampler_bandwidth_draws_are_opt_in_and_leave_the_default_draws():
    k = jax.random.key(3)
    base = sample_scenarios(k, 5, hw=True)
    bw = sample_scenarios(k, 5, hw=True, torque_bw_hz=(700.0, 1300.0))
    for f in base._fields:
        if f != "torque_bw_hz":
            np.testing.assert_array_equal(np.asarray(getattr(base, f)), np.asarray(getattr(bw, f)), err_msg=f)
    b = np.asarray(bw.torque_bw_hz)
    assert np.all((b >= 700) & (b <= 1300)) and np.ptp(b) > 0
    assert np.all(np.asarray(base.torque_bw_hz) == float(dj.scenario("S1-hw").torque_bw_hz))
    with pytest.raises(ValueError, match="hardware"):
        sample_scenarios(k, 2, torque_bw_hz=(700.0, 1300.0))


def test_training_corner_is_the_unfavourable_end_of_every_range():
    """corner(S2-hw): the training ranges' ends (delay 2 = HW_RANGES' top, stiffness 3.5e4 = its
    bottom, 700 Hz = TRAIN_RANGES' bottom, I_arm_error -0.2 = RANGES' bottom), the rest S2-hw's."""
    from dcaljax.studies.sampling import HW_RANGES, RANGES
    from dcaljax.tuning import families as plant

    s2 = dj.scenario("S2-hw")
    c = plant.corner(s2)
    assert int(c.delay_steps) == HW_RANGES["delay_steps"][1] == 2
    assert float(c.joint_stiffness) == pytest.approx(HW_RANGES["joint_stiffness"][0])
    assert float(c.torque_bw_hz) == pytest.approx(plant.TRAIN_RANGES["torque_bw_hz"][0])
    assert float(c.I_arm_error) == pytest.approx(RANGES["I_arm_error"][0])
    for f in ("a_max", "payloads", "noise_std", "tau_dist", "encoder_counts", "joint_damping"):
        np.testing.assert_array_equal(np.asarray(getattr(c, f)), np.asarray(getattr(s2, f)), err_msg=f)
    assert int(plant.corner(dj.scenario("S1-hw", delay_steps=8)).delay_steps) == 8  # the buffer's length
    dj.sim.scenarios.validate(c)
    with pytest.raises(ValueError, match="hardware"):
        plant.corner(dj.scenario("S2"))


@pytest.mark.parametrize("delay", [0, 2])
def test_the_margins_report_the_nominal_delay_of_the_plant_validated(monkeypatch, delay):
    """Issue 31: report.md said "largest delay (samples, nominal 1)" for a scenario file's plant
    whose nominal delay is 0; it gives the delay of the plant in question (held-out runs and
    bisection stood in for: the text is what is checked)."""
    from types import SimpleNamespace

    from dcaljax.tuning import deployability, families
    from dcaljax.tuning.problem import Validation
    from tune import report

    fake = lambda *a, **k: {"rmse_tc": np.ones(2), "peak_motor": np.ones(2), "diverged": np.zeros(2, bool)}
    monkeypatch.setattr(deployability, "held_out", fake)
    monkeypatch.setattr(
        deployability, "margins", lambda *a, **k: dict(delay=3, stiffness=0.3, alpha_lo=0.1, alpha_hi=9)
    )
    g = dj.paper_gains("rdcal_ag")

    def validated(nominal):
        v = Validation(2, None, None, nominal)
        space = SimpleNamespace(schedule=None)
        pr = SimpleNamespace(validation=v, robot=dj.T3KR(), controller="rdcal_ag", seed=0, n_steps=50, space=space)
        return deployability.check(pr, g, {**g, "K": 1.0})

    v = validated((dj.scenario("S1-hw", delay_steps=delay),))
    text = "\n".join(report._validation_md(v, deployability.verdict(v), 28.9, ["plant.json"]))
    assert f"(samples, nominal {delay})" in text and "nominal 1" not in text, text
    assert v["nominal_delay"] == [delay]
    v = validated(families.NOMINAL["hw"])
    assert "(samples, nominal 1)" in "\n".join(
        report._validation_md(v, deployability.verdict(v), 28.9, ["S1-hw", "S2-hw"])
    )


def test_a_start_over_the_torque_limit_is_named_as_such():
    """Issue 31: the default run began with "starting gains give a non-finite loss (diverged
    run)", though Table 2 with K x 0.1 diverges on no training scenario: its peak torque on the
    S2-hw corner is over the constraint (measured: 32.3 N m > 28.9 N m). The line says which."""
    from dcaljax.tuning.methods import Eval

    class Obj:
        names, tau_cap = ("S1-hw", "S2-hw-corner"), 28.9

        def batch_loss(self, U):
            return np.where(np.arange(len(U)) == 2, 1.5, np.inf)

    class Method:
        def init(self, obj, u0, opts):
            bad = bool(np.allclose(u0, 0.0))  # the start; the rescued point is elsewhere
            terms = {"diverged": [0.0, 0.0], "peak_motor": [11.6, 32.3 if bad else 20.0]}
            return {"u": list(u0)}, Eval(not bad, bad, np.inf if bad else 1.5, terms, 2, 0, "")

    said = []
    st = loop.start("lm", Method(), Obj(), np.zeros(3), {}, log=said.append)
    assert st["rescued"] and "torque constraint" in said[0] and "S2-hw-corner 32.3 N m" in said[0], said
    assert "diverged" not in said[0] and "torque constraint" in st["rescued_why"]
    why = loop.why_not_finite(Obj(), {"diverged": [1.0, 0.0], "peak_motor": [np.nan, 20.0]})
    assert why == "diverged on S1-hw"


def test_the_held_out_result_is_printed_as_the_readme_shows():
    """Issue 31: the README's workflow showed the held-out Monte Carlo on stdout, which only
    report.md had; the program prints it."""
    from tune import report

    s = lambda v: {"rmse_tc": v, "peak_motor": 20.0}
    tuned = dict(n=256, n_diverged=0, within_limit=1.0, rmse_tc_mean=1.204)
    res = dict(
        controller="rdcal_ag",
        before={"scenario.json": s(1.306)},
        after={"scenario.json": s(0.8443)},
        improvement_rmse_tc_pct={"scenario.json": 35.35},
        validation={"sets": {"tuned": tuned, "table2_k01": {**tuned, "rmse_tc_mean": 1.971}}},
    )
    lines = report.result_lines(res)
    assert lines[0].startswith("rdcal_ag scenario.json: RMSE_Tc 1.306 -> 0.8443 mm (35.4 %)"), lines
    assert lines[1] == (
        "rdcal_ag: 256 held-out hardware draws: 0 diverged, 100.0 % within the torque limit, RMSE_Tc mean "
        "1.204 mm (Table 2 with K x 0.1: 1.971 mm); report.md has the margins"
    ), lines
