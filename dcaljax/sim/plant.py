"""The plant of the closed loop: eq. (1)/(9) integrated by RK4 under the held torque, with the
hardware effects of docs/MODEL.md (*Hardware plant*) where the Scenario has them.

Rigid plant: RK4 at the control period on the platform state (X, Xdot), the closed-form IK
giving q, qd. Hardware plant: a buffer of the last DELAY_MAX torques (computation delay), the
current loop's first-order lag solved exactly over the hold, two-mass joints (rotor theta and
link q coupled by a spring-damper) integrated by `n_sub` RK4 substeps, and the measurement:
the encoder on the rotor (two-mass joints), white noise and whole encoder counts. A Scenario
field that is None leaves its effect out of the graph.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from ..model.dynamics import cartesian_regressor, platform_acceleration, platform_mass, two_mass_acceleration
from ..model.kinematics import chain_angles, chain_rates, chain_state, inverse_kinematics
from ..model.robot import T3KR
from .scenarios import DELAY_MAX, Scenario
from ..model.trajectory import DT

OMEGA_H = 0.5  # RK4 substeps are chosen so that omega_max h <= OMEGA_H at the two-mass joint mode
OMEGA_H_MAX = 1.0  # a run with omega_max h above this (traced stiffness, too few substeps) is flagged diverged


class PlantState(NamedTuple):
    """The hardware plant's own state (None: the effect is absent). theta, thetad (4,) rotor
    angle and rate, joint side (two-mass joints); tau_a (4,) the current loop's torque; buf
    (DELAY_MAX, 4) the last commands, newest first (delay)."""

    theta: jax.Array | None = None
    thetad: jax.Array | None = None
    tau_a: jax.Array | None = None
    buf: jax.Array | None = None


class Plant(NamedTuple):
    """Constants of the plant, hoisted out of the time loop. flex, lag, delay, quant: which
    effects are in the graph (static); I_plant the rigid-equivalent joint inertia, I_true (4,) per joint; lim the joint-side torque limit; J_m, I_l
    rotor and link inertia; k, c, rigid the joint spring, damper and the joints with k = inf;
    w_c, ideal the current loop's corner (rad/s) and where it is infinite; d the delay."""

    robot: T3KR
    sc: Scenario
    ch: tuple
    dt: jax.Array
    n_sub: int
    flex: bool
    lag: bool
    delay: bool
    quant: bool
    I_plant: jax.Array
    I_true: jax.Array
    g_m_req: jax.Array
    grav: jax.Array
    lim: jax.Array
    J_m: jax.Array | None = None
    I_l: jax.Array | None = None
    k: jax.Array | None = None
    c: jax.Array | None = None
    rigid: jax.Array | None = None
    w_c: jax.Array | None = None
    ideal: jax.Array | None = None
    d: jax.Array | None = None

    @property
    def hw(self) -> bool:
        """Any effect with a state of its own (the measurement alone needs none)."""
        return self.flex or self.lag or self.delay

    # The plant interface of the closed loop's step (`dcaljax.sim.step`).
    @property
    def saturate(self):
        """Whether the drive clips the command at the joint-side limit (the scenario's `saturate`)."""
        return self.sc.saturate

    def M_ip(self, m_tp):
        """The platform's Cartesian mass diagonal with m_tp (kg) on it."""
        return platform_mass(self.robot, m_tp, self.dt.dtype)

    def init(self, X0, Xd0, m_tp0):
        """(state at t = 0, diverged flag): `plant_init`."""
        return plant_init(self, X0, Xd0, m_tp0)

    def joints(self, X, s):
        """(chain state, true joint angles q) at pose X: the closed-form IK."""
        cs = chain_state(self.ch, X)
        return cs, chain_angles(cs)

    def read(self, q, s, noise):
        """(position, velocity source) the encoder reads: `read`."""
        return read(self, q, s, noise)

    def advance(self, X, Xd, cs, s, tau_app, M_ip):
        """One control period under the command tau_app: `plant_step`."""
        return plant_step(self, X, Xd, cs, s, tau_app, M_ip)

    def failed(self, s):
        """A state the integrator lost (non-finite rotor angles of two-mass joints), or None."""
        return ~jnp.all(jnp.isfinite(s.theta)) if self.flex else None


