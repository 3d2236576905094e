"""Shared fixtures: the default T3KR and random poses / states in its workspace.

The session compiles through JAX's persistent compilation cache in .pytest_cache/jax (every
program, however quick its compile), and so do the programs the tests start: the settings
travel in the environment. A second run loads most programs instead of compiling them; the
cached executables are the same programs, so every number is the same. A cache directory the
caller set is kept; JAX_ENABLE_COMPILATION_CACHE=false turns it off. The tests run in float64
(x64 on here, and through JAX_ENABLE_X64 in the programs they start).
"""

import gc
import os

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(ROOT, ".pytest_cache", "jax"))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "-1")
# The tests check float64 numbers: x64 on here and in the programs the tests start (JAX reads
# the variable when it is imported); `import dcaljax` leaves JAX's configuration alone.
os.environ["JAX_ENABLE_X64"] = "1"

import jax  # noqa: E402  (after the cache settings: JAX reads them when it is imported)
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import dcaljax as dj  # noqa: E402

# The same values in this process, should JAX have been imported before this file (a plugin).
dj.use_x64()
jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
jax.config.update(
    "jax_persistent_cache_min_compile_time_secs", float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"])
)
jax.config.update(
    "jax_persistent_cache_min_entry_size_bytes", int(os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"])
)

# Workspace of the default robot: (x, y) in a disk, z and psi in intervals (m, rad).
WS_RADIUS, WS_Z, WS_PSI = 0.35, (-1.0, -0.65), 0.3
M_TP = 7.28  # platform mass without payload, m_n + 4 m_f / 2 (kg)


def sample_poses(n, seed=0, dtype=jnp.float64):
    """n poses X = [x, y, z, psi] uniform in the workspace (uniform over the disk in x, y)."""
    k = jax.random.split(jax.random.key(seed), 4)
    r = WS_RADIUS * jnp.sqrt(jax.random.uniform(k[0], (n,), dtype))
    th = 2 * jnp.pi * jax.random.uniform(k[1], (n,), dtype)
    z = jax.random.uniform(k[2], (n,), dtype, *WS_Z)
    psi = jax.random.uniform(k[3], (n,), dtype, -WS_PSI, WS_PSI)
    return jnp.stack([r * jnp.cos(th), r * jnp.sin(th), z, psi], -1)


def sample_states(robot, n, seed=0):
    """n joint states (q, qd, a) with q = IK(workspace pose), qd ~ N(0, 1) rad/s, a ~ N(0, 1)."""
    q = dj.inverse_kinematics(robot, sample_poses(n, seed))
    k1, k2 = jax.random.split(jax.random.key(seed + 1000))
    return q, jax.random.normal(k1, q.shape), jax.random.normal(k2, q.shape)


def short_task(n, a_max=4.2 * 9.81):
    """The first n samples of the P&T task, all inside the mask."""
    full = dj.pick_and_throw(a_max, n_steps=dj.model.trajectory.default_horizon())
    cut = jax.tree_util.tree_map(lambda a: a[:n] if a.ndim and a.shape[0] == full.t.shape[0] else a, full)
    return cut._replace(mask=jnp.ones(n))


def in_workspace(X, tol=1e-9):
    """Boolean per pose: inside the workspace (disk in x, y; intervals in z, psi)."""
    X = np.asarray(X)
    return (
        (np.hypot(X[..., 0], X[..., 1]) <= WS_RADIUS + tol)
        & (X[..., 2] >= WS_Z[0] - tol)
        & (X[..., 2] <= WS_Z[1] + tol)
        & (np.abs(X[..., 3]) <= WS_PSI + tol)
    )


@pytest.fixture(scope="session")
def robot():
    return dj.T3KR()


@pytest.fixture(scope="session")
def m_tp():
    return M_TP


@pytest.fixture(scope="session")
def fk_batch(robot):
    """jit(vmap(FK)) of the default robot, shared by the tests so it compiles once per batch size."""
    return jax.jit(jax.vmap(lambda q: dj.forward_kinematics(robot, q)))


@pytest.fixture(scope="session")
def random_poses():
    return sample_poses


@pytest.fixture(scope="session")
def random_states():
    return sample_states


@pytest.fixture(scope="session")
def workspace():
    return in_workspace


def pytest_runtest_teardown(item, nextitem):
    # Each compiled XLA:CPU program holds about three memory maps until it is freed, and Linux
    # allows a process 65,530 (vm.max_map_count): a test worker that had compiled some 20,000
    # programs died of a segmentation fault inside XLA (a failed mmap), in whatever compiled
    # next. The compiled programs are freed after each test file (tests/test_tune.py: 11,725 maps).
    if nextitem is None or nextitem.path != item.path:
        jax.clear_caches()
        gc.collect()


def pytest_configure(config):
    # Long tests (over about 3 s on 2 cores: a program run in a subprocess, a tuning or
    # calibration, a full-horizon rollout or its gradient, or the first user of a costly module
    # fixture); they stay in the default run, and `python -m pytest -m "not slow"` (the quick
    # tier of the edit-test loop) leaves them out.
    config.addinivalue_line("markers", "slow: a long test (over about 3 s); part of the default run")
