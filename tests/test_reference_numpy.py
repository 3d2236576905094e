"""dj.simulate against the NumPy closed loop of benchmarks/reference_numpy.py (independent
kinematics, np.linalg.solve, a Python loop over time): same noise samples, same RMSE."""
import jax
import numpy as np
import pytest

import dcaljax as dj
from benchmarks import reference_numpy as ref
from dcaljax import trajectory as tr

N = 1500  # 0.6 s of the S1 task: rest, move to the first pick, grip, start of the first throw


@pytest.fixture(scope="module")
def setup():
    robot, sc = dj.T3KR(), dj.scenario("S1")
    full = dj.pick_and_throw(sc.a_max, robot, n_steps=tr.default_horizon())
    task = jax.tree_util.tree_map(lambda a: a[:N] if a.ndim and a.shape[0] == full.t.shape[0] else a, full)
    key = jax.random.key(0)
    noise = np.asarray(sc.noise_std * jax.random.normal(key, (N, 4), task.X.dtype))  # as simulate draws it
    return robot, sc, task, key, noise


@pytest.mark.parametrize("law", ("dcal", "rdcal_ag"))
def test_same_rmse_as_numpy_reference(setup, law):
    robot, sc, task, key, noise = setup
    g = dj.paper_gains(law)
    out = dj.simulate(robot, law, g, sc, key, task, record=False)
    r = ref.simulate(robot, law, g, sc, task, noise)
    assert not bool(out.diverged) and not r["diverged"]
    assert float(dj.rmse_cartesian(out)) == pytest.approx(r["rmse_tc"], rel=1e-9)
    assert float(dj.rmse_joint(out)) == pytest.approx(r["rmse_j"], rel=1e-9)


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
    with pytest.raises(ValueError, match="arise"):
        ref.simulate(robot, "arise", dj.paper_gains("arise"), sc, task, noise)
