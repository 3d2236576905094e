"""The closed loop of paper Section 4: plant + noisy sensor + control law in one lax.scan.

Plant: eq. (1)/(9) integrated by RK4 at dt = 0.4 ms on the platform state (X, Xdot) under
zero-order-hold torque (the closed-form IK gives q, qd; no Newton iteration in the loop).
The true platform mass follows the payload schedule. Sensor: joint positions plus white
noise; the derivative of the error by backward difference (optionally low-pass filtered). The controller runs
every step with its own model (I_arm off by the scenario's error, m_hat(0) = 0).

Hardware effects (Scenario fields that are not None; docs/MODEL.md, *Hardware plant*): a
buffer of the last DELAY_MAX torques (computation delay), the current loop's first-order lag
solved exactly over the hold, two-mass joints with the encoder on the rotor, quantised
encoder counts. Each absent field leaves the rigid, ideal graph untouched.
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from . import controllers as ctl
from .dynamics import _M_ip, cartesian_regressor, platform_acceleration, small_solve, two_mass_acceleration
from .kinematics import (chain_angles, chain_constants, chain_jacobian, chain_rates, chain_state,
                         inverse_kinematics)
from .robot import T3KR
from .scenarios import DELAY_MAX, Scenario, validate
from .trajectory import DT, Task, TaskPlan, carried_object, default_horizon, pick_and_throw, plan_at, sample_plan

DIVERGENCE_RAD = 0.2  # a joint error above this (or a non-finite state) flags the run as diverged
OMEGA_H = 0.5    # RK4 substeps are chosen so that omega_max h <= OMEGA_H at the two-mass joint mode
OMEGA_H_MAX = 1.0  # a run with omega_max h above this (traced stiffness, too few substeps) is flagged diverged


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
    joint-side limit; gear_ratio (); summary; diverged; tau_applied (N, 4) the torque reaching
    the joints at t_k (after saturation, delay and the current loop; None with record=False or
    without delay, current loop and elastic joints).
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
    tau_applied: jax.Array | None = None


def _rk4(f, X, Xd, dt, a1=None):
    """RK4 on (X, Xdot) with Xddot = f(X, Xdot); a1 = f(X, Xd) when already known."""
    a1 = f(X, Xd) if a1 is None else a1
    a2 = f(X + dt / 2 * Xd, Xd + dt / 2 * a1)
    a3 = f(X + dt / 2 * (Xd + dt / 2 * a1), Xd + dt / 2 * a2)
    a4 = f(X + dt * (Xd + dt / 2 * a2), Xd + dt * a3)
    X_new = X + dt * Xd + dt**2 / 6 * (a1 + a2 + a3)
    return X_new, Xd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def _rk4_t(f, s0, h, X, Xd):
    """RK4 step of length h from time s0 on (X, Xdot) with Xddot = f(s, X, Xdot) (input varying in time)."""
    a1 = f(s0, X, Xd)
    a2 = f(s0 + h / 2, X + h / 2 * Xd, Xd + h / 2 * a1)
    a3 = f(s0 + h / 2, X + h / 2 * (Xd + h / 2 * a1), Xd + h / 2 * a2)
    a4 = f(s0 + h, X + h * (Xd + h / 2 * a2), Xd + h * a3)
    return X + h * Xd + h**2 / 6 * (a1 + a2 + a3), Xd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def substeps_for(robot: T3KR, scenario: Scenario, dt=None) -> int:
    """RK4 substeps per control period that resolve the two-mass joint mode: the smallest n with
    omega_max dt / n <= OMEGA_H, omega_max = sqrt(k (1/J_m + 1/I_l)) an upper bound of the
    mode's angular frequency (I_l, the rear arm alone, bounds the link side's inertia from
    below). 1 for a rigid plant; 1 when the stiffness is traced (then `simulate` flags runs that
    need more as diverged). dt defaults to the paper's 0.4 ms."""
    k = scenario.joint_stiffness
    if k is None or isinstance(k, jax.core.Tracer) or isinstance(robot.I_act, jax.core.Tracer):
        return 1
    dt = DT if dt is None or isinstance(dt, jax.core.Tracer) else float(np.max(np.asarray(dt)))
    k = np.asarray(k, float)
    k = np.max(np.where(np.isfinite(k), k, 0.0))
    J_m, I_l = _motor_link(robot, scenario, np)
    w = np.sqrt(k * np.max(1 / np.asarray(J_m) + 1 / np.asarray(I_l)))
    return max(1, int(np.ceil(w * dt / OMEGA_H)))


