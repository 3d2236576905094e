"""Gains scheduled over the task's phases (`simulate(schedule="carry")`, `make_space(phases=2)`).

Phase 0 holds while no object is carried, phase 1 from an object's grip to its release.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.files.gains_file import load_gains, load_schedule, save_gains
from dcaljax.tuning import Objective, make_space, to_params
from dcaljax.tuning.parameterization import from_params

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
