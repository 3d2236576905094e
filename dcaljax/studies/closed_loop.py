"""The closed loop of `simulate` as identification sees it: what the encoder read, with the
controller's model inertia held fixed while a fit moves the plant's.

`simulate` computes the controller's model inertia as (1 + I_arm_error) I_plant. A fit of the
plant's inertia must not move what the log's controller used, so `closed_loop` takes that
model inertia I_hat explicitly and runs `simulate` with I_arm_error = I_hat / I_plant - 1 (the
same model to round-off). No loop of its own: the plant, sensor and law are simulate's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from ..sim.plant import motor_link
from ..sim.scenarios import Scenario
from ..sim.simulation import simulate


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
    J_m, I_l = motor_link(robot, sc, jnp)
    return jnp.where(sc.I_act_motor_side > 0, I_l + J_m, robot.I_arm)


def controller_inertia(robot, sc: Scenario):
    """I_hat (): the controller's I_arm in `simulate`: (1 + I_arm_error) I_plant."""
    return (1 + sc.I_arm_error) * plant_inertia(robot, sc)


def closed_loop(
    robot, controller: str, gains: dict, sc: Scenario, key, task, I_hat, exact_sign=False, n_sub=1
) -> Trace:
    """Closed-loop run of `controller` with `gains` on `task` (a sampled Task) under `sc`, the
    controller's model inertia I_hat () (`controller_inertia` gives simulate's own). key: the
    sensor noise (simulate's draw). n_sub: RK4 substeps (`substeps_for`). Jittable and
    differentiable in robot, gains and the scenario's floats."""
    err = jnp.asarray(I_hat) / plant_inertia(robot, sc) - 1
    out = simulate(
        robot,
        controller,
        gains,
        sc._replace(I_arm_error=err),
        key,
        task,
        record=True,
        exact_sign=exact_sign,
        substeps=n_sub,
    )
    return Trace(out.q_m, out.q, out.tau, out.tau if out.tau_applied is None else out.tau_applied)