def _motor_link(robot, sc, xp):
    """(J_m, I_l): rotor inertia and link-side inertia, joint side (scalars or batch). J_m is
    Table 1's I_act, or N^2 I_act where sc.I_act_motor_side = 1; I_l = I_arm - I_act."""
    flag = 0.0 if sc.I_act_motor_side is None else sc.I_act_motor_side
    J_m = xp.where(xp.asarray(flag) > 0, robot.gear_ratio**2 * robot.I_act, robot.I_act)
    return J_m, robot.I_arm - robot.I_act


def _hold_torque(robot, X, m_tp, dtype):
    """Joint torque that holds the platform at rest at X with mass m_tp: g M_r cos q + J^T M_ip G."""
    q = inverse_kinematics(robot, X)
    return m_tp * cartesian_regressor(robot, X, jnp.zeros(4, dtype)) + robot.g * robot.m_req * jnp.cos(q)


CHUNK = 16  # time steps per inner loop, see `_chunked_scan`
SCHEDULES = {"carry": 2}  # gain schedules of `simulate`: name -> number of phases


def schedule_phases(schedule: str | None) -> int:
    """Phases of gain schedule `schedule` (1 for None: constant gains); ValueError for an unknown one."""
    if schedule is not None and not (isinstance(schedule, str) and schedule in SCHEDULES):
        raise ValueError(f"unknown gain schedule {schedule!r}; choose None or one of {', '.join(SCHEDULES)}")
    return SCHEDULES.get(schedule, 1)


