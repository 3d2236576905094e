"""Silent wrong numbers: a value `simulate` refuses outside jit flags the run under jit (diverged,
NaN metrics) instead of giving a plausible RMSE; shapes are refused either way; sampling ranges
must be finite and inside what the task can do."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from conftest import short_task
from dcaljax.studies.sampling import A_MAX_G_MAX, check_ranges


@pytest.fixture(scope="module")
def task():
    return short_task(200)


@pytest.fixture(scope="module")
def jitted(task):
    """RMSE_Tc and the flag of a jitted DCAL run on S1-hw-like fields, gains and scenario traced."""
    robot = dj.T3KR()

    @jax.jit
    def f(gains, sc):
        out = dj.simulate(robot, "dcal", gains, sc, jax.random.key(0), task, record=False)
        return dj.rmse_cartesian(out), out.diverged

    return f


def hw():
    return dj.scenario("S1", delay_steps=1, torque_bw_hz=1000.0, encoder_counts=2.0**17)


@pytest.mark.parametrize(
    "change",
    [
        dict(payloads=jnp.full(8, -0.1)),
        dict(I_arm_error=jnp.asarray(-1.5)),
        dict(delay_steps=jnp.asarray(-1)),
        dict(noise_std=jnp.asarray(-1e-5)),
        dict(a_max=jnp.asarray(jnp.nan)),
    ],
)
@pytest.mark.slow
def test_traced_bad_scenario_flags_the_run(jitted, change):
    g = dj.paper_gains("dcal")
    rc, div = jitted(g, hw())
    assert np.isfinite(float(rc)) and not bool(div)  # the same graph on good values computes
    sc = hw()._replace(**change)
    with pytest.raises(ValueError):
        dj.simulate(dj.T3KR(), "dcal", g, sc, jax.random.key(0), short_task(10))  # refused outside jit
    rc, div = jitted(g, sc)
    assert bool(div) and np.isnan(float(rc))


@pytest.mark.slow
@pytest.mark.parametrize("gain, value", [("K", -200.0), ("Lambda_p", -1.0), ("lam", np.nan)])
def test_traced_bad_gain_flags_the_run(jitted, gain, value):
    g = {k: jnp.asarray(v) for k, v in dj.paper_gains("dcal").items()}
    rc, div = jitted({**g, gain: jnp.asarray(value)}, hw())
    assert bool(div) and np.isnan(float(rc))


@pytest.mark.parametrize("field, shape", [("payloads", (3,)), ("viscous", (8,)), ("tau_dist", (4, 2))])
def test_wrong_shapes_are_refused(task, field, shape):
    sc = dj.scenario("S1")._replace(**{field: jnp.zeros(shape)})
    with pytest.raises(ValueError, match=field):
        dj.simulate(dj.T3KR(), "dcal", dj.paper_gains("dcal"), sc, jax.random.key(0), task)
    with pytest.raises(ValueError, match=field):  # under jit too: shapes are static
        jax.jit(
            lambda s: (
                dj.simulate(
                    dj.T3KR(), "dcal", dj.paper_gains("dcal"), s, jax.random.key(0), task, record=False
                ).diverged
            )
        )(sc)


@pytest.mark.parametrize("dtype", [jnp.int32, jnp.float16, "bogus"])
def test_a_dtype_that_is_not_float32_or_64_is_named(task, dtype):
    """Issue 31: int32 reached the kinematics and the error was "the first waypoint is outside
    the workspace"; the dtype the user gave is named instead."""
    with pytest.raises(ValueError, match="^dtype .*(int32|float16|bogus).*float32 or (jnp.)?float64"):
        dj.simulate(dj.T3KR(), "dcal", dj.paper_gains("dcal"), dj.scenario("S1"), jax.random.key(0), task, dtype=dtype)
    with pytest.raises(ValueError, match="^dtype "):
        dj.scenario("S1", dtype=dtype)
    with pytest.raises(ValueError, match="^dtype "):
        dj.sample_scenarios(jax.random.key(0), 2, dtype=dtype)


@pytest.mark.parametrize("r", [(4.2, 1e308), (4.2, A_MAX_G_MAX * 1.01), (4.2, np.inf)])
def test_sampling_ranges_stay_inside_the_task(r):
    with pytest.raises(ValueError, match="a_max_g"):
        dj.sample_scenarios(jax.random.key(0), 4, a_max_g=r)
    assert check_ranges(a_max_g=(4.2, A_MAX_G_MAX))["a_max_g"] == (4.2, A_MAX_G_MAX)
