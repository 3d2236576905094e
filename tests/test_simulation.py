"""Closed loop: tracking with a perfect model, adaptation, gain bounds, metrics, batching, noise."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax import trajectory as tr

LAWS = ("dcal", "arise", "rdcal_ag", "dcal_sliding")


def short_task(n, a_max=4.2 * 9.81):
    """The first n samples of the P&T task, all inside the mask."""
    full = dj.pick_and_throw(a_max, n_steps=tr.default_horizon())
    cut = jax.tree_util.tree_map(lambda a: a[:n] if a.ndim and a.shape[0] == full.t.shape[0] else a, full)
    return cut._replace(mask=jnp.ones(n))


@pytest.fixture(scope="module")
def robot():
    return dj.T3KR()


@pytest.fixture(scope="module")
def task1k():
    return short_task(1000)  # 0.4 s: rest, move P0 -> P1, start of throw 1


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


@pytest.mark.parametrize("law", ("rdcal_ag", "dcal_sliding"))
def test_stable_laws_keep_sub_micrometre_with_adaptation_on(robot, task1k, law):
    sc = dj.scenario("S1", noise_std=0.0, I_arm_error=0.0, m_hat0=robot.m_ip0, payloads=np.zeros(8))
    out = dj.simulate(robot, law, dj.paper_gains(law), sc, jax.random.key(0), task1k)
    assert float(dj.rmse_cartesian(out)) < 1e-3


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


def test_adaptive_gains_stay_above_minimum(robot):
    task = short_task(3000)
    g = dj.paper_gains("rdcal_ag")
    out = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(3), task)
    assert np.all(np.asarray(out.Lambda_p) >= g["Lambda_pm"])
    assert np.all(np.asarray(out.Lambda_v) >= g["Lambda_vm"])
    assert float(jnp.max(out.Lambda_p)) > g["Lambda_pm"] * 1.01  # the gains do adapt


def _synthetic_rollout(rng, n=50):
    X_d = rng.normal(size=(n, 4))
    X = X_d + 1e-3 * rng.normal(size=(n, 4))
    q_d = rng.normal(size=(n, 4))
    q = q_d + 1e-3 * rng.normal(size=(n, 4))
    mask = (np.arange(n) < 40).astype(float)
    z = jnp.zeros(())
    summ = dj.Summary(z, z, z, jnp.zeros(4), z, z, z, jnp.zeros((8, 8)), jnp.zeros((), bool))
    return dj.Rollout(jnp.arange(n) * 4e-4, q, q_d, X, X_d, None, None, None, None, None, None, mask,
                      jnp.zeros(8), jnp.zeros(3), jnp.asarray(100.0), jnp.asarray(20.0), summ,
                      jnp.zeros((), bool))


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


def test_summary_matches_recorded_trajectories(robot, task1k):
    sc = dj.scenario("S1")
    full = dj.simulate(robot, "rdcal_ag", dj.paper_gains("rdcal_ag"), sc, jax.random.key(1), task1k)
    lean = dj.simulate(robot, "rdcal_ag", dj.paper_gains("rdcal_ag"), sc, jax.random.key(1), task1k, record=False)
    assert lean.X is None
    assert float(dj.rmse_cartesian(lean)) == pytest.approx(float(dj.rmse_cartesian(full)), rel=1e-10)
    assert float(dj.rmse_joint(lean)) == pytest.approx(float(dj.rmse_joint(full)), rel=1e-10)
    np.testing.assert_allclose(np.asarray(lean.summary.tau_peak), np.max(np.abs(np.asarray(full.tau)), 0), rtol=1e-12)


def test_vmap_over_scenarios_equals_separate_calls(robot, task1k):
    scs = [dj.scenario("S1", I_arm_error=e, noise_std=s) for e, s in ((0.1, 1e-5), (-0.1, 2e-5), (0.0, 0.0))]
    g = dj.paper_gains("dcal_sliding")
    run = lambda sc: dj.simulate(robot, "dcal_sliding", g, sc, jax.random.key(7), task1k, record=False)
    batched = jax.vmap(run)(dj.scenarios.stack(scs))
    for i, sc in enumerate(scs):
        one = run(sc)
        assert float(batched.summary.se_cart[i]) == pytest.approx(float(one.summary.se_cart), rel=1e-10)


def test_same_key_same_result_different_key_different_noise(robot, task1k):
    g = dj.paper_gains("rdcal_ag")
    sc = dj.scenario("S1")
    a = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(5), task1k)
    b = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(5), task1k)
    c = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(6), task1k)
    np.testing.assert_array_equal(np.asarray(a.tau), np.asarray(b.tau))
    assert not np.allclose(np.asarray(a.tau), np.asarray(c.tau))


def test_divergence_is_flagged_and_metrics_are_nan(robot, task1k):
    g = dj.paper_gains("dcal")
    g["Lambda_v"] = 1e5  # far past the sampled-data stability limit at dt = 0.4 ms
    out = dj.simulate(robot, "dcal", g, dj.scenario("S1"), jax.random.key(0), task1k)
    assert bool(out.diverged)
    assert np.isnan(float(dj.rmse_cartesian(out))) and np.all(np.isnan(np.asarray(dj.peak_torque(out))))


def test_landing_error_small_with_good_tracking(robot):
    """With a perfect model and no noise, the thrown objects land close to P_f."""
    task = dj.pick_and_throw(9 * 9.81, n_steps=tr.default_horizon())
    sc = dj.scenario("S2", noise_std=0.0, I_arm_error=0.0, m_hat0=robot.m_ip0, payloads=np.zeros(8))
    g = dj.paper_gains("rdcal_ag")
    g["K"] = 0.0
    out = dj.simulate(robot, "rdcal_ag", g, sc, jax.random.key(0), task, record=False)
    err = np.asarray(dj.landing_error(out))
    assert err.shape == (8,) and np.all(err < 5.0), err  # mm
    # Landing from a state off by 1 cm/s lands visibly elsewhere: the metric is sensitive.
    st = out.summary.release_state.at[:, 4].add(0.01)
    assert np.all(np.asarray(dj.landing_error(out._replace(summary=out.summary._replace(release_state=st)))) > 2.0)


@pytest.mark.parametrize("bad, match", [
    (dict(controller="pid"), "unknown controller"),
    (dict(gains={"Lambda_p": 1.0}), "miss"),
    (dict(gains={**dj.paper_gains("dcal"), "K": -1.0}), "K"),
    (dict(gains={**dj.paper_gains("dcal"), "sigma": float("nan")}), "sigma"),
    (dict(gains={**dj.paper_gains("dcal"), "beta": 1.0}), "beta"),
])
def test_bad_input(robot, task1k, bad, match):
    kw = dict(controller="dcal", gains=dj.paper_gains("dcal"))
    kw.update(bad)
    with pytest.raises(ValueError, match=match):
        dj.simulate(robot, kw["controller"], kw["gains"], dj.scenario("S1"), jax.random.key(0), task1k)


def test_unknown_scenario():
    with pytest.raises(ValueError, match="S3"):
        dj.scenario("S3")


def test_chunked_scan_equals_scan():
    """The simulator's two-level time loop gives lax.scan's carry and outputs, for n below,
    at and off a multiple of the chunk."""
    from dcaljax.simulation import CHUNK, _chunked_scan
    body = lambda c, x: (0.9 * c + jnp.sin(x[0]) * x[1], c * x[1])
    for n in (CHUNK - 3, 2 * CHUNK, 5 * CHUNK + 7):
        xs = (jnp.linspace(0.0, 3.0, n), jnp.cos(jnp.arange(n) * 0.1))
        for unroll in (1, 3):
            c1, y1 = _chunked_scan(body, jnp.ones(2), xs, n, unroll)
            c2, y2 = jax.lax.scan(body, jnp.ones(2), xs)
            np.testing.assert_array_equal(np.asarray(c1), np.asarray(c2))
            np.testing.assert_array_equal(np.asarray(y1), np.asarray(y2))


def test_unroll_keeps_the_rollout(robot, task1k):
    g = dj.paper_gains("rdcal_ag")
    a = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(2), task1k)
    b = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(2), task1k, unroll=2)
    np.testing.assert_allclose(np.asarray(b.tau), np.asarray(a.tau), rtol=1e-9, atol=1e-9)
    with pytest.raises(ValueError, match="unroll"):
        dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), jax.random.key(2), task1k, unroll=0)


def test_simulate_with_default_task_under_jit(robot):
    """simulate(task=None) builds the P&T task itself; under an outer jit (robot, gains and
    scenario closed over) it gives the eager result."""
    sc, g = dj.scenario("S2"), dj.paper_gains("dcal")
    run = lambda k: dj.simulate(robot, "dcal", g, sc, k, record=False).summary.se_cart
    np.testing.assert_allclose(jax.jit(run)(jax.random.key(4)), run(jax.random.key(4)), rtol=1e-9)