def _chunked_scan(body, carry, xs, n, unroll=1, chunk=CHUNK, wrap=None):
    """lax.scan(body, carry, xs) over n steps as an outer scan over chunks of `chunk` steps.

    Same results as one scan. Speed: XLA's CPU runtime runs a loop body's operations one after
    the other in the calling thread only when each buffer they touch is small (<= 512 bytes);
    a body that slices the whole (n, 4) input arrays is scheduled as a task graph instead, which
    costs more than the arithmetic. The inner loop sees (chunk, ...) slices only. wrap: applied
    to the inner loop (e.g. jax.checkpoint per chunk; benchmarks/chunk_sweep.py).
    """
    m = n // chunk * chunk
    tm = jax.tree_util.tree_map
    inner = lambda c, x: jax.lax.scan(body, c, x, unroll=unroll)
    inner = wrap(inner) if wrap is not None else inner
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
             unroll: int = 1, substeps: int | None = None, schedule: str | None = None) -> Rollout:
    """Closed-loop P&T run of law `controller` with `gains` under `scenario`.

    key: PRNG key of the sensor noise. task: the reference (default: the P&T task at
    scenario.a_max on the default horizon), a `Task` or a `TaskPlan` (`task_plan`): with
    record=False a plan is evaluated inside the time loop, so a batch of runs on their own
    tasks stores no per-run reference arrays (Monte Carlo; same results to round-off).
    exact_sign: sgn instead of its smooth surrogate. record: keep the trajectories (False: only the Summary, for tuning and
    Monte Carlo). dtype: cast robot, gains, scenario (e.g. jnp.float32). checkpoint: wrap the
    scan body in jax.checkpoint, so reverse-mode gradients store only the carry per step.
    unroll: time steps per iteration of the compiled loop (lax.scan's unroll; same results).
    substeps: RK4 steps of the plant per control period (default `substeps_for`: enough for the
    two-mass joint mode; 1 for a rigid plant).
    schedule: None, or "carry": gains scheduled over the task's phases, each gain with a leading
    axis of SCHEDULES["carry"] = 2 phases: [0] while no object is held, [1] from an object's
    grip (its pick dwell) to its release (the trajectory generator knows the phase).
    Jittable (controller, exact_sign, record, checkpoint, unroll, substeps static) and vmappable
    over gains, scenarios (which hardware fields are None is part of the structure: stack with
    `scenarios.stack`), keys and tasks. Bad names, gains or scenario fields raise ValueError
    (concrete values).
    """
    ctl.check_name(controller)
    ctl.validate_gains(controller, gains, phases=schedule_phases(schedule))
    gains = {k: jnp.asarray(v) if isinstance(v, (list, tuple)) else v for k, v in gains.items()}  # lists: arrays
    validate(scenario)
    if dtype is not None:
        robot, gains, scenario = robot.astype(dtype), _cast(gains, dtype), _cast(scenario, dtype)
    if task is None:
        task = pick_and_throw(scenario.a_max, robot, n_steps=default_horizon())
    elif isinstance(task, TaskPlan) and record:
        task = sample_plan(task)
    if not (isinstance(unroll, int) and unroll >= 1):
        raise ValueError(f"unroll must be a positive int, got {unroll!r}")
    if scenario.joint_stiffness is not None and not isinstance(robot.I_act, jax.core.Tracer) \
            and not float(robot.I_act) > 0:
        raise ValueError("two-mass joints (scenario joint_stiffness) need a rotor inertia: T3KR.I_act > 0")
    if substeps is None:
        substeps = substeps_for(robot, scenario, task.dt)
    if isinstance(substeps, bool) or not isinstance(substeps, (int, np.integer)) or substeps < 1:
        raise ValueError(f"substeps must be a positive int, got {substeps!r}")
    return _simulate(robot, controller, gains, scenario, key, task, exact_sign, record, checkpoint, unroll,
                     int(substeps), schedule)