def rk4(f, X, Xd, dt, a1=None):
    """RK4 on (X, Xdot) with Xddot = f(X, Xdot); a1 = f(X, Xd) when already known."""
    a1 = f(X, Xd) if a1 is None else a1
    a2 = f(X + dt / 2 * Xd, Xd + dt / 2 * a1)
    a3 = f(X + dt / 2 * (Xd + dt / 2 * a1), Xd + dt / 2 * a2)
    a4 = f(X + dt * (Xd + dt / 2 * a2), Xd + dt * a3)
    X_new = X + dt * Xd + dt**2 / 6 * (a1 + a2 + a3)
    return X_new, Xd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def rk4_t(f, s0, h, X, Xd):
    """RK4 step of length h from time s0 on (X, Xdot) with Xddot = f(s, X, Xdot) (input varying in time)."""
    a1 = f(s0, X, Xd)
    a2 = f(s0 + h / 2, X + h / 2 * Xd, Xd + h / 2 * a1)
    a3 = f(s0 + h / 2, X + h / 2 * (Xd + h / 2 * a1), Xd + h / 2 * a2)
    a4 = f(s0 + h, X + h * (Xd + h / 2 * a2), Xd + h * a3)
    return X + h * Xd + h**2 / 6 * (a1 + a2 + a3), Xd + h / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def motor_link(robot, sc, xp):
    """(J_m, I_l): rotor inertia and link-side inertia, joint side (scalars or batch). J_m is
    Table 1's I_act, or N^2 I_act where sc.I_act_motor_side = 1; I_l = I_arm - I_act."""
    flag = 0.0 if sc.I_act_motor_side is None else sc.I_act_motor_side
    J_m = xp.where(xp.asarray(flag) > 0, robot.gear_ratio**2 * robot.I_act, robot.I_act)
    return J_m, robot.I_arm - robot.I_act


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
    J_m, I_l = motor_link(robot, scenario, np)
    w = np.sqrt(k * np.max(1 / np.asarray(J_m) + 1 / np.asarray(I_l)))
    return max(1, int(np.ceil(w * dt / OMEGA_H)))


def hold_torque(robot, X, m_tp, dtype):
    """Joint torque that holds the platform at rest at X with mass m_tp: g M_r cos q + J^T M_ip G."""
    q = inverse_kinematics(robot, X)
    return m_tp * cartesian_regressor(robot, X, jnp.zeros(4, dtype)) + robot.g * robot.m_req * jnp.cos(q)


def make_plant(robot, sc: Scenario, ch, dt, n_sub: int) -> Plant:
    """The plant's constants for scenario sc (chain constants ch, control period dt)."""
    dtype = dt.dtype
    one = jnp.ones(4, dtype)
    rotor, flex = sc.I_act_motor_side is not None, sc.joint_stiffness is not None
    I_plant = robot.I_arm  # rigid-equivalent joint inertia of the plant (what the model knows, +- error)
    hw = {}
    if rotor or flex:
        hw["J_m"], hw["I_l"] = (jnp.asarray(v, dtype) for v in motor_link(robot, sc, jnp))
        if rotor:
            I_plant = jnp.where(sc.I_act_motor_side > 0, hw["I_l"] + hw["J_m"], jnp.asarray(robot.I_arm, dtype))
    if flex:
        hw["k"] = jnp.asarray(sc.joint_stiffness, dtype)
        hw["c"] = jnp.zeros((), dtype) + (0.0 if sc.joint_damping is None else sc.joint_damping)
        hw["rigid"] = jnp.isinf(hw["k"])
    if sc.torque_bw_hz is not None:
        bw = jnp.asarray(sc.torque_bw_hz, dtype)
        hw["ideal"] = jnp.isinf(bw)
        hw["w_c"] = 2 * jnp.pi * jnp.where(hw["ideal"], 0.0, bw)
    if sc.delay_steps is not None:
        hw["d"] = jnp.clip(jnp.asarray(sc.delay_steps).astype(jnp.int32), 0, DELAY_MAX)
    grav = jnp.zeros(4, dtype).at[2].set(robot.g)
    return Plant(
        robot,
        sc,
        ch,
        dt,
        n_sub,
        flex,
        sc.torque_bw_hz is not None,
        sc.delay_steps is not None,
        sc.encoder_counts is not None,
        I_plant,
        I_plant * one,
        robot.g * robot.m_req * one,
        grav,
        jnp.asarray(robot.tau_limit, dtype),
        **hw,
    )


