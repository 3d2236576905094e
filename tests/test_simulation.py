"""Closed loop: tracking with a perfect model, adaptation, gain bounds, metrics, batching, noise."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from conftest import short_task
from dcaljax.model import trajectory as tr

LAWS = ("dcal", "arise", "rdcal_ag", "dcal_sliding")


@pytest.fixture(scope="module")
def robot():
    return dj.T3KR()


@pytest.fixture(scope="module")
def task1k():
    return short_task(1000)  # 0.4 s: rest, move P0 -> P1, start of throw 1


@pytest.mark.slow
@pytest.mark.parametrize("law", LAWS)
def test_perfect_model_tracks_sub_micrometre(robot, task1k, law):
    """No noise, exact I_arm, exact initial mass, no payload: every law tracks below 1 um.

    Adaptation off (K = 0): with the mass exact there is nothing to adapt, and Table 2's K
    makes DCAL's and adaptive RISE's adaptation loops unstable in this model (docs/RESULTS.md),
    which would grow round-off into tracking error."""
    sc = dj.scenario("S1", noise_std=0.0, I_arm_error=0.0, m_hat0=robot.m_ip0, payloads=np.zeros(8))
    g = {**dj.paper_gains(law), "K": 0.0}
    out = dj.simulate(robot, law, g, sc, jax.random.key(0), task1k)
    assert not bool(out.diverged)
    assert float(dj.rmse_cartesian(out)) < 1e-3  # mm
    # ... and the task really moves: the reference travels > 0.1 m in this window.
    assert float(jnp.max(jnp.linalg.norm(task1k.X[:, :3] - task1k.X[0, :3], axis=1))) > 0.1


@pytest.mark.slow
@pytest.mark.parametrize("law", ("rdcal_ag", "dcal_sliding"))
def test_stable_laws_keep_sub_micrometre_with_adaptation_on(robot, task1k, law):
    sc = dj.scenario("S1", noise_std=0.0, I_arm_error=0.0, m_hat0=robot.m_ip0, payloads=np.zeros(8))
    out = dj.simulate(robot, law, dj.paper_gains(law), sc, jax.random.key(0), task1k)
    assert float(dj.rmse_cartesian(out)) < 1e-3


@pytest.mark.slow
def test_mass_estimate_converges_on_constant_payload(robot):
    """m_hat(0) = 0, a 150 g payload carried all along, the whole task then 1 s of rest:
    the estimate reaches the true platform mass."""
    task = dj.pick_and_throw(4.2 * 9.81, n_steps=tr.default_horizon() + 2500)
    task = task._replace(obj=jnp.zeros_like(task.obj))  # object 1 carried all along
    m_true = robot.m_ip0 + 0.150
    sc = dj.scenario("S1", noise_std=0.0, payloads=np.full(8, 0.150))
    for law, scale in (("rdcal_ag", 1.0), ("dcal", 0.1)):
        g = dj.paper_gains(law)
        g["K"] *= scale
        out = dj.simulate(robot, law, g, sc, jax.random.key(0), task)
        m_end = np.asarray(out.m_hat[-250:])
        assert np.all(np.abs(m_end - m_true) < 0.02 * m_true), (law, m_end.min(), m_end.max())
        assert abs(float(out.m_hat[0])) < 1e-12
        # Tighter, by what each law reaches (over the last 0.1 s): RDCAL-AG 2.7e-5 kg, so 1 g (0.7 %
        # of the payload) catches a payload missing from the plant or a wrong regressor; DCAL at
        # K x 0.1 still oscillates (4.7e-2 kg), so half the payload: it must have seen the payload.
        bound = {"rdcal_ag": 1e-3, "dcal": 0.075}[law]
        assert np.all(np.abs(m_end - m_true) < bound), (law, np.abs(m_end - m_true).max())


@pytest.mark.slow
def test_adaptive_gains_stay_above_minimum(robot):
    task = short_task(3000)
    g = dj.paper_gains("rdcal_ag")
    out = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(3), task)
    assert np.all(np.asarray(out.Lambda_p) >= g["Lambda_pm"])
    assert np.all(np.asarray(out.Lambda_v) >= g["Lambda_vm"])
    assert float(jnp.max(out.Lambda_p)) > g["Lambda_pm"] * 1.01  # the gains do adapt


@pytest.mark.slow
def test_adaptive_gains_follow_eta_dynamics_in_the_loop(robot, task1k):
    """Eq. (6)/(11) inside the closed loop: without noise the measured error is the true one, so
    eta_p, eta_v can be rebuilt from the recorded q, q_d by the forward-Euler recursion
    eta_k+1 = eta_k + dt (tanh(x_k) - eta_k) (x = e, resp. e_v = de + lam e with de the backward
    difference of e, 0 at the first sample), and the logged Lambda_p, Lambda_v must equal
    Lambda_bar |eta| + Lambda_m. rtol 1e-9: round-off of the recursion; a gain law with e for
    e_v, a lag of one sample or eta without its decay is off by > 1e-3."""
    g = dj.paper_gains("rdcal_ag")
    out = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1", noise_std=0.0), jax.random.key(3), task1k)
    e = np.asarray(out.q_d) - np.asarray(out.q)
    de = np.vstack([np.zeros((1, 4)), np.diff(e, axis=0)]) / float(task1k.dt)
    eta_p, eta_v = np.zeros_like(e), np.zeros_like(e)
    for k in range(len(e) - 1):
        eta_p[k + 1] = eta_p[k] + float(task1k.dt) * (np.tanh(e[k]) - eta_p[k])
        eta_v[k + 1] = eta_v[k] + float(task1k.dt) * (np.tanh(de[k] + g["lam"] * e[k]) - eta_v[k])
    Lp = g["Lambda_p_bar"] * np.abs(eta_p) + g["Lambda_pm"]
    Lv = g["Lambda_v_bar"] * np.abs(eta_v) + g["Lambda_vm"]
    assert np.max(Lp) > 1.5 * g["Lambda_pm"]  # adapts well above the minimum in this window
    np.testing.assert_allclose(np.asarray(out.Lambda_p), Lp, rtol=1e-9)
    np.testing.assert_allclose(np.asarray(out.Lambda_v), Lv, rtol=1e-9)


def _steady_error(g, rhs, beta=0.0, eps=1.0):
    """e solving the DCAL-family law at rest (de = 0, e_v = lam e) against the torque rhs:
    (Lambda_p + lam Lambda_v + sigma lam ||e||^2) e + beta tanh(lam e / eps) = rhs (Newton)."""
    A, sl = g["Lambda_p"] + g["lam"] * g["Lambda_v"], g["sigma"] * g["lam"]
    e = rhs / A
    for _ in range(50):
        F = (A + sl * e @ e) * e + beta * np.tanh(g["lam"] * e / eps) - rhs
        Jac = (
            (A + sl * e @ e) * np.eye(4)
            + 2 * sl * np.outer(e, e)
            + np.diag(beta * g["lam"] / eps / np.cosh(g["lam"] * e / eps) ** 2)
        )
        e = e - np.linalg.solve(Jac, F)
    return e


@pytest.fixture(scope="module")
def hold_under_disturbance():
    """1 s holding the start pose P0 (the reference frozen at its first sample) under a constant
    disturbance torque tau_d, perfect model otherwise (no noise, exact I_arm and mass, K = 0)."""
    task = short_task(2500)
    frozen = ("X", "Xd", "Xdd", "q", "qd", "qdd", "payload", "obj")
    task = task._replace(**{f: jnp.broadcast_to(getattr(task, f)[:1], getattr(task, f).shape) for f in frozen})
    d = np.array([6.0, -4.0, 3.0, -5.0])
    return (
        task,
        d,
        dj.scenario("S1", noise_std=0.0, I_arm_error=0.0, m_hat0=dj.T3KR().m_ip0, payloads=np.zeros(8), tau_dist=d),
    )


@pytest.mark.slow
@pytest.mark.parametrize("law", LAWS)
def test_feedback_rejects_a_constant_disturbance(robot, hold_under_disturbance, law):
    """The feedback part of each law, in the loop (the perfect-model tracking test above is
    passed by the feedforward alone: with every feedback gain at zero DCAL tracks to 9e-4 mm).

    At rest the plant needs tau - tau_d = G(q); the feedforward gives G(q_d), so the feedback
    must supply f(e) = tau_d + G(q) - G(q_d). DCAL and DCAL + sliding: the final error equals the
    solution e of f(e) = rhs solved by hand (rtol 1e-5; measured 5e-8, the loop has settled:
    its slowest mode decays at ~8 /s). RDCAL-AG (gains still adapting, eta's lag is 1 s) and
    adaptive RISE (integral action, time constant ~3 s) are not at rest after 1 s: the commanded
    feedback balances tau_d + G(q) - G(q_d) to 1e-3 of |tau_d| (measured 3e-5, 2e-4), and RISE's
    integral has shrunk the error below half its peak. Zero feedback gains diverge."""
    task, d, sc = hold_under_disturbance
    g = {**dj.paper_gains(law), "K": 0.0}
    out = dj.simulate(robot, law, g, sc, jax.random.key(0), task)
    assert not bool(out.diverged)
    z4 = jnp.zeros(4)
    G_q, G_qd = np.asarray(
        jax.jit(jax.vmap(lambda q: dj.inverse_dynamics(robot, q, z4, z4, robot.m_ip0)))(
            jnp.stack([out.q[-1], out.q_d[-1]])
        )
    )  # G(q) = gravity torque at rest
    e = np.asarray(out.q_d) - np.asarray(out.q)
    rhs = d + G_q - G_qd
    fb = np.asarray(out.tau[-1]) - G_qd
    np.testing.assert_allclose(fb, rhs, rtol=0, atol=1e-3 * np.max(np.abs(d)))
    if law in ("dcal", "dcal_sliding"):
        e_ss = _steady_error(g, rhs, g.get("beta", 0.0), g.get("eps", 1.0))
        np.testing.assert_allclose(e[-1], e_ss, rtol=1e-5)
        assert np.all(np.abs(e_ss) > 1e-4)  # a visible error (rad): the disturbance is felt
    if law == "arise":
        assert np.all(np.abs(e[-1]) < 0.5 * np.max(np.abs(e), 0))


def _synthetic_rollout(rng, n=50):
    X_d = rng.normal(size=(n, 4))
    X = X_d + 1e-3 * rng.normal(size=(n, 4))
    q_d = rng.normal(size=(n, 4))
    q = q_d + 1e-3 * rng.normal(size=(n, 4))
    mask = (np.arange(n) < 40).astype(float)
    z = jnp.zeros(())
    summ = dj.Summary(z, z, z, jnp.zeros(4), z, z, z, jnp.zeros((8, 8)), jnp.zeros((), bool), z)
    return dj.Rollout(
        jnp.arange(n) * 4e-4,
        q,
        q_d,
        X,
        X_d,
        None,
        None,
        None,
        None,
        None,
        None,
        mask,
        jnp.zeros(8),
        jnp.zeros(3),
        jnp.asarray(100.0),
        jnp.asarray(20.0),
        summ,
        jnp.zeros((), bool),
    )


def test_rmse_matches_hand_computation():
    rng = np.random.default_rng(0)
    out = _synthetic_rollout(rng)
    ex = np.asarray(out.X - out.X_d)[:40, :3]
    eq = np.asarray(out.q - out.q_d)[:40]
    tc = 1000 * np.sqrt(sum(ex[i] @ ex[i] for i in range(40)) / 40)
    tj = np.degrees(np.sqrt(sum(eq[i] @ eq[i] for i in range(40)) / 40))
    assert float(dj.rmse_cartesian(out)) == pytest.approx(tc, rel=1e-12)
    assert float(dj.rmse_joint(out)) == pytest.approx(tj, rel=1e-12)
    assert np.isnan(float(dj.rmse_cartesian(out._replace(diverged=jnp.ones((), bool)))))


@pytest.mark.slow
def test_summary_matches_recorded_trajectories(robot, task1k):
    sc = dj.scenario("S1")
    full = dj.simulate(robot, "rdcal_ag", dj.paper_gains("rdcal_ag"), sc, jax.random.key(1), task1k)
    lean = dj.simulate(robot, "rdcal_ag", dj.paper_gains("rdcal_ag"), sc, jax.random.key(1), task1k, record=False)
    assert lean.X is None
    assert float(dj.rmse_cartesian(lean)) == pytest.approx(float(dj.rmse_cartesian(full)), rel=1e-10)
    assert float(dj.rmse_joint(lean)) == pytest.approx(float(dj.rmse_joint(full)), rel=1e-10)
    np.testing.assert_allclose(np.asarray(lean.summary.tau_peak), np.max(np.abs(np.asarray(full.tau)), 0), rtol=1e-12)


@pytest.mark.slow
def test_vmap_over_scenarios_equals_separate_calls(robot, task1k):
    scs = [dj.scenario("S1", I_arm_error=e, noise_std=s) for e, s in ((0.1, 1e-5), (-0.1, 2e-5), (0.0, 0.0))]
    g = dj.paper_gains("dcal_sliding")
    run = lambda sc: dj.simulate(robot, "dcal_sliding", g, sc, jax.random.key(7), task1k, record=False)
    batched = jax.vmap(run)(dj.sim.scenarios.stack(scs))
    for i, sc in enumerate(scs):
        one = run(sc)
        assert float(batched.summary.se_cart[i]) == pytest.approx(float(one.summary.se_cart), rel=1e-10)


@pytest.mark.slow
def test_same_key_same_result_different_key_different_noise(robot, task1k):
    g = dj.paper_gains("rdcal_ag")
    sc = dj.scenario("S1")
    a = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(5), task1k)
    b = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(5), task1k)
    c = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(6), task1k)
    np.testing.assert_array_equal(np.asarray(a.tau), np.asarray(b.tau))
    assert not np.allclose(np.asarray(a.tau), np.asarray(c.tau))


@pytest.mark.slow
def test_divergence_is_flagged_and_metrics_are_nan(robot, task1k):
    g = dj.paper_gains("dcal")
    g["Lambda_v"] = 1e5  # far past the sampled-data stability limit at dt = 0.4 ms
    out = dj.simulate(robot, "dcal", g, dj.scenario("S1"), jax.random.key(0), task1k)
    assert bool(out.diverged)
    assert np.isnan(float(dj.rmse_cartesian(out))) and np.all(np.isnan(np.asarray(dj.peak_torque(out))))


@pytest.mark.slow
def test_landing_error_small_with_good_tracking(robot):
    """With a perfect model and no noise, the thrown objects land close to P_f."""
    task = dj.pick_and_throw(9 * 9.81, n_steps=tr.default_horizon())
    sc = dj.scenario("S2", noise_std=0.0, I_arm_error=0.0, m_hat0=robot.m_ip0, payloads=np.zeros(8))
    g = dj.paper_gains("rdcal_ag")
    g["K"] = 0.0
    out = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(0), task, record=False)
    err = np.asarray(dj.landing_error(out))
    assert err.shape == (8,) and np.all(err < 5.0), err  # mm
    # The release state is the true state at the release sample: its landing points lie within
    # 0.1 mm of those of the reference state at the same samples (measured 0.03 mm; tracking
    # error ~1 um). A state one sample (0.4 ms, ~2.6 mm of travel at 9 G) late or early lands
    # 0.5-2.5 mm away; the nominal landing errors are <= 1.8 mm, a late sample gives 2.3-4.0 mm.
    ri = np.asarray(task.release_index)
    ref_pts = jax.vmap(lambda x, v: tr.ballistic_flight(x, v, task.target[2])[0])(task.X[ri, :3], task.Xd[ri, :3])
    np.testing.assert_allclose(np.asarray(dj.landing_points(out)), np.asarray(ref_pts), rtol=0, atol=1e-4)
    assert np.all(err < 2.0), err
    # Landing from a state off by 1 cm/s lands visibly elsewhere: the metric is sensitive.
    st = out.summary.release_state.at[:, 4].add(0.01)
    assert np.all(np.asarray(dj.landing_error(out._replace(summary=out.summary._replace(release_state=st)))) > 2.0)


@pytest.mark.parametrize(
    "bad, match",
    [
        (dict(controller="pid"), "unknown controller"),
        (dict(gains={"Lambda_p": 1.0}), "miss"),
        (dict(gains={**dj.paper_gains("dcal"), "K": -1.0}), "K"),
        (dict(gains={**dj.paper_gains("dcal"), "sigma": float("nan")}), "sigma"),
        (dict(gains={**dj.paper_gains("dcal"), "beta": 1.0}), "beta"),
    ],
)
def test_bad_input(robot, task1k, bad, match):
    kw = dict(controller="dcal", gains=dj.paper_gains("dcal"))
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        dj.simulate(robot, kw["controller"], kw["gains"], dj.scenario("S1"), jax.random.key(0), task1k)


def test_unknown_scenario():
    with pytest.raises(ValueError, match="S3"):
        dj.scenario("S3")


@pytest.mark.slow
def test_chunked_scan_equals_scan():
    """The simulator's two-level time loop gives lax.scan's carry and outputs, for n below,
    at and off a multiple of the chunk."""
    from dcaljax.sim.simulation import CHUNK, chunked_scan

    body = lambda c, x: (0.9 * c + jnp.sin(x[0]) * x[1], c * x[1])
    for n in (CHUNK - 3, 2 * CHUNK, 5 * CHUNK + 7):
        xs = (jnp.linspace(0.0, 3.0, n), jnp.cos(jnp.arange(n) * 0.1))
        for unroll in (1, 3):
            c1, y1 = chunked_scan(body, jnp.ones(2), xs, n, unroll)
            c2, y2 = jax.lax.scan(body, jnp.ones(2), xs)
            np.testing.assert_array_equal(np.asarray(c1), np.asarray(c2))
            np.testing.assert_array_equal(np.asarray(y1), np.asarray(y2))


@pytest.mark.slow
def test_unroll_keeps_the_rollout(robot, task1k):
    g = dj.paper_gains("rdcal_ag")
    a = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(2), task1k)
    b = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(2), task1k, unroll=2)
    np.testing.assert_allclose(np.asarray(b.tau), np.asarray(a.tau), rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="unroll"):
        dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(2), task1k, unroll=0)


@pytest.mark.slow
def test_simulate_with_default_task_under_jit(robot):
    """simulate(task=None) builds the P&T task itself; under an outer jit (robot, gains and
    scenario closed over) it gives the eager result."""
    sc, g = dj.scenario("S2"), dj.paper_gains("dcal")
    run = lambda k: dj.simulate(robot, "dcal", g, sc, k, record=False).summary.se_cart
    np.testing.assert_allclose(jax.jit(run)(jax.random.key(4)), run(jax.random.key(4)), rtol=1e-9)
