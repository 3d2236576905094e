"""dj.simulate against the NumPy closed loop of benchmarks/reference_numpy.py (independent
kinematics, np.linalg.solve, a Python loop over time): same noise samples, same RMSE, for the
four laws, with friction, a disturbance torque, saturation and a velocity filter."""

import jax
import numpy as np
import pytest

import dcaljax as dj
from benchmarks import reference_numpy as ref
from dcaljax.model import trajectory as tr

N = 1500  # 0.6 s of the S1 task: rest, move to the first pick, grip, start of the first throw


@pytest.fixture(scope="module")
def setup():
    robot, sc = dj.T3KR(), dj.scenario("S1")
    full = dj.pick_and_throw(sc.a_max, robot, n_steps=tr.default_horizon())
    task = jax.tree_util.tree_map(lambda a: a[:N] if a.ndim and a.shape[0] == full.t.shape[0] else a, full)
    key = jax.random.key(0)
    noise = np.asarray(sc.noise_std * jax.random.normal(key, (N, 4), task.X.dtype))  # as simulate draws it
    return robot, sc, task, key, noise


@pytest.mark.slow
@pytest.mark.parametrize("law", ("dcal", "rdcal_ag"))
def test_same_rmse_as_numpy_reference(setup, law):
    robot, sc, task, key, noise = setup
    g = dj.paper_gains(law)
    out = dj.simulate(robot, law, g, sc, key, task, record=False)
    r = ref.simulate(robot, law, g, sc, task, noise)
    assert not bool(out.diverged) and not r["diverged"]
    assert float(dj.rmse_cartesian(out)) == pytest.approx(r["rmse_tc"], rel=1e-9)
    assert float(dj.rmse_joint(out)) == pytest.approx(r["rmse_j"], rel=1e-9)


@pytest.mark.slow
def test_reference_is_sensitive(setup):
    """The comparison means something: 1 % more Lambda_p, or other noise, moves the NumPy RMSE
    by far more than the 1e-9 tolerance."""
    robot, sc, task, key, noise = setup
    g = dj.paper_gains("dcal")
    base = ref.simulate(robot, "dcal", g, sc, task, noise)["rmse_tc"]
    stiffer = ref.simulate(robot, "dcal", {**g, "Lambda_p": 1.01 * g["Lambda_p"]}, sc, task, noise)["rmse_tc"]
    other = ref.simulate(robot, "dcal", g, sc, task, np.roll(noise, 1, axis=0))["rmse_tc"]
    assert abs(stiffer / base - 1) > 1e-6 and abs(other / base - 1) > 1e-6


def test_bad_controller(setup):
    robot, sc, task, _, noise = setup
    with pytest.raises(ValueError, match="pid"):
        ref.simulate(robot, "pid", dj.paper_gains("arise"), sc, task, noise)


# A harder scenario that reaches every branch of the plant and the sensor: viscous and Coulomb
# friction, a constant disturbance torque, torques clipped at a limit lowered to 8 N m motor side
# (160 N m joint side, just below this window's peaks: 13-18 clipped samples for the DCAL family)
# and a first-order filter on the velocity.
HARD = dict(
    viscous=[0.8, 1.2, 0.5, 1.0],
    coulomb=[2.0, 1.0, 3.0, 1.5],
    tau_dist=[4.0, -3.0, 2.0, -5.0],
    saturate=True,
    vel_tau=2e-3,
)


@pytest.mark.parametrize(
    "law, exact", [("dcal", False), ("rdcal_ag", False), ("arise", False), ("dcal_sliding", False), ("rdcal_ag", True)]
)
@pytest.mark.slow
def test_same_run_as_numpy_reference_with_friction_disturbance_saturation(setup, law, exact):
    """Every law (and the exact sign) against the NumPy loop on HARD: same RMSE_Tc, RMSE_J, peak
    commanded torque and saturated samples, adaptation gains K x 0.1 (with Table 2's, adaptive
    RISE diverges on this scenario, docs/RESULTS.md). rtol 1e-9 as above (measured
    5e-13 at most); the scenario terms matter: each one removed moves the RMSE by far more."""
    robot, _, task, key, noise = setup
    robot = robot.replace(tau_max=8.0)
    sc = dj.scenario("S1", **HARD)
    g = dict(dj.paper_gains(law), K=0.1 * dj.paper_gains(law)["K"])  # Table 2's K: RISE diverges on HARD
    out = dj.simulate(robot, law, g, sc, key, task, record=False, exact_sign=exact)
    r = ref.simulate(robot, law, g, sc, task, noise, exact_sign=exact)
    assert not bool(out.diverged) and not r["diverged"]
    assert 0 < r["sat_steps"] < r["n"]  # the clip is active
    assert float(dj.rmse_cartesian(out)) == pytest.approx(r["rmse_tc"], rel=1e-9)
    assert float(dj.rmse_joint(out)) == pytest.approx(r["rmse_j"], rel=1e-9)
    np.testing.assert_allclose(np.asarray(out.summary.tau_peak), r["tau_peak"], rtol=1e-9)
    assert float(out.summary.sat_steps) == r["sat_steps"]
    assert float(out.summary.n) == r["n"]
    if law == "rdcal_ag" and not exact:  # each scenario term changes the reference's answer
        for k in HARD:
            off = dict(HARD, **{k: 0.0 if k != "saturate" else False})
            r0 = ref.simulate(robot, law, g, dj.scenario("S1", **off), task, noise)
            assert abs(r0["rmse_tc"] / r["rmse_tc"] - 1) > 1e-6, k