def plant_init(P: Plant, X0, Xd0, m_tp0) -> tuple[PlantState, jax.Array]:
    """The plant's state at t = 0 and whether the integrator cannot resolve the joint mode.
    Before t = 0 the robot stood still at X0 and the drive gave the holding torque."""
    dtype = P.dt.dtype
    s, div0 = {}, jnp.zeros((), bool)
    if P.hw:
        hold = hold_torque(P.robot, X0, m_tp0, dtype)
        rest = hold + P.sc.tau_dist
    if P.flex:
        k_fin = jnp.where(P.rigid, 0.0, P.k)
        q0 = inverse_kinematics(P.robot, X0)
        s["theta"] = q0 + jnp.where(P.rigid, 0.0, hold / jnp.where(P.rigid, 1.0, P.k))  # the spring carries `hold`
        s["thetad"] = chain_rates(P.ch, chain_state(P.ch, X0), Xd0)[0]
        div0 = jnp.sqrt(k_fin * (1 / P.J_m + 1 / P.I_l)) * P.dt / P.n_sub > OMEGA_H_MAX
    if P.lag:
        s["tau_a"] = rest
    if P.delay:
        s["buf"] = jnp.broadcast_to(rest, (DELAY_MAX, 4))
    return PlantState(**s), div0


def _counts(x, counts, ratio):
    """x in whole counts of an encoder of `counts` per revolution behind `ratio` (0 counts: x);
    gradients pass straight through (docs/MODEL.md)."""
    on = counts > 0
    quantum = 2 * jnp.pi / (jnp.where(on, counts, 1.0) * ratio)
    return jnp.where(on, x + jax.lax.stop_gradient(quantum * jnp.round(x / quantum) - x), x)


def measure(P: Plant, q, s: PlantState, noise):
    """Measured joint position: encoder on the rotor (two-mass joints) or on q, noise, counts."""
    qm = (jnp.where(P.rigid, q, s.theta) if P.flex else q) + noise
    if P.quant:  # whole counts of the motor encoder, read behind the gear ratio
        qm = _counts(qm, P.sc.encoder_counts, P.robot.gear_ratio)
    return qm


def read(P: Plant, q, s: PlantState, noise):
    """(position, velocity source) readings of the joints. The rotor encoder alone (sensing
    None): `measure` for both. Else noise (8,) = [rotor, link] noise and by sc.sensing: 0 the
    rotor for both, 1 the link encoder (q, its own noise and counts, no gear) for both, 2 the
    link for the position, the rotor for the velocity."""
    if P.sc.sensing is None:
        qm = measure(P, q, s, noise)
        return qm, qm
    sc = P.sc
    rotor = measure(P, q, s, noise[:4])
    link = q + noise[4:]
    if sc.link_counts is not None:
        link = _counts(link, sc.link_counts, 1.0)
    return jnp.where(sc.sensing >= 1, link, rotor), jnp.where(sc.sensing == 1, link, rotor)


def _delayed(P: Plant, s: PlantState, tau_app):
    """(the command the drive acts on at t_k, new state): tau_app through the delay buffer."""
    if not P.delay:
        return tau_app, s
    full = jnp.concatenate([tau_app[None], s.buf])
    return jax.lax.dynamic_index_in_dim(full, P.d, keepdims=False), s._replace(buf=full[:DELAY_MAX])


