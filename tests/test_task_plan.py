"""The P&T task as a plan evaluated inside the time loop (`task_plan`, `simulate(task=plan)`).

The streamed rollout (a sampled `Task`) is the reference: a plan must give the same closed loop
to round-off, for the rigid and the hardware plant, under vmap over a_max, and its derivatives.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.model.trajectory import plan_at, sample_plan, task_plan

G = 9.81
N = 1500  # samples: through the first pick dwell, the first throw and its release


def _pair(law, gains, sc, n_steps=N, **kw):
    r = dj.T3KR()
    key = jax.random.key(3)
    stream = dj.simulate(r, law, gains, sc, key, dj.pick_and_throw(sc.a_max, r, n_steps=n_steps), record=False, **kw)
    plan = dj.simulate(r, law, gains, sc, key, task_plan(sc.a_max, r, n_steps=n_steps), record=False, **kw)
    return stream.summary, plan.summary


@pytest.mark.slow
def test_sample_plan_is_pick_and_throw_and_plan_at_matches_every_sample():
    for a in (4.2 * G, 7.3 * G, 9.0 * G):
        task, plan = dj.pick_and_throw(a), task_plan(a)
        for f, x, y in zip(task._fields, task, sample_plan(plan)):
            np.testing.assert_array_equal(x, y, err_msg=f)
        k = np.array([0, 1, 999, 4321, task.t.shape[0] - 1])
        X, Xd, Xdd, carried = jax.vmap(lambda t: plan_at(plan, t))(task.t[k])  # one time at a time, as the loop
        np.testing.assert_allclose(X, task.X[k], rtol=0, atol=1e-15)
        np.testing.assert_allclose(Xdd, task.Xdd[k], rtol=0, atol=1e-12)
        np.testing.assert_array_equal(dj.model.trajectory.carried_object(carried), task.obj[k])


@pytest.mark.slow
@pytest.mark.parametrize("law", ["dcal", "arise", "rdcal_ag"])
def test_plan_rollout_equals_streamed_rollout(law):
    g = dj.paper_gains(law)
    g = dict(g, K=g["K"] * 0.1) if "K" in g else g  # Table 2's K rings: round-off grows there (benchmarks)
    s, p = _pair(law, g, dj.scenario("S2"))
    assert float(s.n) == float(p.n) == N
    for f in ("se_cart", "se_joint", "tau_peak", "over2", "tv", "release_state"):
        np.testing.assert_allclose(getattr(p, f), getattr(s, f), rtol=1e-10, atol=1e-14, err_msg=f)
    assert not bool(p.diverged)


@pytest.mark.slow
def test_plan_on_hardware_plant_and_payload_schedule():
    # hw plant (delay buffer, current loop, two-mass joints; no encoder counts, whose rounding
    # turns round-off into whole counts), a friction/disturbance scenario and every payload
    sc = dj.scenario("S1-hw")._replace(encoder_counts=None, viscous=jnp.full(4, 1.5), tau_dist=jnp.full(4, 3.0))
    g = dj.paper_gains("rdcal_ag")
    s, p = _pair("rdcal_ag", dict(g, K=g["K"] * 0.1), sc)
    for f in ("se_cart", "tau_peak", "release_state"):
        np.testing.assert_allclose(getattr(p, f), getattr(s, f), rtol=1e-9, atol=1e-14, err_msg=f)
    # the payload schedule reaches the plant: a heavier first object changes the planned rollout as the streamed one
    s2, p2 = _pair("rdcal_ag", dict(g, K=g["K"] * 0.1), sc._replace(payloads=sc.payloads.at[0].set(0.4)))
    assert abs(float(p2.se_cart) / float(p.se_cart) - 1) > 1e-3
    np.testing.assert_allclose(p2.se_cart, s2.se_cart, rtol=1e-9)


@pytest.mark.slow
def test_plan_vmaps_over_a_max_and_records_like_a_task():
    r, g = dj.T3KR(), dj.paper_gains("dcal")
    a = jnp.array([4.3, 6.0, 8.9]) * G
    scs = jax.vmap(lambda x: dj.scenario("S1")._replace(a_max=x))(a)
    key = jax.random.key(0)
    run = lambda s: dj.simulate(r, "dcal", g, s, key, task_plan(s.a_max, r, n_steps=800), record=False).summary.se_cart
    batch = jax.jit(jax.vmap(run))(scs)
    one = [float(run(jax.tree_util.tree_map(lambda v: v[i], scs))) for i in range(3)]
    np.testing.assert_allclose(batch, one, rtol=1e-12)
    assert len(set(one)) == 3  # a_max reaches the reference
    # record=True samples the plan: the Rollout of the sampled Task, bit for bit
    sc = dj.scenario("S2")
    a_out = dj.simulate(r, "dcal", g, sc, key, task_plan(sc.a_max, r, n_steps=300))
    b_out = dj.simulate(r, "dcal", g, sc, key, dj.pick_and_throw(sc.a_max, r, n_steps=300))
    for f, x, y in zip(a_out._fields, a_out, b_out):
        for u, v in zip(jax.tree_util.tree_leaves(x), jax.tree_util.tree_leaves(y)):
            np.testing.assert_array_equal(u, v, err_msg=f)


@pytest.mark.slow
def test_plan_derivative_equals_streamed_derivative():
    r, sc, key = dj.T3KR(), dj.scenario("S1"), jax.random.key(1)
    g0 = {k: jnp.asarray(v, float) for k, v in dj.paper_gains("rdcal_ag").items()}
    g0["K"] = g0["K"] * 0.1

    def loss(task):
        return lambda u: dj.rmse_cartesian(
            dj.simulate(
                r,
                "rdcal_ag",
                {k: v * jnp.exp(u[i]) for i, (k, v) in enumerate(g0.items())},
                sc,
                key,
                task,
                record=False,
            )
        )

    u0, du = jnp.zeros(len(g0)), jnp.linspace(-1.0, 1.0, len(g0))
    _, d_stream = jax.jvp(loss(dj.pick_and_throw(sc.a_max, r, n_steps=N)), (u0,), (du,))
    _, d_plan = jax.jvp(loss(task_plan(sc.a_max, r, n_steps=N)), (u0,), (du,))
    np.testing.assert_allclose(d_plan, d_stream, rtol=1e-8)
    assert abs(float(d_plan)) > 0


@pytest.mark.slow
def test_infeasible_plan_is_flagged_under_jit():
    r, g = dj.T3KR(), dj.paper_gains("dcal")
    with pytest.raises(ValueError, match="cannot reach"):
        task_plan(3.0 * G)
    run = jax.jit(
        lambda a: (
            dj.simulate(
                r,
                "dcal",
                g,
                dj.scenario("S1")._replace(a_max=a),
                jax.random.key(0),
                task_plan(a, r, n_steps=200),
                record=False,
            ).diverged
        )
    )
    assert bool(run(3.0 * G)) and not bool(run(4.3 * G))
