"""The reference of the closed loop: the desired motion at each control step, streamed from a
sampled `Task` (arrays over the horizon) or planned inside the loop from a `TaskPlan` (no
per-run arrays: Monte Carlo).

The torque is held over [t_k, t_k + dt]: the model terms of the reference (W_u and the
feedforward) are averaged over the hold (trapezoid), which removes the half-sample lag of a
zero-order hold.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

from .dynamics import cartesian_regressor
from .linalg import small_solve
from .kinematics import chain_angles, chain_constants, chain_jacobian, chain_rates, chain_state
from .trajectory import Task, TaskPlan, carried_object, plan_at


class Ref(NamedTuple):
    """Desired joint motion at one step and the terms that depend on it alone.

    q, qd, qdd (4,); W = W_u(q_d, qd_d, qdd_d) (4,), eq. (11); ff = I_arm qdd_d + g M_r cos q_d.
    """

    q: jax.Array
    qd: jax.Array
    qdd: jax.Array
    W: jax.Array
    ff: jax.Array


class Step(NamedTuple):
    """The reference at step k as the loop uses it: ref (joint motion, W_u, feedforward), X the
    desired pose, noise (4,) the sensor noise, m_tp the true platform mass, mask, held (an
    object is gripped: the gain schedule's phase; None where unused)."""

    ref: Ref
    X: jax.Array
    noise: jax.Array
    m_tp: jax.Array
    mask: jax.Array
    k: jax.Array
    held: jax.Array | None


class Reference(NamedTuple):
    """A reference source: first (the Step at k = 0), Xd0 the initial velocity, cur0 the carry
    of a planned reference (() when streamed), xs the scan inputs, at(cur, x) -> (Step, cur),
    release_index (8,) the task's release samples."""

    first: Step
    Xd0: jax.Array
    cur0: tuple
    xs: tuple
    at: Callable
    release_index: jax.Array


def _planned(task: TaskPlan, mass, ff_of, noise, grav, dtype) -> Reference:
    n, dt = task.n_steps, task.dt
    ch_ref = chain_constants(task.robot, dtype)

    def sample(k):
        """Step k of the plan: (q, qd, qdd, W, ff) of the reference, X_d, platform mass, mask, held."""
        t = k.astype(dtype) * dt
        X, Xd, Xdd, carried = plan_at(task, t)
        cs = chain_state(ch_ref, X)  # shared by the IK derivatives and W_u = J^T (Xdd + G) = K^-T (Xdd + G)
        K = chain_jacobian(ch_ref, cs)
        qd, kdx = chain_rates(ch_ref, cs, Xd)
        q, qdd = chain_angles(cs), kdx + jnp.einsum("ij,j->i", K, Xdd)
        W = small_solve(K.T, (Xdd + grav).at[3].set(0.0))
        return (
            (q, qd, qdd, W, ff_of(q, qdd)),
            X,
            mass(carried_object(carried)),
            (t < task.duration).astype(dtype),
            jnp.any(carried),
        )

    def at(cur, x):
        nk, k = x
        nxt = sample(jnp.minimum(k + 1, n - 1))
        (q, qd, qdd, W, ff), Xref, mk, maskk, held = cur
        ref = Ref(q, qd, qdd, 0.5 * (W + nxt[0][3]), 0.5 * (ff + nxt[0][4]))
        return Step(ref, Xref, nk, mk, maskk, k, held), nxt

    k0 = jnp.zeros((), jnp.int32)
    cur0 = sample(k0)
    first, _ = at(cur0, (noise[0], k0))
    return Reference(
        first, plan_at(task, jnp.zeros((), dtype))[1], cur0, (noise, jnp.arange(n)), at, task.release_index
    )


def _streamed(task: Task, robot, mass, ff_of, noise, schedule) -> Reference:
    W = jax.vmap(lambda x, xdd: cartesian_regressor(robot, x, xdd))(task.X, task.Xdd)
    mid = lambda a: 0.5 * (a + jnp.concatenate([a[1:], a[-1:]]))  # the hold average
    refs = Ref(task.q, task.qd, task.qdd, mid(W), mid(ff_of(task.q, task.qdd)))
    n = task.t.shape[0]
    xs = (refs, task.X, noise, mass(task.obj), task.mask, jnp.arange(n)) + ((task.obj >= 0,) if schedule else ())

    at = streamed_at(schedule)
    first = at((), jax.tree_util.tree_map(lambda a: a[0], xs))[0]
    return Reference(first, task.Xd[0], (), xs, at, task.release_index)


def streamed_at(schedule: bool):
    """The `at` of a streamed reference: each step's inputs x (one element of a streamed `xs`: the
    joint motion, X_d, noise, m_tp, mask, k and, with a schedule, the phase) are its Step."""
    return lambda cur, x: (Step(*x[:6], x[6] if schedule else None), cur)


def reference(task, robot, model, payloads, noise, grav, schedule: bool) -> Reference:
    """The reference source of `task` (a Task or a TaskPlan) for the controller's model; the true
    platform mass is m_ip0 plus the carried object's payload."""
    dtype = task.dt.dtype
    mass = lambda obj: robot.m_ip0 + jnp.where(obj >= 0, payloads[jnp.maximum(obj, 0)], 0.0)
    ff_of = lambda q, qdd: model.I_arm * qdd + model.g_m_req * jnp.cos(q)
    if isinstance(task, TaskPlan):
        return _planned(task, mass, ff_of, noise, grav, dtype)
    return _streamed(task, robot, mass, ff_of, noise, schedule)
