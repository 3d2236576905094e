"""The closed loop of `simulate` that also returns what the encoder reads: the model that
identification fits to a log (dcaljax/identify.py) and `record` writes.

`simulate`'s Rollout keeps the true joints q and the commanded torque; on two-mass joints the
encoder reads the rotor angle theta (plus noise, in whole counts), which the Rollout does not
hold. This is the same plant, sensor and law (constant gains, a sampled `Task`) in one
lax.scan, with the controller's model I_hat given explicitly, so that a fit can move the
plant's inertia while the controller's model stays what the log's controller used. Same
arithmetic as `simulate` (tests: q and tau agree with it to round-off).
"""
from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp

from . import controllers as ctl
from .dynamics import _M_ip, cartesian_regressor, platform_acceleration, two_mass_acceleration
from .kinematics import chain_angles, chain_constants, chain_rates, chain_state, inverse_kinematics
from .scenarios import DELAY_MAX, Scenario
from .simulation import _chunked_scan, _hold_torque, _motor_link, _rk4_t


class Trace(NamedTuple):
    """One closed-loop run: q_m (N, 4) the measured joint positions (rad) the controller read;
    q (N, 4) true joints (link side); tau (N, 4) commanded torque; tau_applied (N, 4) the torque
    reaching the joints at t_k (N m)."""
    q_m: jax.Array
    q: jax.Array
    tau: jax.Array
    tau_applied: jax.Array


def plant_inertia(robot, sc: Scenario):
    """I_plant (): the plant's rigid-equivalent joint inertia, as `simulate` takes it (I_l + N^2 I_act
    where I_act is read motor side)."""
    if sc.I_act_motor_side is None:
        return robot.I_arm
    J_m, I_l = _motor_link(robot, sc, jnp)
    return jnp.where(sc.I_act_motor_side > 0, I_l + J_m, robot.I_arm)


def controller_inertia(robot, sc: Scenario):
    """I_hat (): the controller's I_arm in `simulate`: (1 + I_arm_error) I_plant."""
    return (1 + sc.I_arm_error) * plant_inertia(robot, sc)


@partial(jax.jit, static_argnums=(1, 7, 8))
def closed_loop(robot, controller: str, gains: dict, sc: Scenario, key, task, I_hat, exact_sign=False,
                n_sub=1) -> Trace:
    """Closed-loop run of `controller` with `gains` on `task` (a sampled Task) under `sc`, the
    controller's model inertia I_hat () or (4,) (`controller_inertia` gives simulate's). key:
    the sensor noise (the same draw as `simulate`'s). n_sub: RK4 substeps (`substeps_for`).
    Jittable and differentiable in robot, gains, scenario floats; inputs are not validated."""
    dtype = task.dt.dtype
    dt, n, one = task.dt, task.t.shape[0], jnp.ones(4, dtype)
    flex, lag, delay = sc.joint_stiffness is not None, sc.torque_bw_hz is not None, sc.delay_steps is not None
    quant, hw = sc.encoder_counts is not None, sc.joint_stiffness is not None or lag or delay
    law = ctl.get(controller, exact_sign)
    I_plant = plant_inertia(robot, sc)
    model = ctl.Model(jnp.asarray(I_hat, dtype) * one, robot.g * robot.m_req * one, sc.m_hat0)
    lim = jnp.asarray(robot.tau_limit, dtype)
    alpha = sc.vel_tau / (sc.vel_tau + dt)
    ch = chain_constants(robot, dtype)
    I_true, g_m_req = I_plant * one, robot.g * robot.m_req * one
    grav = jnp.zeros(4, dtype).at[2].set(robot.g)
    m_tp = robot.m_ip0 + jnp.where(task.obj >= 0, sc.payloads[jnp.maximum(task.obj, 0)], 0.0)
    ff = model.I_arm * task.qdd + model.g_m_req * jnp.cos(task.q)
    W = jax.vmap(lambda x, xdd: cartesian_regressor(robot, x, xdd))(task.X, task.Xdd)
    mid = lambda a: 0.5 * (a + jnp.concatenate([a[1:], a[-1:]]))  # the hold average of simulate
    refs = ctl.Ref(task.q, task.qd, task.qdd, mid(W), mid(ff))
    noise = sc.noise_std * jax.random.normal(key, (n, 4), dtype)
    X0, Xd0 = task.X[0], task.Xd[0]
    p0, P = {}, {}
    if hw:
        rest = _hold_torque(robot, X0, m_tp[0], dtype) + sc.tau_dist
    if flex:
        J_m, I_l = (jnp.asarray(v, dtype) for v in _motor_link(robot, sc, jnp))
        P["k"] = kk = jnp.asarray(sc.joint_stiffness, dtype)
        P["c"] = jnp.zeros((), dtype) + (0.0 if sc.joint_damping is None else sc.joint_damping)
        P["rigid"] = jnp.isinf(kk)
        P["J_m"], P["I_l"] = J_m * one, I_l * one
        p0["theta"] = inverse_kinematics(robot, X0) + jnp.where(P["rigid"], 0.0, (rest - sc.tau_dist) / kk)
        p0["thetad"] = chain_rates(ch, chain_state(ch, X0), Xd0)[0]
    if lag:
        P["ideal"] = jnp.isinf(sc.torque_bw_hz)
        P["w_c"] = 2 * jnp.pi * jnp.where(P["ideal"], 0.0, sc.torque_bw_hz)
        p0["tau_a"] = rest
    if delay:
        P["d"] = jnp.clip(jnp.asarray(sc.delay_steps).astype(jnp.int32), 0, DELAY_MAX)
        p0["buf"] = jnp.broadcast_to(rest, (DELAY_MAX, 4))

    def measure(q, p, nk):
        qm = (jnp.where(P["rigid"], q, p["theta"]) if flex else q) + nk
        if quant:
            on = sc.encoder_counts > 0
            quantum = 2 * jnp.pi / (jnp.where(on, sc.encoder_counts, 1.0) * robot.gear_ratio)
            qm = jnp.where(on, qm + jax.lax.stop_gradient(quantum * jnp.round(qm / quantum) - qm), qm)
        return qm

    plant = partial(_plant, ch=ch, sc=sc, P=P, I_true=I_true, g_m_req=g_m_req, grav=grav, dt=dt, n_sub=n_sub)
    e0 = refs.q[0] - measure(inverse_kinematics(robot, X0), p0, noise[0])
    carry0 = (X0, Xd0, law.init(gains, model, jax.tree_util.tree_map(lambda a: a[0], refs)), e0,
              jnp.zeros(4, dtype), p0)

    def body(carry, xs):
        X, Xd, cstate, e_prev, de_f, p = carry
        ref, nk, mk = xs
        q = chain_angles(chain_state(ch, X))
        qm = measure(q, p, nk)
        de = alpha * de_f + (1 - alpha) * ((ref.q - qm) - e_prev) / dt
        tau, cstate = law.step(gains, cstate, ctl.Meas(qm, ref.qd - de), ref, model, dt)
        tau_app = jnp.where(sc.saturate > 0, jnp.clip(tau, -lim, lim), tau)
        Xn, Xdn, p, tau_j = plant(X, Xd, p, tau_app, _M_ip(robot, mk, dtype))
        return (Xn, Xdn, cstate, ref.q - qm, de, p), Trace(qm, q, tau, tau_j)

    return _chunked_scan(body, carry0, (refs, noise, m_tp), n)[1]  # simulate's loop (its docstring: speed)


