"""The gradient the tuner follows, on the horizon it uses: d RMSE_Tc / d log-gains of one full
S1 rollout (11,586 steps) by forward-mode autodiff, against central finite differences.

At Table 2's gains the S1 loss ripples at small scales (docs/RESULTS.md: the exact derivative
is reached by differences only at h <= 1e-6); with the adaptation gain K x 0.1 the loss is
smooth, so differences at h = 1e-3 are accurate and the comparison is tight.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.model import trajectory as tr

LAW = "rdcal_ag"


@pytest.mark.slow
def test_full_horizon_gradient_matches_finite_differences(robot):
    base = dict(dj.paper_gains(LAW), K=0.1 * dj.paper_gains(LAW)["K"])
    names = tuple(base)
    g0 = jnp.array([base[k] for k in names])
    sc = dj.scenario("S1")
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=tr.default_horizon())
    assert task.t.shape[0] > 11_000 and float(task.mask.sum()) > 11_000  # the full task

    def rmse(u):  # u = log(g / g0)
        gains = dict(zip(names, g0 * jnp.exp(u)))
        return dj.rmse_cartesian(dj.simulate(robot, LAW, gains, sc, jax.random.key(0), task, record=False))

    n = len(names)
    grad = np.asarray(jax.jit(jax.jacfwd(rmse))(jnp.zeros(n)))
    # Central differences at h and 2h, Richardson-extrapolated (error O(h^4)), one vmapped batch.
    h = 1e-3
    E = np.eye(n)
    U = np.concatenate([E * h, -E * h, E * 2 * h, -E * 2 * h])
    L = np.asarray(jax.jit(jax.vmap(rmse))(jnp.asarray(U))).reshape(4, n)
    c1, c2 = (L[0] - L[1]) / (2 * h), (L[2] - L[3]) / (4 * h)
    fd = (4 * c1 - c2) / 3
    assert np.all(np.isfinite(fd)) and np.max(np.abs(fd)) > 1e-3  # a gradient that is not flat
    # The two difference steps agree (measured 1.1e-5 of the gradient's size, held to 1e-4): the
    # loss is smooth at this scale. AD must agree with the extrapolated differences to 1e-5 of
    # that size (measured 4e-7); the smallest component (Lambda_v_bar) is 2 % of it, so a wrong
    # derivative along any one gain (a lost chain-rule factor, a stop_gradient) fails.
    scale = np.max(np.abs(fd))
    np.testing.assert_allclose(c1, c2, rtol=0, atol=1e-4 * scale)
    np.testing.assert_allclose(grad, fd, rtol=0, atol=1e-5 * scale)
