"""A tuning problem, built once by its program: what the tuner trains on and what it is judged on.

    pb = Problem(robot, space, train, train_names, loss=Loss(...), held_out=..., validation=...)
    obj = pb.objective()          the training loss (`objective.Objective`)

Every room of the tuner's library (families, risk, objective, validation, margins, methods, loop)
takes these values; none reads a program's configuration or a file. `tune.setup.problem` builds a
Problem from `python -m tune.optimize`'s options (the scenario file read there, once);
`benchmarks.tuning` builds the same.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

from ..model.robot import T3KR
from .objective import Objective, training_keys
from .parameterization import GainSpace


class Loss(NamedTuple):
    """The training loss's settings (`objective.Objective`): torque-overshoot and chattering
    weights, the torque margin, the risk over the scenarios, the torque limit as a constraint, and
    the weight of the torque limit as residuals (0: off; `Objective`'s torque_residual)."""

    w_tau: float
    w_tv: float
    tau_margin: float
    risk: str = "mean"
    constrain_torque: bool = False
    torque_residual: float = 0.0


class HeldOut(NamedTuple):
    """The held-out evaluation on noise seeds: scenario names, the scenarios (names or Scenario
    objects), the number of held-out seeds and, for a problem trained on sampled scenarios, a
    batch of held-out Monte Carlo draws (None otherwise)."""

    names: tuple
    scenarios: tuple
    seeds: int
    draws: object = None


class Validation(NamedTuple):
    """The held-out hardware Monte Carlo and the margins: n draws (batched Scenario `scenarios`,
    noise keys fold_in(key, i)) and the nominal scenarios (names or Scenario objects) the margins
    are bisected about; mujoco: a mass model of the MuJoCo robot ("full", "paper") on which the
    same draws are run too (an engine nobody here wrote), or None."""

    n: int
    scenarios: object
    key: object
    nominal: tuple
    mujoco: str | None = None


@dataclasses.dataclass(frozen=True)
class Problem:
    """One law's tuning problem: the robot, the gain space (its law, start, tuned gains), the
    training scenarios (names or Scenario objects) and their names, the noise seed, the task's
    horizon (None: the full task), the loss, the held-out evaluation, the hardware validation
    (None: none) and the label of a scenario file trained on (None: the named scenarios)."""

    robot: T3KR
    space: GainSpace
    train: tuple
    train_names: tuple
    seed: int
    n_steps: int | None
    loss: Loss
    held_out: HeldOut
    validation: Validation | None = None
    label: str | None = None

    @property
    def controller(self) -> str:
        return self.space.controller

    def objective(self) -> Objective:
        """The training loss: the training scenarios with fixed noise keys (common random numbers)."""
        L = self.loss
        return Objective(
            self.space,
            list(self.train),
            robot=self.robot,
            n_steps=self.n_steps,
            seed=self.seed,
            w_tau=L.w_tau,
            w_tv=L.w_tv,
            tau_margin=L.tau_margin,
            names=self.train_names,
            keys=training_keys(self.seed, len(self.train)),
            risk=L.risk,
            constrain_torque=L.constrain_torque,
            torque_residual=L.torque_residual,
        )