def _lag(P: Plant, cmd, ta0, t):
    """The current loop's exact response at time t of the hold to the held command cmd, from ta0."""
    return jnp.where(P.ideal, cmd, cmd + (ta0 - cmd) * jnp.exp(-P.w_c * t))


def _drive(P: Plant, s: PlantState, tau_app):
    """(drive(t) over the hold, torque at the joints at t_k, new state) after delay and current loop."""
    cmd, s = _delayed(P, s, tau_app)
    if not P.lag:
        return (lambda t: cmd), cmd, s
    ta0 = s.tau_a  # exact response of tau_a' = w_c (cmd - tau_a) to the held command
    return (lambda t: _lag(P, cmd, ta0, t)), jnp.where(P.ideal, cmd, ta0), s._replace(tau_a=_lag(P, cmd, ta0, P.dt))


def held_drive(P: Plant, s: PlantState, tau_app):
    """(the drive's mean over the hold, torque at the joints at t_k, new state): `_drive`'s exact
    response averaged over [t_k, t_k + dt], the constant torque that gives the joints the same
    impulse, for an integrator that holds its input over a step (the MuJoCo plant)."""
    cmd, s = _delayed(P, s, tau_app)
    if not P.lag:
        return cmd, cmd, s
    ta0, x = s.tau_a, P.w_c * P.dt
    frac = jnp.where(P.ideal, 0.0, -jnp.expm1(-x) / jnp.where(P.ideal, 1.0, x))  # (1 - e^-x) / x
    mean = jnp.where(P.ideal, cmd, cmd + (ta0 - cmd) * frac)
    return mean, jnp.where(P.ideal, cmd, ta0), s._replace(tau_a=_lag(P, cmd, ta0, P.dt))


def plant_step(P: Plant, X, Xd, cs, s: PlantState, tau_app, M_ip):
    """One control period: (X, Xd) at t_k+1, the plant state, the torque at the joints at t_k.
    cs: chain_state at X (already computed by the loop)."""
    sc = P.sc
    if not P.hw:
        acc = lambda c, v, u: platform_acceleration(
            P.ch, c, v, u, P.I_true, P.g_m_req, M_ip, P.grav, sc.viscous, sc.coulomb
        )
        u = tau_app - sc.tau_dist
        Xn, Xdn = rk4(lambda x, v: acc(chain_state(P.ch, x), v, u), X, Xd, P.dt, acc(cs, Xd, u))
        return Xn, Xdn, s, tau_app
    drive, tau_j, s = _drive(P, s, tau_app)
    if P.flex:
        one = jnp.ones(4, P.dt.dtype)

        def f(t, Q, V):
            Xdd, thdd = two_mass_acceleration(
                P.ch,
                chain_state(P.ch, Q[:4]),
                V[:4],
                Q[4:],
                V[4:],
                drive(t) - sc.tau_dist,
                P.I_l * one,
                P.J_m * one,
                P.k,
                P.c,
                P.g_m_req,
                M_ip,
                P.grav,
                sc.viscous,
                sc.coulomb,
            )
            return jnp.concatenate([Xdd, thdd])

        Q, V = jnp.concatenate([X, s.theta]), jnp.concatenate([Xd, s.thetad])
    else:
        f = lambda t, Q, V: platform_acceleration(
            P.ch,
            chain_state(P.ch, Q),
            V,
            drive(t) - sc.tau_dist,
            P.I_true,
            P.g_m_req,
            M_ip,
            P.grav,
            sc.viscous,
            sc.coulomb,
        )
        Q, V = X, Xd
    h = P.dt / P.n_sub
    if P.n_sub == 1:
        Q, V = rk4_t(f, 0.0, h, Q, V)
    else:
        Q, V = jax.lax.fori_loop(0, P.n_sub, lambda j, qv: rk4_t(f, j * h, h, *qv), (Q, V))
    if P.flex:
        s = s._replace(theta=Q[4:], thetad=V[4:])
    return Q[:4], V[:4], s, tau_j
