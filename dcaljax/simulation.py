"""The closed loop of paper Section 4: plant + noisy sensor + control law in one lax.scan.

Plant: eq. (1)/(9) integrated by RK4 at dt = 0.4 ms on the platform state (X, Xdot) under
zero-order-hold torque (the closed-form IK gives q, qd; no Newton iteration in the loop).
The true platform mass follows the payload schedule. Sensor: joint positions plus white
noise; the derivative of the error by backward difference (optionally low-pass filtered). The controller runs
every step with its own model (I_arm off by the scenario's error, m_hat(0) = 0).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import controllers as ctl
from .dynamics import _M_ip, cartesian_regressor, platform_acceleration
from .kinematics import chain_angles, chain_constants, chain_state, inverse_kinematics
from .robot import T3KR
from .scenarios import Scenario, validate
from .trajectory import Task, default_horizon, pick_and_throw

DIVERGENCE_RAD = 0.2  # a joint error above this (or a non-finite state) flags the run as diverged


class Summary(NamedTuple):
    """Metric accumulators over the task's mask (what tuning and Monte Carlo need).

    n samples; se_cart sum of ex^2+ey^2+ez^2 (m^2); se_joint sum of sum_i e_qi^2 (rad^2);
    tau_peak (4,) max |tau| joint side (N m); sat_steps samples with some |tau_i| >= limit;
    over2 sum of relu(|tau| - limit)^2 dt (N^2 m^2 s); tv total variation sum |tau_k - tau_k-1|
    (N m); release_state (8, 8) true [X, Xdot] at each release sample; diverged.
    """
    n: jax.Array
    se_cart: jax.Array
    se_joint: jax.Array
    tau_peak: jax.Array
    sat_steps: jax.Array
    over2: jax.Array
    tv: jax.Array
    release_state: jax.Array
    diverged: jax.Array


class Rollout(NamedTuple):
    """A simulated run. Trajectory fields (N, ...) are None when simulated with record=False.

    t (N,); q true joints, q_d desired (N, 4); X true pose, X_d desired, Xdot true velocity
    (N, 4); tau commanded joint torque (N, 4) N m; m_hat (N,) kg; Lambda_p, Lambda_v (N, 4);
    m_tp (N,) true platform mass; mask (N,); release_times (8,); target (3,); tau_limit ()
    joint-side limit; gear_ratio (); summary; diverged.
    """
    t: jax.Array | None
    q: jax.Array | None
    q_d: jax.Array | None
    X: jax.Array | None
    X_d: jax.Array | None
    Xdot: jax.Array | None
    tau: jax.Array | None
    m_hat: jax.Array | None
    Lambda_p: jax.Array | None
    Lambda_v: jax.Array | None
    m_tp: jax.Array | None
    mask: jax.Array | None
    release_times: jax.Array
    target: jax.Array
    tau_limit: jax.Array
    gear_ratio: jax.Array
    summary: Summary
    diverged: jax.Array


def _rk4(f, X, Xd, dt, a1=None):
    """RK4 on (X, Xdot) with Xddot = f(X, Xdot); a1 = f(X, Xd) when already known."""
    a1 = f(X, Xd) if a1 is None else a1
    a2 = f(X + dt / 2 * Xd, Xd + dt / 2 * a1)
    a3 = f(X + dt / 2 * (Xd + dt / 2 * a1), Xd + dt / 2 * a2)
    a4 = f(X + dt * (Xd + dt / 2 * a2), Xd + dt * a3)
    X_new = X + dt * Xd + dt**2 / 6 * (a1 + a2 + a3)
    return X_new, Xd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


CHUNK = 16  # time steps per inner loop, see `_chunked_scan`


def _chunked_scan(body, carry, xs, n, unroll=1, chunk=CHUNK):
    """lax.scan(body, carry, xs) over n steps as an outer scan over chunks of `chunk` steps.

    Same results as one scan. Speed: XLA's CPU runtime runs a loop body's operations one after
    the other in the calling thread only when each buffer they touch is small (<= 512 bytes);
    a body that slices the whole (n, 4) input arrays is scheduled as a task graph instead, which
    costs more than the arithmetic. The inner loop sees (chunk, ...) slices only.
    """
    m = n // chunk * chunk
    tm = jax.tree_util.tree_map
    inner = lambda c, x: jax.lax.scan(body, c, x, unroll=unroll)
    carry, ys = jax.lax.scan(inner, carry, tm(lambda a: a[:m].reshape(m // chunk, chunk, *a.shape[1:]), xs))
    ys = tm(lambda a: a.reshape(m, *a.shape[2:]), ys)
    if m < n:
        carry, ys_tail = jax.lax.scan(body, carry, tm(lambda a: a[m:], xs), unroll=unroll)
        ys = tm(lambda a, b: jnp.concatenate([a, b]), ys, ys_tail)
    return carry, ys


def _cast(tree, dtype):
    return jax.tree_util.tree_map(lambda v: jnp.asarray(v, dtype) if jnp.issubdtype(jnp.asarray(v).dtype, jnp.floating)
                                  or isinstance(v, float) else v, tree)


def simulate(robot: T3KR, controller: str, gains: dict, scenario: Scenario, key, task: Task | None = None, *,
             exact_sign: bool = False, record: bool = True, dtype=None, checkpoint: bool = False,
             unroll: int = 1) -> Rollout:
    """Closed-loop P&T run of law `controller` with `gains` under `scenario`.

    key: PRNG key of the sensor noise. task: the reference (default: the P&T task at
    scenario.a_max on the default horizon). exact_sign: sgn instead of its smooth
    surrogate. record: keep the trajectories (False: only the Summary, for tuning and
    Monte Carlo). dtype: cast robot, gains, scenario (e.g. jnp.float32). checkpoint: wrap the
    scan body in jax.checkpoint, so reverse-mode gradients store only the carry per step.
    unroll: time steps per iteration of the compiled loop (lax.scan's unroll; same results).
    Jittable (controller, exact_sign, record, checkpoint, unroll static) and vmappable over gains, scenarios,
    keys and tasks. Bad names or gains raise ValueError (concrete values).
    """
    ctl.check_name(controller)
    ctl.validate_gains(controller, gains)
    validate(scenario)
    if dtype is not None:
        robot, gains, scenario = robot.astype(dtype), _cast(gains, dtype), _cast(scenario, dtype)
    if task is None:
        task = pick_and_throw(scenario.a_max, robot, n_steps=default_horizon())
    if not (isinstance(unroll, int) and unroll >= 1):
        raise ValueError(f"unroll must be a positive int, got {unroll!r}")
    return _simulate(robot, controller, gains, scenario, key, task, exact_sign, record, checkpoint, unroll)


@partial(jax.jit, static_argnums=(1, 6, 7, 8, 9))
def _simulate(robot, controller, gains, sc: Scenario, key, task: Task, exact_sign, record, checkpoint=False,
              unroll=1):
    law = ctl.get(controller, exact_sign)
    dtype = task.X.dtype
    dt = task.dt
    n = task.t.shape[0]
    one = jnp.ones(4, dtype)
    model = ctl.Model((1 + sc.I_arm_error) * robot.I_arm * one, robot.g * robot.m_req * one, sc.m_hat0)
    W = jax.vmap(lambda x, xdd: cartesian_regressor(robot, x, xdd))(task.X, task.Xdd)
    # The torque is held over [t_k, t_k + dt]: its model terms use the reference averaged over
    # the hold (trapezoid), which removes the half-sample lag of a zero-order hold.
    mid = lambda a: 0.5 * (a + jnp.concatenate([a[1:], a[-1:]]))
    ff = model.I_arm * task.qdd + model.g_m_req * jnp.cos(task.q)
    refs = ctl.Ref(task.q, task.qd, task.qdd, mid(W), mid(ff))
    noise = sc.noise_std * jax.random.normal(key, (n, 4), dtype)
    m_tp = robot.m_ip0 + jnp.where(task.obj >= 0, sc.payloads[jnp.maximum(task.obj, 0)], 0.0)
    lim = jnp.asarray(robot.tau_limit, dtype)
    alpha = sc.vel_tau / (sc.vel_tau + dt)
    rel_idx = task.release_index
    # Plant constants, hoisted out of the time loop.
    ch = chain_constants(robot, dtype)
    I_true, g_m_req = robot.I_arm * one, robot.g * robot.m_req * one
    grav = jnp.zeros(4, dtype).at[2].set(robot.g)

    X0, Xd0 = task.X[0], task.Xd[0]
    e0 = task.q[0] - (inverse_kinematics(robot, X0) + noise[0])
    ref0 = jax.tree_util.tree_map(lambda a: a[0], refs)
    z = jnp.zeros((), dtype)
    summ0 = Summary(z, z, z, jnp.zeros(4, dtype), z, z, z, jnp.zeros((8, 8), dtype), jnp.zeros((), bool))
    carry0 = (X0, Xd0, law.init(gains, model, ref0), e0, jnp.zeros(4, dtype), jnp.zeros(4, dtype), summ0)

    def body(carry, xs):
        X, Xd, cstate, e_prev, de_f, tau_prev, s = carry
        ref, Xref, nk, mk, maskk, k = xs
        log = law.log(gains, cstate) if record else None  # state used at this step
        cs = chain_state(ch, X)
        q = chain_angles(cs)
        qm = q + nk
        # de/dt by backward difference of the error signal e = q_d - q_m (optionally low-pass
        # filtered), as a digital PD differentiates it; meas.qd = qd_d - de/dt.
        de = alpha * de_f + (1 - alpha) * ((ref.q - qm) - e_prev) / dt
        tau, cstate = law.step(gains, cstate, ctl.Meas(qm, ref.qd - de), ref, model, dt)
        tau_app = jnp.where(sc.saturate > 0, jnp.clip(tau, -lim, lim), tau)
        M_ip = _M_ip(robot, mk, dtype)
        acc = lambda c, v, u: platform_acceleration(ch, c, v, u, I_true, g_m_req, M_ip, grav, sc.viscous, sc.coulomb)
        u = tau_app - sc.tau_dist
        Xn, Xdn = _rk4(lambda x, v: acc(chain_state(ch, x), v, u), X, Xd, dt, acc(cs, Xd, u))

        ex = X[:3] - Xref[:3]
        eq = q - ref.q
        over = jnp.maximum(jnp.abs(tau) - lim, 0.0)
        hit = (k == rel_idx)[:, None]
        s = Summary(s.n + maskk, s.se_cart + maskk * jnp.sum(ex * ex), s.se_joint + maskk * jnp.sum(eq * eq),
                    jnp.maximum(s.tau_peak, maskk * jnp.abs(tau)),
                    s.sat_steps + maskk * jnp.any(jnp.abs(tau) >= lim),
                    s.over2 + maskk * dt * jnp.sum(over * over),
                    s.tv + maskk * jnp.where(k > 0, jnp.sum(jnp.abs(tau - tau_prev)), 0.0),
                    jnp.where(hit, jnp.concatenate([X, Xd])[None], s.release_state),
                    s.diverged | ~jnp.all(jnp.isfinite(X)) | (jnp.max(jnp.abs(eq)) > DIVERGENCE_RAD))
        out = (q, X, Xd, tau, log) if record else None
        return (Xn, Xdn, cstate, ref.q - qm, de, tau, s), out

    xs = (refs, task.X, noise, m_tp, task.mask, jnp.arange(n))
    (_, _, _, _, _, _, summ), ys = _chunked_scan(jax.checkpoint(body) if checkpoint else body, carry0, xs, n,
                                                 unroll)
    traj = [None] * 12
    if record:
        q, X, Xd, tau, lg = ys
        traj = [task.t, q, task.q, X, task.X, Xd, tau, lg["m_hat"], lg["Lambda_p"], lg["Lambda_v"], m_tp, task.mask]
    return Rollout(*traj, task.release_times, task.target, lim, jnp.asarray(robot.gear_ratio, dtype), summ,
                   summ.diverged)
