"""The MuJoCo robot's side of the closed loop's step: the `Plant` interface of `dcaljax.sim.step`
for a plant that MuJoCo integrates.

MuJoCo replaces only the rigid-body (and elastic-joint) dynamics. The sensor (noise, encoder counts,
the rotor or link encoder), the computation delay and the current loop are the library's own
(`dcaljax.sim.plant`): `advance` runs the command through the delay buffer and the current loop's
exact response and hands the mean of that response over the hold (`plant.held_drive`) to the host,
with the payload the platform carries at the step; the host steps MuJoCo under it and writes the
robot's state back into the carry (`MujocoState.q`, `theta`, `thetad`, the platform's X and Xd).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..model.kinematics import chain_constants, inverse_kinematics
from ..sim.plant import Plant, PlantState, held_drive, make_plant, plant_init, read


class MujocoState(NamedTuple):
    """The loop's view of the MuJoCo robot: q (4,) the rear arms' angles (MuJoCo's hinges); theta,
    thetad (4,) the rotors' angles and rates (two-mass joints, else None); tau_a, buf the current
    loop's torque and the delay buffer (the library's, None when absent); u (4,) the drive to hold
    over the next step and payload () the mass (kg) the platform carries then (for the host);
    bad () True once MuJoCo reported an unstable step."""

    q: jax.Array
    theta: jax.Array | None
    thetad: jax.Array | None
    tau_a: jax.Array | None
    buf: jax.Array | None
    u: jax.Array
    payload: jax.Array
    bad: jax.Array

    def hardware(self) -> PlantState:
        return PlantState(self.theta, self.thetad, self.tau_a, self.buf)


class MujocoPlant(NamedTuple):
    """The Plant interface over the library's plant constants `base` (`make_plant`: the sensor,
    delay and current loop of the scenario; its integrator unused)."""

    base: Plant

    dt = property(lambda self: self.base.dt)
    lim = property(lambda self: self.base.lim)
    ch = property(lambda self: self.base.ch)
    grav = property(lambda self: self.base.grav)
    I_plant = property(lambda self: self.base.I_plant)
    saturate = property(lambda self: self.base.saturate)
    hw = property(lambda self: self.base.hw)

    def M_ip(self, m_tp):
        return self.base.M_ip(m_tp)

    def init(self, X0, Xd0, m_tp0):
        """(state at t = 0, diverged flag): the library's rest state (springs carrying the holding
        torque, the current loop and the delay buffer holding it) for MuJoCo to start from."""
        s, div0 = plant_init(self.base, X0, Xd0, m_tp0)
        q0 = inverse_kinematics(self.base.robot, X0)
        hold = jnp.zeros(4, q0.dtype) if s.tau_a is None else s.tau_a
        payload = m_tp0 - self.base.robot.m_ip0
        return MujocoState(q0, s.theta, s.thetad, s.tau_a, s.buf, hold, payload, jnp.zeros((), bool)), div0

    def joints(self, X, s: MujocoState):
        """(None, the rear arms' angles MuJoCo integrated)."""
        return None, s.q

    def read(self, q, s: MujocoState, noise):
        """The library's encoders (`plant.read`) on MuJoCo's arms and rotors."""
        return read(self.base, q, s.hardware(), noise)

    def advance(self, X, Xd, cs, s: MujocoState, tau_app, M_ip):
        """The library's delay and current loop; the host integrates (X, Xd unchanged here)."""
        u, tau_j, hw = held_drive(self.base, s.hardware(), tau_app)
        payload = M_ip[0] - self.base.robot.m_ip0
        return X, Xd, s._replace(tau_a=hw.tau_a, buf=hw.buf, u=u, payload=payload), tau_j

    def failed(self, s: MujocoState):
        return s.bad


def mujoco_plant(robot, sc, dt) -> MujocoPlant:
    """The MuJoCo plant of scenario sc at control period dt (one integration step per period)."""
    return MujocoPlant(make_plant(robot, sc, chain_constants(robot, dt.dtype), dt, 1))