@partial(jax.jit, static_argnums=(1, 6, 7, 8, 9, 10, 11))
def _simulate(robot, controller, gains, sc: Scenario, key, task: Task, exact_sign, record, checkpoint=False,
              unroll=1, n_sub=1, schedule=None):
    law = ctl.get(controller, exact_sign)
    planned = isinstance(task, TaskPlan)  # reference computed inside the loop
    dtype = task.dt.dtype
    dt = task.dt
    n = task.n_steps if planned else task.t.shape[0]
    one = jnp.ones(4, dtype)
    # Hardware effects present in this scenario's structure (None fields: absent, static).
    rotor, flex = sc.I_act_motor_side is not None, sc.joint_stiffness is not None
    lag, delay, quant = sc.torque_bw_hz is not None, sc.delay_steps is not None, sc.encoder_counts is not None
    hw_plant = flex or lag or delay
    I_plant = robot.I_arm  # rigid-equivalent joint inertia of the plant (what the model knows, +- error)
    if rotor or flex:
        J_m, I_l = (jnp.asarray(v, dtype) for v in _motor_link(robot, sc, jnp))
        if rotor:
            I_plant = jnp.where(sc.I_act_motor_side > 0, I_l + J_m, jnp.asarray(robot.I_arm, dtype))
    model = ctl.Model((1 + sc.I_arm_error) * I_plant * one, robot.g * robot.m_req * one, sc.m_hat0)
    lim = jnp.asarray(robot.tau_limit, dtype)
    alpha = sc.vel_tau / (sc.vel_tau + dt)
    rel_idx = task.release_index
    # Plant constants, hoisted out of the time loop.
    ch = chain_constants(robot, dtype)
    I_true, g_m_req = I_plant * one, robot.g * robot.m_req * one
    grav = jnp.zeros(4, dtype).at[2].set(robot.g)
    mass = lambda obj: robot.m_ip0 + jnp.where(obj >= 0, sc.payloads[jnp.maximum(obj, 0)], 0.0)
    ff_of = lambda q, qdd: model.I_arm * qdd + model.g_m_req * jnp.cos(q)
    noise = sc.noise_std * jax.random.normal(key, (n, 4), dtype)
    if planned:
        ch_ref = chain_constants(task.robot, dtype)

        def sample(k):
            """Step k of the plan: (q, qd, qdd, W, ff) of the reference, X_d, platform mass, mask."""
            t = k.astype(dtype) * dt
            X, Xd, Xdd, carried = plan_at(task, t)
            cs = chain_state(ch_ref, X)  # shared by the IK derivatives and W_u = J^T (Xdd + G) = K^-T (Xdd + G)
            K = chain_jacobian(ch_ref, cs)
            qd, kdx = chain_rates(ch_ref, cs, Xd)
            q, qdd = chain_angles(cs), kdx + jnp.einsum("ij,j->i", K, Xdd)
            W = small_solve(K.T, (Xdd + grav).at[3].set(0.0))
            return ((q, qd, qdd, W, ff_of(q, qdd)), X, mass(carried_object(carried)), (t < task.duration).astype(dtype),
                    jnp.any(carried))
        # The torque is held over [t_k, t_k + dt]: its model terms use the reference averaged over
        # the hold (trapezoid), which removes the half-sample lag of a zero-order hold.
        def inputs(cur, k):
            nxt = sample(jnp.minimum(k + 1, n - 1))
            (q, qd, qdd, W, ff), Xref, mk, maskk, held = cur
            return ctl.Ref(q, qd, qdd, 0.5 * (W + nxt[0][3]), 0.5 * (ff + nxt[0][4])), Xref, mk, maskk, held, nxt
        cur0 = sample(jnp.zeros((), jnp.int32))
        ref0, Xref0, m_tp0, _, _, _ = inputs(cur0, jnp.zeros((), jnp.int32))
        X0 = Xref0
        Xd0 = plan_at(task, jnp.zeros((), dtype))[1]
    else:
        W = jax.vmap(lambda x, xdd: cartesian_regressor(robot, x, xdd))(task.X, task.Xdd)
        mid = lambda a: 0.5 * (a + jnp.concatenate([a[1:], a[-1:]]))  # the hold average, as above
        refs = ctl.Ref(task.q, task.qd, task.qdd, mid(W), mid(ff_of(task.q, task.qdd)))
        m_tp = mass(task.obj)
        ref0, m_tp0 = jax.tree_util.tree_map(lambda a: a[0], refs), m_tp[0]
        X0, Xd0 = task.X[0], task.Xd[0]

    z = jnp.zeros((), dtype)
    p0, div0 = {}, jnp.zeros((), bool)  # hardware plant states; runs the integrator cannot resolve
    if hw_plant:  # before t = 0 the robot stood still at X0 and the drive gave the holding torque
        hold = _hold_torque(robot, X0, m_tp0, dtype)
        rest = hold + sc.tau_dist
    if flex:
        kk = jnp.asarray(sc.joint_stiffness, dtype)
        cc = z + (0.0 if sc.joint_damping is None else sc.joint_damping)
        rigid_j = jnp.isinf(kk)
        k_fin = jnp.where(rigid_j, 0.0, kk)
        q0 = inverse_kinematics(robot, X0)
        p0["theta"] = q0 + jnp.where(rigid_j, 0.0, hold / jnp.where(rigid_j, 1.0, kk))  # the spring carries `hold`
        p0["thetad"] = chain_rates(ch, chain_state(ch, X0), Xd0)[0]
        div0 = jnp.sqrt(k_fin * (1 / J_m + 1 / I_l)) * dt / n_sub > OMEGA_H_MAX
    if lag:
        bw = jnp.asarray(sc.torque_bw_hz, dtype)
        ideal = jnp.isinf(bw)
        w_c = 2 * jnp.pi * jnp.where(ideal, 0.0, bw)
        p0["tau_a"] = rest
    if delay:
        d = jnp.clip(jnp.asarray(sc.delay_steps).astype(jnp.int32), 0, DELAY_MAX)
        p0["buf"] = jnp.broadcast_to(rest, (DELAY_MAX, 4))

    def measure(q, p, nk):
        """Measured joint position: encoder on the rotor (two-mass joints) or on q, noise, counts."""
        qm = (jnp.where(rigid_j, q, p["theta"]) if flex else q) + nk
        if quant:  # whole counts of the motor encoder; gradients pass straight through (docs/MODEL.md)
            on = sc.encoder_counts > 0
            quantum = 2 * jnp.pi / (jnp.where(on, sc.encoder_counts, 1.0) * robot.gear_ratio)
            qm = jnp.where(on, qm + jax.lax.stop_gradient(quantum * jnp.round(qm / quantum) - qm), qm)
        return qm

    def plant(X, Xd, p, tau_app, M_ip):
        """One control period of the hardware plant: (X, Xd) at t_k+1, plant states, torque at t_k."""
        p = dict(p)
        cmd = tau_app
        if delay:
            full = jnp.concatenate([tau_app[None], p["buf"]])
            cmd, p["buf"] = jax.lax.dynamic_index_in_dim(full, d, keepdims=False), full[:DELAY_MAX]
        drive, tau_j = (lambda t: cmd), cmd
        if lag:  # exact response of tau_a' = w_c (cmd - tau_a) to the held command
            ta0 = p["tau_a"]
            drive = lambda t: jnp.where(ideal, cmd, cmd + (ta0 - cmd) * jnp.exp(-w_c * t))
            tau_j, p["tau_a"] = jnp.where(ideal, cmd, ta0), drive(dt)
        if flex:
            def f(t, P, V):
                Xdd, thdd = two_mass_acceleration(ch, chain_state(ch, P[:4]), V[:4], P[4:], V[4:],
                                                  drive(t) - sc.tau_dist, I_l * one, J_m * one, kk, cc, g_m_req,
                                                  M_ip, grav, sc.viscous, sc.coulomb)
                return jnp.concatenate([Xdd, thdd])
            P, V = jnp.concatenate([X, p["theta"]]), jnp.concatenate([Xd, p["thetad"]])
        else:
            f = lambda t, P, V: platform_acceleration(ch, chain_state(ch, P), V, drive(t) - sc.tau_dist, I_true,
                                                      g_m_req, M_ip, grav, sc.viscous, sc.coulomb)
            P, V = X, Xd
        h = dt / n_sub
        if n_sub == 1:
            P, V = _rk4_t(f, 0.0, h, P, V)
        else:
            P, V = jax.lax.fori_loop(0, n_sub, lambda j, pv: _rk4_t(f, j * h, h, *pv), (P, V))
        if flex:
            p["theta"], p["thetad"] = P[4:], V[4:]
        return P[:4], V[:4], p, tau_j

    e0 = ref0.q - (inverse_kinematics(robot, X0) + noise[0]) if not (flex or quant) else \
        ref0.q - measure(inverse_kinematics(robot, X0), p0, noise[0])
    summ0 = Summary(z, z, z, jnp.zeros(4, dtype), z, z, z, jnp.zeros((8, 8), dtype), div0)
    # A gain schedule picks each step's gains by phase (static: absent, the graph is unchanged).
    phase_gains = lambda held: jax.tree_util.tree_map(lambda a: jnp.where(held, a[1], a[0]), gains)
    carry0 = (X0, Xd0, law.init(phase_gains(False) if schedule else gains, model, ref0), e0, jnp.zeros(4, dtype),
              jnp.zeros(4, dtype), summ0, p0, cur0 if planned else ())

    def body(carry, xs):
        X, Xd, cstate, e_prev, de_f, tau_prev, s, p, cur = carry
        if planned:
            nk, k = xs
            ref, Xref, mk, maskk, held, cur = inputs(cur, k)
        elif schedule:
            ref, Xref, nk, mk, maskk, k, held = xs
        else:
            ref, Xref, nk, mk, maskk, k = xs
        g = phase_gains(held) if schedule else gains
        log = law.log(g, cstate) if record else None  # state used at this step
        cs = chain_state(ch, X)
        q = chain_angles(cs)
        qm = measure(q, p, nk) if (flex or quant) else q + nk
        # de/dt by backward difference of the error signal e = q_d - q_m (optionally low-pass
        # filtered), as a digital PD differentiates it; meas.qd = qd_d - de/dt.
        de = alpha * de_f + (1 - alpha) * ((ref.q - qm) - e_prev) / dt
        tau, cstate = law.step(g, cstate, ctl.Meas(qm, ref.qd - de), ref, model, dt)
        tau_app = jnp.where(sc.saturate > 0, jnp.clip(tau, -lim, lim), tau)
        M_ip = _M_ip(robot, mk, dtype)
        if hw_plant:
            Xn, Xdn, p, tau_j = plant(X, Xd, p, tau_app, M_ip)
        else:
            acc = lambda c, v, u: platform_acceleration(ch, c, v, u, I_true, g_m_req, M_ip, grav, sc.viscous,
                                                        sc.coulomb)
            u = tau_app - sc.tau_dist
            Xn, Xdn = _rk4(lambda x, v: acc(chain_state(ch, x), v, u), X, Xd, dt, acc(cs, Xd, u))
            tau_j = tau_app

        ex = X[:3] - Xref[:3]
        eq = q - ref.q
        over = jnp.maximum(jnp.abs(tau) - lim, 0.0)
        hit = (k == rel_idx)[:, None]
        bad = ~jnp.all(jnp.isfinite(X)) | (jnp.max(jnp.abs(eq)) > DIVERGENCE_RAD)
        if flex:
            bad = bad | ~jnp.all(jnp.isfinite(p["theta"]))
        s = Summary(s.n + maskk, s.se_cart + maskk * jnp.sum(ex * ex), s.se_joint + maskk * jnp.sum(eq * eq),
                    jnp.maximum(s.tau_peak, maskk * jnp.abs(tau)),
                    s.sat_steps + maskk * jnp.any(jnp.abs(tau) >= lim),
                    s.over2 + maskk * dt * jnp.sum(over * over),
                    s.tv + maskk * jnp.where(k > 0, jnp.sum(jnp.abs(tau - tau_prev)), 0.0),
                    jnp.where(hit, jnp.concatenate([X, Xd])[None], s.release_state),
                    s.diverged | bad)
        out = (q, X, Xd, tau, log, tau_j if hw_plant else None) if record else None
        return (Xn, Xdn, cstate, ref.q - qm, de, tau, s, p, cur), out

    xs = (noise, jnp.arange(n)) if planned else (refs, task.X, noise, m_tp, task.mask, jnp.arange(n)) + (
        (task.obj >= 0,) if schedule else ())
    (_, _, _, _, _, _, summ, _, _), ys = _chunked_scan(jax.checkpoint(body) if checkpoint else body, carry0, xs, n,
                                                    unroll)
    traj, tau_applied = [None] * 12, None
    if record:
        q, X, Xd, tau, lg, tau_applied = ys
        traj = [task.t, q, task.q, X, task.X, Xd, tau, lg["m_hat"], lg["Lambda_p"], lg["Lambda_v"], m_tp, task.mask]
    return Rollout(*traj, task.release_times, task.target, lim, jnp.asarray(robot.gear_ratio, dtype), summ,
                   summ.diverged, tau_applied)
