"""Deflection feedforward (`<law>_defl`) and link-side sensing on elastic joints (docs/MODEL.md,
*Deflection compensation*, *Sensing*).

A platform held still on springs: the rotor encoder reads theta = q + tau / k, so a law that
servoes theta leaves the link off by the deflection; with k_hat = k the shifted reference puts
theta where the spring carries the holding torque and the link error vanishes; a link encoder
sees q itself. k_hat = inf is the law; the gradient w.r.t. k_hat matches central differences.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from conftest import short_task
from dcaljax.sim.controllers import validate_gains
from dcaljax.sim.plant import PlantState, make_plant, read
from dcaljax.model.kinematics import chain_constants

K = 5e4


@pytest.fixture(scope="module")
def hold_task():
    """A quasi-static reference: the first pose of the task held for 0.12 s, no object."""
    t = short_task(300)
    n = t.t.shape[0]
    rest = lambda a: jnp.broadcast_to(a[0], a.shape)
    z = lambda a: jnp.zeros_like(a)
    return t._replace(
        X=rest(t.X),
        Xd=z(t.Xd),
        Xdd=z(t.Xdd),
        q=rest(t.q),
        qd=z(t.qd),
        qdd=z(t.qdd),
        payload=jnp.zeros(n),
        obj=jnp.full(n, -1, t.obj.dtype),
    )


def elastic(robot, **kw):
    """S1 on two-mass joints of stiffness K, no noise, the true platform mass known (m_hat0)."""
    return dj.scenario(
        "S1", joint_stiffness=K, joint_damping=6.0, I_act_motor_side=1.0, noise_std=0.0, m_hat0=robot.m_ip0, **kw
    )


def joint_error(out):
    return float(jnp.max(jnp.abs(out.q[-50:] - out.q_d[-50:])))


@pytest.mark.slow
@pytest.mark.parametrize("law", ["dcal", "rdcal_ag"])
def test_feedforward_removes_the_static_deflection(robot, hold_task, law):
    """k_hat = k: the link error at rest vanishes (round-off); uncompensated it is the
    deflection hold / k (about 3 mrad); a link encoder alone removes it too."""
    sc = elastic(robot)
    g = dj.paper_gains(law)
    off = dj.simulate(robot, law, g, sc, jax.random.key(0), hold_task)
    on = dj.simulate(robot, law + "_defl", {**g, "k_hat": K}, sc, jax.random.key(0), hold_task)
    link = dj.simulate(robot, law, g, elastic(robot, sensing=1), jax.random.key(0), hold_task)
    hold = dj.cartesian_regressor(robot, hold_task.X[0], jnp.zeros(4)) * robot.m_ip0 + robot.g * robot.m_req * jnp.cos(
        hold_task.q[0]
    )
    assert joint_error(off) > 0.3 * float(jnp.max(jnp.abs(hold))) / K
    assert joint_error(on) < 1e-9
    assert joint_error(link) < 1e-9
    assert not bool(off.diverged | on.diverged | link.diverged)


@pytest.mark.slow
def test_infinite_k_hat_is_the_law(robot):
    """k_hat = inf: the same values reach the law (shift 0); the compiled graph differs, so the
    rollout agrees to round-off (measured: 1 ulp of tau)."""
    task = short_task(200)
    sc = dj.scenario("S1-hw")
    a = dj.simulate(robot, "rdcal_ag", dj.paper_gains("rdcal_ag"), sc, jax.random.key(0), task)
    b = dj.simulate(
        robot, "rdcal_ag_defl", {**dj.paper_gains("rdcal_ag"), "k_hat": jnp.inf}, sc, jax.random.key(0), task
    )
    np.testing.assert_allclose(np.asarray(b.tau), np.asarray(a.tau), rtol=1e-13, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.X), np.asarray(a.X), rtol=0, atol=1e-15)


@pytest.mark.slow
def test_gradient_wrt_k_hat_matches_central_differences(robot):
    task = short_task(200)
    sc = elastic(robot)._replace(m_hat0=jnp.asarray(0.0))

    def loss(k_hat):
        g = {**dj.paper_gains("dcal"), "k_hat": k_hat}
        out = dj.simulate(robot, "dcal_defl", g, sc, jax.random.key(0), task, record=False)
        return dj.sim.metrics.summary_rmse(out.summary)[0]

    k0, h = 4e4, 40.0
    grad = float(jax.grad(loss)(k0))
    fd = (float(loss(k0 + h)) - float(loss(k0 - h))) / (2 * h)
    assert abs(fd) > 1e-9
    assert grad == pytest.approx(fd, rel=1e-4)


def test_link_encoder_sees_q_rotor_encoder_sees_theta(robot):
    q = jnp.array([0.1, 0.2, 0.3, 0.4])
    s = PlantState(theta=q + jnp.array([1e-3, -2e-3, 3e-3, -4e-3]))
    nr, nl = jnp.full(4, 1e-6), jnp.full(4, -2e-6)
    ch = chain_constants(robot, jnp.float64)
    for side, want in ((0, (s.theta + nr, s.theta + nr)), (1, (q + nl, q + nl)), (2, (q + nl, s.theta + nr))):
        sc = elastic(robot, sensing=side)
        P = make_plant(robot, sc, ch, jnp.asarray(4e-4), 1)
        got = read(P, q, s, jnp.concatenate([nr, nl]))
        for g, w in zip(got, want):
            np.testing.assert_array_equal(np.asarray(g), np.asarray(w))
    P = make_plant(robot, elastic(robot, sensing=1, link_counts=2.0**16), ch, jnp.asarray(4e-4), 1)
    quantum = 2 * np.pi / 2**16  # the link encoder sits at the joint: no gear ratio
    qm = np.asarray(read(P, q, s, jnp.zeros(8))[0])
    np.testing.assert_allclose(qm / quantum, np.round(np.asarray(q) / quantum), rtol=0, atol=1e-9)


def test_k_hat_domain():
    g = dj.paper_gains("dcal_defl")
    assert validate_gains("dcal_defl", {**g, "k_hat": np.inf})
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match="k_hat"):
            validate_gains("dcal_defl", {**g, "k_hat": bad})
    with pytest.raises(ValueError, match="sensing"):
        dj.simulate(
            dj.T3KR(),
            "dcal",
            dj.paper_gains("dcal"),
            dj.scenario("S1", link_counts=2.0**16),
            jax.random.key(0),
            short_task(10),
        )
