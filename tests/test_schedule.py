"""Gains scheduled over the task's phases (`simulate(schedule="carry")`, `make_space(phases=2)`)
and in time (`simulate(schedule="time:K")`, `make_space(knots=K)`).

Phase 0 holds while no object is carried, phase 1 from an object's grip to its release; a time
schedule's K knots lie evenly over the default horizon.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.files.gains_file import load_gains, load_schedule, save_gains
from dcaljax.tuning import Objective, make_space, to_params
from dcaljax.tuning.parameterization import from_params
from dcaljax.sim.step import knot_gains
from dcaljax.model.trajectory import default_horizon

N = 1000


def _setup():
    r, sc, key = dj.T3KR(), dj.scenario("S1"), jax.random.key(0)
    g = dj.paper_gains("rdcal_ag")
    return r, sc, key, dict(g, K=g["K"] * 0.1), dj.pick_and_throw(sc.a_max, r, n_steps=N)


@pytest.mark.slow
def test_equal_phases_are_the_constant_gains_and_phase_1_acts_only_while_carrying():
    r, sc, key, g, task = _setup()
    a = dj.simulate(r, "rdcal_ag", g, sc, key, task)
    both = {k: jnp.array([v, v]) for k, v in g.items()}
    b = dj.simulate(r, "rdcal_ag", both, sc, key, task, schedule="carry")
    np.testing.assert_allclose(b.tau, a.tau, rtol=0, atol=1e-9)  # 164 N m peak: round-off of the law
    first = int(np.argmax(np.asarray(task.obj) >= 0))  # the first grip
    assert 0 < first < N
    stiff = dict(both, Lambda_pm=jnp.array([g["Lambda_pm"], 3 * g["Lambda_pm"]]))
    c = dj.simulate(r, "rdcal_ag", stiff, sc, key, task, schedule="carry")
    np.testing.assert_allclose(c.tau[:first], a.tau[:first], rtol=0, atol=1e-9)
    assert np.max(np.abs(c.tau[first : first + 20] - a.tau[first : first + 20])) > 1e-2
    # the same in the in-loop plan, and per-joint values per phase (2, 4)
    pj = dict(stiff, lam=jnp.array([[g["lam"]] * 4, [g["lam"], 2 * g["lam"], g["lam"], g["lam"]]]))
    s = dj.simulate(r, "rdcal_ag", pj, sc, key, task, schedule="carry", record=False)
    p = dj.simulate(r, "rdcal_ag", pj, sc, key, dj.task_plan(sc.a_max, r, n_steps=N), schedule="carry", record=False)
    np.testing.assert_allclose(p.summary.se_cart, s.summary.se_cart, rtol=1e-9)


@pytest.mark.slow
def test_schedule_input_errors():
    r, sc, key, g, task = _setup()
    both = {k: jnp.array([v, v]) for k, v in g.items()}
    with pytest.raises(ValueError, match="schedule=..."):
        dj.simulate(r, "rdcal_ag", both, sc, key, task)
    with pytest.raises(ValueError, match=r"shape \(2,\) or \(2, 4\)"):
        dj.simulate(r, "rdcal_ag", g, sc, key, task, schedule="carry")
    with pytest.raises(ValueError, match="unknown gain schedule"):
        dj.simulate(r, "rdcal_ag", both, sc, key, task, schedule="phase")
    with pytest.raises(ValueError, match="phases"):
        make_space("rdcal_ag", phases=3)


@pytest.mark.slow
def test_space_and_objective_with_phases():
    for per_joint in (False, True):
        sp = make_space("rdcal_ag", tune=("Lambda_pm", "K"), per_joint=per_joint, phases=2)
        assert sp.size == 2 * 2 * (4 if per_joint else 1) and sp.schedule == "carry"
        u = to_params(sp, sp.base_gains()) + 0.01 * np.arange(sp.size)
        np.testing.assert_allclose(to_params(sp, {k: np.asarray(v) for k, v in from_params(sp, u).items()}), u)
    g = dj.paper_gains("rdcal_ag")
    base = dict(g, K=g["K"] * 0.1)
    flat, sched = make_space("rdcal_ag", base=base), make_space("rdcal_ag", base=base, phases=2)
    o1, o2 = Objective(flat, ("S1",), n_steps=400), Objective(sched, ("S1",), n_steps=400)
    l1 = float(o1.loss(to_params(flat, flat.base_gains()))[0])
    l2 = float(o2.loss(to_params(sched, sched.base_gains()))[0])
    assert l2 == pytest.approx(l1, rel=1e-10)
    # the Gauss-Newton gradient of the scheduled loss: the two phases of a gain sum to the shared gain's
    _, gf, _, _ = o1.gauss_newton(to_params(flat, flat.base_gains()))
    _, gs, _, _ = o2.gauss_newton(to_params(sched, sched.base_gains()))
    np.testing.assert_allclose(np.asarray(gs).reshape(-1, 2).sum(1), gf, rtol=1e-6, atol=1e-9 * np.abs(gf).max())


def test_schedule_file_round_trip(tmp_path):
    g = {k: np.array([v, 2 * v]) for k, v in dj.paper_gains("rdcal_ag").items()}
    path = tmp_path / "gains.json"
    save_gains(path, "rdcal_ag", g, schedule="carry")
    name, back, schedule = load_schedule(path)
    assert name == "rdcal_ag" and schedule == "carry"
    for k in g:
        np.testing.assert_array_equal(back[k], g[k])
    with pytest.raises(ValueError, match="load_schedule"):
        load_gains(path)


# ------------------------------------------------------------------------ schedules in time


def test_knot_gains_equal_knots_are_the_gain_bit_for_bit_and_unequal_ones_pass_their_knots():
    """Equal knots give the gain itself at every step, bit for bit (g_i + s 0); unequal ones give
    knot i at its step, stay between neighbouring knots (positive gains stay positive), are C1
    (zero slope at a knot from both sides), and the function works under jit, vmap and grad."""
    H, K = default_horizon(), 8
    k = jnp.arange(H)
    g = {"a": jnp.full(K, 0.7310585786300049), "b": jnp.full((K, 4), 1.0 / 3.0)}
    out = jax.jit(jax.vmap(lambda kk: knot_gains(g, kk, K)))(k)
    assert np.array_equal(np.asarray(out["a"]), np.full(H, 0.7310585786300049))
    assert np.array_equal(np.asarray(out["b"]), np.full((H, 4), 1.0 / 3.0))
    v = jnp.asarray([1.0, 4.0, 0.5, 0.5, 3.0, 2.0, 9.0, 0.1])
    f = jax.jit(jax.vmap(lambda kk: knot_gains({"v": v}, kk, K)["v"]))
    span = (H - 1) / (K - 1)
    at = np.asarray(f(jnp.asarray([round(i * span) for i in range(K)])))
    np.testing.assert_allclose(at, np.asarray(v), rtol=1e-6)  # the knots (steps rounded to integers)
    y, x = np.asarray(f(k)), np.asarray(k) / span
    i = np.minimum(np.floor(x).astype(int), K - 2)
    lo, hi = np.minimum(v[i], v[i + 1]), np.maximum(v[i], v[i + 1])
    assert np.all((lo - 1e-15 <= y) & (y <= hi + 1e-15)) and np.all(y > 0)
    slope = jax.vmap(jax.grad(lambda kk: knot_gains({"v": v}, kk, K)["v"]))
    at_knot = np.asarray(slope(jnp.asarray([2 * span - 1e-6, 2 * span + 1e-6, 4.5 * span])))
    assert abs(at_knot[0]) < 1e-8 and abs(at_knot[1]) < 1e-8 and abs(at_knot[2]) > 1e-4
    dv = jax.grad(lambda vv: knot_gains({"v": vv}, 2.5 * span, K)["v"])(v)  # the two knots about it
    np.testing.assert_allclose(np.asarray(dv)[[2, 3]], [0.5, 0.5], rtol=1e-12)
    assert np.count_nonzero(np.asarray(dv)) == 2


@pytest.mark.slow
def test_time_schedule_with_equal_knots_is_the_constant_gains():
    """K equal knots: bit for bit the carry schedule with equal phases and any other K, and the
    constant gains to round-off. Not bit for bit the constant gains: with a gain constant over the
    loop, XLA rewrites x / gain (tanh(e_v / eps)) into x * (1 / gain) outside it, which a gain
    computed per step (any schedule) does not get. A changed knot 3 of 64 leaves every step
    before its support (x < 2) bit for bit, and changes the run after it."""
    r, sc, key, g, task = _setup()
    a = dj.simulate(r, "rdcal_ag", g, sc, key, task)
    carry = dj.simulate(r, "rdcal_ag", {k: jnp.array([v, v]) for k, v in g.items()}, sc, key, task, schedule="carry")
    runs = {}
    for K in (2, 64):
        kn = {k: jnp.full((K,), v) for k, v in g.items()}
        runs[K] = dj.simulate(r, "rdcal_ag", kn, sc, key, task, schedule=f"time:{K}")
        assert np.array_equal(np.asarray(runs[K].tau), np.asarray(carry.tau))
        assert np.array_equal(np.asarray(runs[K].X), np.asarray(carry.X))
    np.testing.assert_allclose(runs[64].tau, a.tau, rtol=0, atol=1e-9)  # 164 N m peak: round-off of the law
    kn = {k: jnp.full((64,), v) for k, v in g.items()}
    kn["Lambda_pm"] = kn["Lambda_pm"].at[3].set(3 * g["Lambda_pm"])
    c = dj.simulate(r, "rdcal_ag", kn, sc, key, task, schedule="time:64")
    first = int(np.ceil(2 * (default_horizon() - 1) / 63))  # x = 2 at this step
    assert np.array_equal(np.asarray(c.tau[:first]), np.asarray(runs[64].tau[:first]))
    assert np.max(np.abs(np.asarray(c.tau[first:]) - np.asarray(runs[64].tau[first:]))) > 1e-2
    with pytest.raises(ValueError, match="time:K"):
        dj.simulate(r, "rdcal_ag", kn, sc, key, task, schedule="time:1")


@pytest.mark.slow
def test_space_objective_and_file_with_knots(tmp_path):
    """make_space(knots=K): K values per gain, schedule 'time:K', u round trip; the loss at equal
    knots is the carry schedule's bit for bit, and the knots' gradients sum to the shared gain's;
    a gains file with the schedule reads back with load_schedule."""
    sp = make_space("rdcal_ag", tune=("Lambda_pm", "K"), per_joint=True, knots=4)
    assert sp.size == 2 * 4 * 4 and sp.schedule == "time:4" and sp.labels()[4] == "Lambda_pm@1[0]"
    u = to_params(sp, sp.base_gains()) + 0.01 * np.arange(sp.size)
    np.testing.assert_allclose(to_params(sp, {k: np.asarray(v) for k, v in from_params(sp, u).items()}), u)
    with pytest.raises(ValueError, match="exclude"):
        make_space("rdcal_ag", phases=2, knots=4)
    g = dj.paper_gains("rdcal_ag")
    base = dict(g, K=g["K"] * 0.1)
    carry, timed = make_space("rdcal_ag", base=base, phases=2), make_space("rdcal_ag", base=base, knots=4)
    o2, o4 = Objective(carry, ("S1",), n_steps=400), Objective(timed, ("S1",), n_steps=400)
    u2, u4 = to_params(carry, carry.base_gains()), to_params(timed, timed.base_gains())
    assert float(o4.loss(u4)[0]) == float(o2.loss(u2)[0])
    _, g2, _, _ = o2.gauss_newton(u2)
    _, g4, _, _ = o4.gauss_newton(u4)
    np.testing.assert_allclose(np.asarray(g4).reshape(-1, 4).sum(1), np.asarray(g2).reshape(-1, 2).sum(1), rtol=1e-9)
    G = np.abs(np.asarray(g4).reshape(-1, 4))
    assert G[:, 2:].max() == 0 and G[:, 1].max() > 0  # 400 steps (x < 0.11): knots 0 and 1's interval only
    path = tmp_path / "gains.json"
    gk = {k: np.asarray(v) * np.linspace(1, 2, 4).reshape((4,) + (1,) * np.ndim(v)) for k, v in g.items()}
    save_gains(path, "rdcal_ag", gk, schedule="time:4")
    name, back, schedule = load_schedule(path)
    assert name == "rdcal_ag" and schedule == "time:4"
    for k in g:
        np.testing.assert_array_equal(back[k], gk[k])
