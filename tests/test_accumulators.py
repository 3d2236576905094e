"""The Summary accumulators of `simulate` (what tuning and Monte Carlo use instead of the
trajectories) and the tuner's loss terms, recomputed in NumPy from a recorded rollout.

The joint-side torque limit is lowered (tau_max 28.9 -> 12 N m motor side, 240 N m joint side,
below the peaks of this window) so that the over-limit and saturation accumulators are non-zero,
and the task's mask has holes, so that every accumulator must weigh its samples by it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.tuning import Objective, make_space

N = 2600  # 1.04 s of S1: two throws (release samples 1139 and 2531), six releases outside the window
# Sums of N float64 terms accumulated in another order than NumPy's: round-off ~1e-13 relative.
# A wrong weight (dt, a mask missed, the applied instead of the commanded torque) or an
# off-by-one sample (tv from the first step, release state one sample late) is >= 1e-4.
RTOL = 1e-10


@pytest.fixture(scope="module")
def recorded():
    robot = dj.T3KR().replace(tau_max=12.0)
    obj = Objective(make_space("rdcal_ag"), ("S1",), robot=robot, n_steps=N, w_tau=1e3, w_tv=0.1)
    task = jax.tree_util.tree_map(lambda a: a[0], obj.tasks)
    k = np.arange(N)
    # holes: 10 samples inside a run of saturated samples (1091-1110) and 200 samples of the move
    # to the second pick; the first sample is kept (tv must skip it: there is no previous torque)
    task = task._replace(mask=jnp.asarray((~((k >= 1095) & (k < 1105)) & ~((k >= 1500) & (k < 1700))).astype(float)))
    g = dj.paper_gains("rdcal_ag")
    out = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), obj.keys[0], task)
    lean = dj.simulate(robot, "rdcal_ag", g, dj.scenario("S1"), obj.keys[0], task, record=False)
    return robot, obj, task, out, lean


def numpy_summary(robot, task, out):
    """The accumulators from the recorded trajectories (the state at each sample, before the step)."""
    m = np.asarray(out.mask)
    tau, lim, dt = np.asarray(out.tau), float(robot.tau_limit), float(task.dt)
    ex = (np.asarray(out.X) - np.asarray(out.X_d))[:, :3]
    eq = np.asarray(out.q) - np.asarray(out.q_d)
    over = np.maximum(np.abs(tau) - lim, 0.0)
    rel = np.zeros((8, 8))
    for j, i in enumerate(np.asarray(task.release_index)):
        if 0 <= i < N:
            rel[j] = np.concatenate([np.asarray(out.X)[i], np.asarray(out.Xdot)[i]])
    return dict(
        n=m.sum(),
        se_cart=np.sum(m * np.sum(ex**2, 1)),
        se_joint=np.sum(m * np.sum(eq**2, 1)),
        tau_peak=np.max(m[:, None] * np.abs(tau), 0),
        sat_steps=np.sum(m * np.any(np.abs(tau) >= lim, 1)),
        over2=dt * np.sum(m * np.sum(over**2, 1)),
        tv=np.sum(m[1:] * np.sum(np.abs(np.diff(tau, axis=0)), 1)),
        release_state=rel,
    )


@pytest.mark.slow
def test_summary_equals_numpy_recomputation(recorded):
    robot, obj, task, out, lean = recorded
    ref = numpy_summary(robot, task, out)
    assert ref["over2"] > 0 and 0 < ref["sat_steps"] < ref["n"] < N  # the penalties are active, mask has holes
    hole = np.asarray(out.mask) == 0
    assert np.any(hole & np.any(np.abs(np.asarray(out.tau)) >= float(robot.tau_limit), 1))  # saturated in a hole
    assert out.mask[0] == 1 and np.max(np.abs(np.asarray(out.tau[0]))) > 1.0  # a first torque tv must not count
    assert np.count_nonzero(ref["release_state"].any(1)) == 2
    for s in (out.summary, lean.summary):
        for k, v in ref.items():
            np.testing.assert_allclose(np.asarray(getattr(s, k)), v, rtol=RTOL, atol=0, err_msg=k)
        assert not bool(s.diverged)
    # the metrics read them: saturation fraction, motor-side peak, RMSE from the summary
    assert float(dj.saturation_fraction(lean)) == pytest.approx(ref["sat_steps"] / ref["n"], rel=RTOL)
    np.testing.assert_allclose(dj.peak_torque(lean), ref["tau_peak"] / 20.0, rtol=RTOL)
    assert float(dj.rmse_cartesian(lean)) == pytest.approx(1e3 * np.sqrt(ref["se_cart"] / ref["n"]), rel=RTOL)


@pytest.mark.slow
def test_loss_terms_equal_numpy_recomputation(recorded):
    """dcaljax/tuning/objective.py: RMSE_Tc + w_tau over2 / (lim^2 n dt) + w_tv tv / (lim n), from the
    NumPy sums of the recorded rollout."""
    robot, obj, task, out, lean = recorded
    ref = numpy_summary(robot, task, out)
    lim, n, dt = float(robot.tau_limit), ref["n"], float(task.dt)
    rmse = 1e3 * np.sqrt(ref["se_cart"] / n)
    pen_tau, pen_tv = ref["over2"] / (lim**2 * n * dt), ref["tv"] / (lim * n)
    t = obj.terms(jax.tree_util.tree_map(lambda a: a[None], lean.summary))
    assert float(t["pen_tau"][0]) == pytest.approx(pen_tau, rel=RTOL) and pen_tau > 1e-4
    assert float(t["pen_tv"][0]) == pytest.approx(pen_tv, rel=RTOL) and pen_tv > 0
    assert float(t["rmse_tc"][0]) == pytest.approx(rmse, rel=RTOL)
    total = rmse + 1e3 * pen_tau + 0.1 * pen_tv
    assert float(t["total"][0]) == pytest.approx(total, rel=RTOL)
    assert float(t["peak_motor"][0]) == pytest.approx(np.max(ref["tau_peak"]) / 20.0, rel=RTOL)
