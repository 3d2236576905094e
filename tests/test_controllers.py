"""One `step` of each control law against the torque and the state update written out by hand
from the paper: eq. (12) DCAL, eq. (13) with (6)/(11) RDCAL-AG, eq. (14) adaptive RISE, the
Fig. 11 law DCAL + beta sgn(e_v); adaptation eq. (4) by forward Euler; smooth and exact sign.

The hand computations below use NumPy on plain floats, element by element, and the gains of
Table 2 scaled by random factors (so that a gain used in the wrong place changes the result).
Every comparison is at rtol 1e-12: the law is a few dozen float64 operations, so anything
above round-off is a wrong formula.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dcaljax.sim import controllers as ctl

DT = 4e-4
RTOL = 1e-12  # round-off of a few dozen float64 operations; any formula error is >= 1e-6 relative


@pytest.fixture(scope="module")
def inputs():
    """A reference, a measurement with errors of a realistic size (e ~ 1e-4 rad, de ~ 1e-2 rad/s,
    so that sigma ||e||^2 e_v, tanh(e_v / eps) and the gains all matter) and the controller's model."""
    rng = np.random.default_rng(15)
    q_d, qd_d, qdd_d = rng.uniform(-0.5, 1.0, 4), rng.normal(0, 2, 4), rng.normal(0, 40, 4)
    W = rng.normal(0, 10, 4)  # W_u(q_d, qd_d, qdd_d), eq. (11)
    I_arm, m_req, g = 1.1 * 0.238692, 0.816, 9.81  # the controller's (10 % off) I_arm
    ff = I_arm * qdd_d + g * m_req * np.cos(q_d)  # I_arm qdd_d + g M_r cos q_d
    e, de = rng.normal(0, 3e-4, 4), rng.normal(0, 2e-2, 4)
    meas = ctl.Meas(jnp.asarray(q_d - e), jnp.asarray(qd_d - de))
    ref = ctl.Ref(*(jnp.asarray(a) for a in (q_d, qd_d, qdd_d, W, ff)))
    model = ctl.Model(jnp.full(4, I_arm), jnp.full(4, g * m_req), jnp.asarray(7.3))
    return dict(ref=ref, meas=meas, model=model, e=e, de=de, W=W, ff=ff, rng=rng)


def scaled_gains(law, rng):
    """Table 2's gains, each times a random factor in [0.5, 2] (eps kept near its default)."""
    return {k: float(v * rng.uniform(0.5, 2.0)) for k, v in ctl.paper_gains(law).items()}


def hand_sgn(x, eps, exact):
    return np.sign(x) if exact else np.tanh(x / eps)


def hand_state(rng, law):
    """A non-trivial state: m_hat != 0 and, for RDCAL-AG, eta_p, eta_v != 0 (so that |eta| counts)."""
    s = {"m_hat": 7.1}
    if law == "rdcal_ag":
        s.update(eta_p=rng.normal(0, 2e-4, 4), eta_v=rng.normal(0, 2e-2, 4))
    return s


def run_step(law, gains, state, d, exact):
    c = ctl.get(law, exact_sign=exact)
    st = {k: jnp.asarray(v) for k, v in state.items()}
    tau, new = jax.jit(c.step)(gains, st, d["meas"], d["ref"], d["model"], DT)
    return np.asarray(tau), {k: np.asarray(v) for k, v in new.items()}


