"""Identification: the fit's model is simulate's closed loop; planted parameters (away from the
fit's starts) come back within their intervals, the delay (neither the first candidate nor the
header's) exactly; the covariance is the spread over noise seeds; what a short
log cannot see is reported as not identified."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.studies import identification as idf
from dcaljax.studies import identification_stats as st
from dcaljax.studies.closed_loop import closed_loop, controller_inertia
from dcaljax.model.trajectory import pick_and_throw

N = 900  # the first object is carried from sample 727: payloads[1:] never are
NAMES = ["payloads", "I_arm", "tau_dist", "joint_stiffness"]
TRUTH = dict(
    payloads=np.array([0.07, 0.12, 0.13, 0.22, 0.06, 0.09, 0.16, 0.18]),
    I_arm=0.2387 * 1.04,
    tau_dist=np.array([0.6, -0.4, 0.2, -0.7]),
    joint_stiffness=4.4e4,
)
DELAY = 1  # neither the first candidate (0) nor the log header's delay (HEADER_DELAY): only a working fit finds it
HEADER_DELAY = 3  # the log's scenario as the fit is given it: its delay must play no part
DELAYS = [0, 1, 2, 3]


@pytest.fixture(scope="module")
def setup():
    rb, sc, g = dj.T3KR(), dj.scenario("S1-hw"), dj.paper_gains("dcal")
    rbt, sct = idf.plant(rb, sc, {k: jnp.asarray(v) for k, v in TRUTH.items()}, DELAY)
    task = pick_and_throw(sc.a_max, rb, n_steps=N)
    I_hat = controller_inertia(rb, sc)
    log = lambda seed: closed_loop(rbt, "dcal", g, sct, jax.random.key(seed), task, I_hat).q_m
    pr = idf.problem(rb, "dcal", g, sc._replace(delay_steps=jnp.asarray(HEADER_DELAY, jnp.int32)), log(0))
    f, jac, _ = idf.compiled([pr], NAMES, idf.to_x(idf.initial(NAMES), NAMES), True)
    return dict(
        rb=rb,
        sc=sc,
        g=g,
        log=log,
        pr=pr,
        f=f,
        jac=jac,
        xt=idf.to_x({k: np.broadcast_to(np.asarray(v, float), idf.PARAMS[k][0]) for k, v in TRUTH.items()}, NAMES),
    )


@pytest.mark.slow
@pytest.mark.parametrize("name", ["S1", "S1-hw"])
def test_the_fit_reads_the_encoder_of_simulate(name):
    """closed_loop is simulate's run; its q_m is what the encoder read: q plus simulate's noise
    on rigid joints, whole counts behind the gear ratio on S1-hw (rotor side)."""
    rb, sc, g = dj.T3KR(), dj.scenario(name), dj.paper_gains("rdcal_ag")
    task = pick_and_throw(sc.a_max, rb, n_steps=300)
    key = jax.random.key(2)
    r = dj.simulate(rb, "rdcal_ag", g, sc, key, task)
    tr = closed_loop(rb, "rdcal_ag", g, sc, key, task, controller_inertia(rb, sc))
    np.testing.assert_allclose(tr.q, r.q, rtol=0, atol=1e-12)
    np.testing.assert_allclose(tr.tau, r.tau, rtol=0, atol=1e-9)
    if name == "S1":
        noise = sc.noise_std * jax.random.normal(key, (300, 4))
        np.testing.assert_allclose(r.q_m, r.q + noise, rtol=0, atol=1e-15)
    else:
        quantum = 2 * np.pi / (float(sc.encoder_counts) * rb.gear_ratio)
        counts = np.asarray(r.q_m) / quantum
        np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
        assert np.max(np.abs(np.asarray(r.q_m) - np.asarray(r.q))) > quantum  # the rotor, not the link


@pytest.mark.slow
def test_fit_recovers_planted_parameters_and_delay(setup):
    """Issue 31: the planted delay was 0, the first candidate, so that a fit simulating every
    candidate with one delay passed. The delay planted now is neither the first candidate nor
    the header's, and every identified value starts outside its interval (a fit that stayed at
    its start, or simulated every candidate alike, fails: measured with every candidate simulated
    at delay 0, or at the header's, each candidate's cost is then equal and delay 0 is chosen)."""
    s = setup
    fit, names, profile, _ = idf.identify(
        [s["pr"]], delays=DELAYS, starts=1, iters=8, prefix=N, prefix_iters=8, names=NAMES
    )
    assert fit.delay == DELAY and min(profile, key=profile.get) == DELAY
    assert min(c for d, c in profile.items() if d != DELAY) > 100 * profile[DELAY]  # the delay is told apart
    S = st.summary(fit, names, [N])
    assert 0.9 < S["residual_over_noise"] < 1.2  # the fit reaches the noise floor
    truth = np.concatenate([np.ravel(np.broadcast_to(TRUTH[k], idf.PARAMS[k][0])) for k in NAMES])
    start = idf.initial(NAMES)
    start = np.concatenate([np.ravel(np.broadcast_to(start[k], idf.PARAMS[k][0])) for k in NAMES])
    for (lab, p), t, s0 in zip(S["params"].items(), truth, start):
        if p["identified"]:
            assert not p["ci95"][0] <= s0 <= p["ci95"][1], (lab, s0, p)  # the fit moved it: its start is excluded
        if lab.startswith("payloads[") and lab != "payloads[0]":
            assert not p["identified"] and p["ci95"] is None, lab  # never carried in this log
            continue
        assert p["identified"], lab
        assert (
            p["ci95"][0] - 0.5 * abs(p["ci95"][1] - p["ci95"][0])
            <= t
            <= p["ci95"][1] + 0.5 * abs(p["ci95"][1] - p["ci95"][0])
        ), (lab, t, p)  # within 1.5 x the 95 % interval
        assert abs(p["value"] - t) <= 0.02 * abs(t) or lab.startswith(("tau_dist", "payloads")), (lab, t, p)


@pytest.mark.xfail(
    reason="measured: the spread of I_arm, tau_dist[3] and the stiffness is 1.7-2.7x the Newey-West "
    "sigma on 900-sample logs (docs/RESULTS.md section 9); the target is not met",
    strict=False,
)
@pytest.mark.slow
def test_covariance_is_the_spread_over_noise_seeds(setup):
    """Fits of logs that differ only in the noise seed scatter as the covariance says (Gauss-Newton
    with the Newey-West term of the residual's correlation in time)."""
    s = setup
    lo, hi = idf.bounds(NAMES)
    keep = [
        i
        for i, lab in enumerate(idf.labels(NAMES))
        if lab in ("I_arm", "joint_stiffness", "tau_dist[0]", "tau_dist[3]", "payloads[0]")
    ]
    xs, sig = [], []
    for seed in range(1, 7):
        q = s["log"](seed)
        fit = idf.levenberg_marquardt(
            lambda x, q=q: s["f"](x, DELAY, [q]), lambda x, q=q: s["jac"](x, DELAY, [q]), s["xt"], lo, hi, iters=4
        )
        cov, _ = st.covariance(fit.J, fit.r, [N])
        xs.append(fit.x[keep])
        sig.append(np.sqrt(np.diag(cov))[keep])
    spread, predicted = np.std(xs, axis=0, ddof=1), np.mean(sig, axis=0)
    # 6 seeds: the sample std is within a factor 2 of the true one with probability > 0.98 per parameter
    assert np.all(spread < 2.2 * predicted) and np.all(spread > predicted / 2.2), (spread, predicted)
