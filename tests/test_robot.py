"""API contract: every public function under jit, vmap and grad in float64 and float32,
gradients against finite differences, bad input, and the robot as a pytree."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj

H = 1e-6
# name -> (function, its array arguments after `robot`)
CASES = {
    "inverse_kinematics": (dj.inverse_kinematics, ("X",)),
    "forward_kinematics": (dj.forward_kinematics, ("q",)),
    "jacobian": (dj.jacobian, ("q",)),
    "forward_dynamics": (dj.forward_dynamics, ("q", "qd", "tau", "m")),
    "inverse_dynamics": (dj.inverse_dynamics, ("q", "qd", "qdd", "m")),
    "total_energy": (dj.total_energy, ("q", "qd", "m")),
}


@pytest.fixture(scope="module")
def inputs(robot, random_poses):
    """Base inputs (f64) and a random direction v for the directional finite difference."""
    X = random_poses(1, seed=20)[0]
    k = jax.random.split(jax.random.key(21), 8)
    base = dict(
        X=X,
        q=dj.inverse_kinematics(robot, X),
        qd=jax.random.normal(k[0], (4,)),
        qdd=5 * jax.random.normal(k[1], (4,)),
        tau=20 * jax.random.normal(k[2], (4,)),
        m=jnp.float64(7.28),
    )
    v = {n: jax.random.normal(k[3 + i], jnp.shape(a)) for i, (n, a) in enumerate(base.items())}
    v["X"] = v["X"] * 0.1  # stay well inside the workspace
    return base, v


def _transformed(fn, robot, nargs, w):
    """jit(vmap(x -> (f(x), grad_x sum(w * f(x))))) over all array arguments."""

    def one(*args):
        def f(*a):
            y = fn(robot, *a)
            return jnp.sum(w * y), y

        (_, val), g = jax.value_and_grad(f, argnums=tuple(range(nargs)), has_aux=True)(*args)
        return val, g

    return jax.jit(jax.vmap(one))


@pytest.mark.slow
@pytest.mark.parametrize("name", list(CASES))
def test_jit_vmap_grad_f64_f32(name, robot, inputs):
    """Under jit(vmap(grad)): rows equal across the batch, the gradient matches a central finite
    difference (f64), and the float32 robot with float32 inputs gives float32 outputs close to f64."""
    fn, argn = CASES[name]
    base, v = inputs
    a, d = [base[n] for n in argn], [v[n] for n in argn]
    batch = [jnp.stack([x, x + H * dx, x - H * dx, x]) for x, dx in zip(a, d)]  # rows 0 and 3 equal
    out_shape = jax.eval_shape(lambda *a: fn(robot, *a), *a).shape
    w = jax.random.normal(jax.random.key(22), out_shape)
    val, grads = _transformed(fn, robot, len(a), w)(*batch)
    assert val.dtype == jnp.float64 and np.all(np.isfinite(val))
    np.testing.assert_array_equal(val[0], val[3])
    s = np.sum(np.asarray(w) * np.asarray(val).reshape(4, *out_shape), axis=tuple(range(1, 1 + len(out_shape))))
    fd = (s[1] - s[2]) / (2 * H)
    dd = sum(float(jnp.vdot(g[0], dx)) for g, dx in zip(grads, d))
    assert dd == pytest.approx(fd, rel=1e-6, abs=1e-9 * np.max(np.abs(s)))
    # float32: the same program with a float32 robot and inputs
    rb32 = robot.astype(jnp.float32)
    val32, grads32 = _transformed(fn, rb32, len(a), w.astype(jnp.float32))(*[x.astype(jnp.float32) for x in batch])
    assert val32.dtype == jnp.float32 and all(g.dtype == jnp.float32 for g in grads32)
    scale = np.max(np.abs(val))
    np.testing.assert_allclose(val32, val, rtol=0, atol=1e-5 * scale)
    for g32, g in zip(grads32, grads):
        np.testing.assert_allclose(g32[0], g[0], rtol=0, atol=1e-3 * max(np.max(np.abs(g[0])), 1e-12))


def test_derived_parameters_of_eq_8_by_hand(robot):
    """Eq. (7)-(8) from Table 1 by hand: m_req = m_r L_rG + L m_f/2 = 3.28 * 0.2 + 0.4 * 0.4
    = 0.816 kg m; I_arm = I_act + I_r + (m_f/2) L^2 = 0.000969 + 0.173723 + 0.4 * 0.16 = 0.238692
    kg m^2; m_ip0 = m_n + 4 m_f/2 = 5.68 + 1.6 = 7.28 kg. The literals are Table 1's arithmetic,
    rel 1e-12 (round-off only): a wrong factor (m_f instead of m_f/2, L_rG = L) is >= 7 %."""
    assert float(robot.m_req) == pytest.approx(0.816, rel=1e-12)
    assert float(robot.I_arm) == pytest.approx(0.238692, rel=1e-12)
    assert float(robot.m_ip0) == pytest.approx(7.28, rel=1e-12)
    assert float(robot.tau_limit) == pytest.approx(20 * 28.9, rel=1e-12)  # joint side = N tau_max
    # and they follow the fields (not constants): doubling m_f adds 0.16 kg m, 0.064 kg m^2, 1.6 kg
    rb = robot.replace(m_f=1.6)
    assert (float(rb.m_req), float(rb.I_arm), float(rb.m_ip0)) == pytest.approx((0.976, 0.302692, 8.88), rel=1e-12)