@pytest.mark.slow
@pytest.mark.parametrize("exact", [False, True])
@pytest.mark.parametrize("law", ["dcal", "rdcal_ag", "dcal_sliding"])
def test_dcal_family_step_by_hand(inputs, law, exact):
    """Eq. (12) / (13) / Fig. 11: tau = W m_hat + I qdd_d + g m_req cos q_d + Lp e + Lv e_v
    + sigma ||e||^2 e_v [+ beta sgn(e_v)], with e_v = de + lambda e; m_hat' = K W^T e_v (4);
    RDCAL-AG: Lp = Lp_bar |eta_p| + Lpm, Lv = Lv_bar |eta_v| + Lvm, eta' = tanh(.) - eta (6), (11)."""
    d = inputs
    g = scaled_gains(law, d["rng"])
    s = hand_state(d["rng"], law)
    e, de, W, ff = d["e"], d["de"], d["W"], d["ff"]
    e_v = de + g["lam"] * e
    nrm2 = sum(x * x for x in e)
    if law == "rdcal_ag":
        Lp = g["Lambda_p_bar"] * np.abs(s["eta_p"]) + g["Lambda_pm"]
        Lv = g["Lambda_v_bar"] * np.abs(s["eta_v"]) + g["Lambda_vm"]
    else:
        Lp, Lv = np.full(4, g["Lambda_p"]), np.full(4, g["Lambda_v"])
    tau = np.array(
        [W[i] * s["m_hat"] + ff[i] + Lp[i] * e[i] + Lv[i] * e_v[i] + g["sigma"] * nrm2 * e_v[i] for i in range(4)]
    )
    if law != "dcal":
        tau += g["beta"] * hand_sgn(e_v, g["eps"], exact)
    got, new = run_step(law, g, s, d, exact)
    np.testing.assert_allclose(got, tau, rtol=RTOL, atol=0)
    m_hat = s["m_hat"] + DT * g["K"] * sum(W[i] * e_v[i] for i in range(4))
    assert float(new["m_hat"]) == pytest.approx(m_hat, rel=RTOL)
    if law == "rdcal_ag":
        np.testing.assert_allclose(new["eta_p"], s["eta_p"] + DT * (np.tanh(e) - s["eta_p"]), rtol=RTOL)
        np.testing.assert_allclose(new["eta_v"], s["eta_v"] + DT * (np.tanh(e_v) - s["eta_v"]), rtol=RTOL)
    # the sign term is really there and really smooth / exact: e_v / eps is O(1) here
    if law != "dcal":
        other, _ = run_step(law, g, s, d, not exact)
        diff = np.abs(other - got)
        assert np.all(diff > 1e-3 * g["beta"]), diff


def test_dcal_sliding_is_dcal_plus_the_sign_term(inputs):
    """Fig. 11's law with beta = 0 is DCAL, bit for bit (same gains, same state)."""
    d = inputs
    g = scaled_gains("dcal_sliding", d["rng"])
    s = hand_state(d["rng"], "dcal")
    a, sa = run_step("dcal_sliding", {**g, "beta": 0.0}, s, d, False)
    b, sb = run_step("dcal", {k: g[k] for k in ctl.gain_names("dcal")}, s, d, False)
    np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(sa["m_hat"], sb["m_hat"])


@pytest.mark.parametrize("exact", [False, True])
def test_arise_two_steps_by_hand(inputs, exact):
    """Eq. (14): tau = W m_hat + I qdd_d + g m_req cos q_d + (Ks+1)(e2(t) - e2(t0))
    + int_t0^t [(Ks+1) alpha2 e2 + beta sgn(e2)], e2 = de + alpha1 e. The integral is a
    forward-Euler sum, so at the first step it is 0 and e2(t) - e2(t0) = 0; at the second the
    torque holds (Ks+1)(e2_1 - e2_0) and dt [(Ks+1) alpha2 e2_0 + beta sgn(e2_0)].
    Adaptation m_hat' = K W^T e2."""
    d = inputs
    g = scaled_gains("arise", d["rng"])
    c = ctl.get("arise", exact_sign=exact)
    step = jax.jit(c.step)
    st = c.init(g, d["model"], d["ref"])
    st["m_hat"] = jnp.asarray(7.1)
    e, de, W, ff = d["e"], d["de"], d["W"], d["ff"]
    ks1 = g["Ks"] + 1
    e2_0 = de + g["alpha1"] * e
    tau0, st = step(g, st, d["meas"], d["ref"], d["model"], DT)
    np.testing.assert_allclose(np.asarray(tau0), W * 7.1 + ff, rtol=RTOL)
    m1 = 7.1 + DT * g["K"] * sum(W[i] * e2_0[i] for i in range(4))
    assert float(st["m_hat"]) == pytest.approx(m1, rel=RTOL)
    integral = DT * (ks1 * g["alpha2"] * e2_0 + g["beta"] * hand_sgn(e2_0, g["eps"], exact))
    np.testing.assert_allclose(np.asarray(st["integral"]), integral, rtol=RTOL)
    # second step: another measurement
    e1, de1 = 0.5 * e[::-1], -0.7 * de
    meas1 = ctl.Meas(d["ref"].q - e1, d["ref"].qd - de1)
    e2_1 = de1 + g["alpha1"] * e1
    tau1, st = step(g, st, meas1, d["ref"], d["model"], DT)
    np.testing.assert_allclose(np.asarray(tau1), W * m1 + ff + ks1 * (e2_1 - e2_0) + integral, rtol=RTOL)
    np.testing.assert_allclose(np.asarray(st["e2_0"]), e2_0, rtol=RTOL)  # e2(t0) is kept
    np.testing.assert_allclose(
        np.asarray(st["integral"]),
        integral + DT * (ks1 * g["alpha2"] * e2_1 + g["beta"] * hand_sgn(e2_1, g["eps"], exact)),
        rtol=RTOL,
    )