def _plant(X, Xd, p, cmd, M_ip, *, ch, sc, P, I_true, g_m_req, grav, dt, n_sub):
    """One control period of `simulate`'s plant: (X, Xd) at t_k+1, plant states, torque at t_k."""
    p = dict(p)
    if "buf" in p:
        full = jnp.concatenate([cmd[None], p["buf"]])
        cmd, p["buf"] = jax.lax.dynamic_index_in_dim(full, P["d"], keepdims=False), full[:DELAY_MAX]
    drive, tau_j = (lambda t: cmd), cmd
    if "tau_a" in p:  # exact response of the current loop to the held command
        ta0 = p["tau_a"]
        drive = lambda t: jnp.where(P["ideal"], cmd, cmd + (ta0 - cmd) * jnp.exp(-P["w_c"] * t))
        tau_j, p["tau_a"] = jnp.where(P["ideal"], cmd, ta0), drive(dt)
    if "theta" in p:
        def f(t, Q, V):
            Xdd, thdd = two_mass_acceleration(ch, chain_state(ch, Q[:4]), V[:4], Q[4:], V[4:], drive(t) - sc.tau_dist,
                                              P["I_l"], P["J_m"], P["k"], P["c"], g_m_req, M_ip, grav, sc.viscous,
                                              sc.coulomb)
            return jnp.concatenate([Xdd, thdd])
        Q, V = jnp.concatenate([X, p["theta"]]), jnp.concatenate([Xd, p["thetad"]])
    else:
        f = lambda t, Q, V: platform_acceleration(ch, chain_state(ch, Q), V, drive(t) - sc.tau_dist, I_true, g_m_req,
                                                  M_ip, grav, sc.viscous, sc.coulomb)
        Q, V = X, Xd
    h = dt / n_sub
    Q, V = jax.lax.fori_loop(0, n_sub, lambda j, qv: _rk4_t(f, j * h, h, *qv), (Q, V)) if n_sub > 1 else \
        _rk4_t(f, 0.0, h, Q, V)
    if "theta" in p:
        p["theta"], p["thetad"] = Q[4:], V[4:]
    return Q[:4], V[:4], p, tau_j
