"""What a tuning run is built from, resolved once by the program: its scenario file (read here,
once per process) and each law's `dcaljax.tuning.Problem`.

    file = read_file(cfg.scenario_file)          None without --scenario-file
    pb = problem(cfg, "rdcal_ag", file)           the law's training, held-out and validation sets
"""

from __future__ import annotations

import os
from typing import NamedTuple

import jax
import jax.numpy as jnp

import dcaljax as dj
from dcaljax.sim.scenarios import HW_FIELDS, Scenario, is_hardware, validate
from dcaljax.studies.sampling import sample_scenarios
from dcaljax.tuning import families
from dcaljax.tuning.problem import HeldOut, Loss, Problem, Validation

from .config import Config, space_of

EVAL = ("S1", "S2")  # the paper's scenarios: the held-out evaluation of gains tuned on the rigid plant
EVAL_HW = ("S1-hw", "S2-hw")  # their hardware twins: that of gains tuned on the hardware plant
MC_SALTS = (101, 202)  # --monte-carlo: its training and held-out draws


class TrainingFile(NamedTuple):
    """A scenario file trained on: its path, its label in reports (the file's name), its robot and scenario."""

    path: str
    label: str
    robot: object
    scenario: Scenario

    @property
    def hardware(self) -> bool:
        return is_hardware(self.scenario)


def read_file(path: str | None, delay: int | None = None) -> TrainingFile | None:
    """The scenario file at `path` (None: none), its delay replaced by `delay` (control periods;
    None: the file's); ValueError naming the file if it cannot be read or has no delay to replace."""
    if path is None:
        return None
    sc, label = dj.load_scenario(path), os.path.basename(path)
    if delay is not None:
        if sc.delay_steps is None:
            raise ValueError(f"{path}: its scenario has no hardware delay to replace (--delay needs one)")
        try:
            sc = validate(sc._replace(delay_steps=jnp.asarray(delay, jnp.int32)))
        except ValueError as e:
            raise ValueError(f"--delay {delay}: {e}") from None
        label = f"{label} (delay {delay})"
    return TrainingFile(path, label, dj.load_robot(path), sc)


def eval_names(cfg: Config, file: TrainingFile | None) -> tuple:
    """The held-out scenarios of a run, the family of its training scenarios: EVAL when they are
    all rigid (and with --monte-carlo), EVAL_HW when they are all hardware scenarios, both when
    mixed; the scenario file's scenario when trained on one."""
    if cfg.monte_carlo:
        return EVAL
    if file is not None:
        return (file.label,)
    hw = {any(getattr(dj.scenario(s), f) is not None for f in HW_FIELDS) for s in cfg.scenarios}
    return (EVAL if False in hw else ()) + (EVAL_HW if True in hw else ())


def mc_scenarios(cfg: Config):
    """(training scenarios as a list, held-out batch) of --monte-carlo: sampled from cfg.seed."""
    root = jax.random.key(cfg.seed)
    train = sample_scenarios(jax.random.fold_in(root, MC_SALTS[0]), cfg.monte_carlo)
    held = sample_scenarios(jax.random.fold_in(root, MC_SALTS[1]), max(cfg.monte_carlo, 32))
    return families.unstack(train, cfg.monte_carlo), held


def _training(cfg: Config, file: TrainingFile | None) -> tuple[tuple, tuple, object]:
    """(training scenarios, their names, the held-out Monte Carlo batch of --monte-carlo or None)."""
    if cfg.monte_carlo:
        train, held = mc_scenarios(cfg)
        return tuple(train), tuple(f"mc{i}" for i in range(len(train))), held
    nominal = file.scenario if file is not None else cfg.scenarios
    scs, names = families.training(nominal, cfg.seed, cfg.draws, cfg.corners, None if file is None else file.label)
    return tuple(scs), names, None


def _validation(cfg: Config, file: TrainingFile | None) -> Validation | None:
    """The held-out hardware Monte Carlo of cfg.validation_draws draws (around the file's plant with one)."""
    if not cfg.validation_draws:
        return None
    if file is not None:
        scs, key = families.validation_around(file.scenario, cfg.seed, cfg.validation_draws)
        return Validation(cfg.validation_draws, scs, key, (file.scenario,), cfg.validate_mujoco)
    scs, key = families.validation_draws(cfg.seed, cfg.validation_draws)
    return Validation(cfg.validation_draws, scs, key, families.NOMINAL["hw"], cfg.validate_mujoco)


def problem(cfg: Config, name: str, file: TrainingFile | None) -> Problem:
    """The tuning problem of law `name` under configuration cfg (file: its `read_file`)."""
    train, train_names, mc_held = _training(cfg, file)
    names = eval_names(cfg, file)
    return Problem(
        robot=dj.T3KR() if file is None else file.robot,
        space=space_of(cfg, name, file),
        train=train,
        train_names=train_names,
        seed=cfg.seed,
        n_steps=cfg.n_steps,
        loss=Loss(cfg.w_tau, cfg.w_tv, cfg.tau_margin, cfg.risk, cfg.constrain_torque, cfg.torque_residual),
        held_out=HeldOut(names, (file.scenario,) if file is not None else names, cfg.eval_seeds, mc_held),
        validation=_validation(cfg, file),
        label=None if file is None else file.label,
    )