def test_logged_gains(inputs):
    """`log` reports the gains the step used: RDCAL-AG's (6)/(11) from the state before the step;
    RISE's (Ks+1) alpha1 and (Ks+1) (its PD-equivalent gains)."""
    d = inputs
    g = scaled_gains("rdcal_ag", d["rng"])
    s = {k: jnp.asarray(v) for k, v in hand_state(d["rng"], "rdcal_ag").items()}
    lg = ctl.get("rdcal_ag").log(g, s)
    np.testing.assert_allclose(lg["Lambda_p"], g["Lambda_p_bar"] * np.abs(s["eta_p"]) + g["Lambda_pm"], rtol=RTOL)
    np.testing.assert_allclose(lg["Lambda_v"], g["Lambda_v_bar"] * np.abs(s["eta_v"]) + g["Lambda_vm"], rtol=RTOL)
    ga = scaled_gains("arise", d["rng"])
    la = ctl.get("arise").log(ga, {"m_hat": jnp.asarray(1.0), "integral": jnp.zeros(4)})
    np.testing.assert_allclose(la["Lambda_p"], (ga["Ks"] + 1) * ga["alpha1"], rtol=RTOL)
    np.testing.assert_allclose(la["Lambda_v"], ga["Ks"] + 1, rtol=RTOL)


def test_eta_dynamics_first_order_lag(inputs):
    """Eq. (6)/(11): under a constant error, eta is the forward-Euler solution of the first-order
    lag eta' = tanh(e) - eta: eta_n = tanh(e) (1 - (1 - dt)^n) from eta_0 = 0, so Lambda_p(t)
    rises from Lambda_pm towards Lambda_p_bar |tanh(e)| + Lambda_pm with a time constant of 1 s.
    Checked after 2,000 steps (0.8 s) of the law's own step, to 1e-10 (round-off of 2,000 updates)."""
    d = inputs
    g = ctl.paper_gains("rdcal_ag")
    c = ctl.get("rdcal_ag")
    n = 2000

    def body(s, _):
        _, s = c.step(g, s, d["meas"], d["ref"], d["model"], DT)
        return s, None

    s, _ = jax.jit(lambda s: jax.lax.scan(body, s, None, length=n))(c.init(g, d["model"], d["ref"]))
    e = d["e"]
    e_v = d["de"] + g["lam"] * e
    lag = 1 - (1 - DT) ** n
    np.testing.assert_allclose(np.asarray(s["eta_p"]), np.tanh(e) * lag, rtol=1e-10)
    np.testing.assert_allclose(np.asarray(s["eta_v"]), np.tanh(e_v) * lag, rtol=1e-10)
    assert 0.5 < lag < 0.6  # 0.8 s into a 1 s lag: neither at 0 nor settled
    Lp = np.asarray(c.log(g, s)["Lambda_p"])
    np.testing.assert_allclose(Lp, g["Lambda_p_bar"] * np.abs(np.tanh(e)) * lag + g["Lambda_pm"], rtol=1e-10)
    assert np.all(Lp > g["Lambda_pm"] + 1.0)
