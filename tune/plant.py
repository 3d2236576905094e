"""The scenario families the tuner trains and validates on.

    plant "hw" (default): S1-hw and S2-hw nominal, plus `n_draws` training draws of the hardware
        Monte Carlo (`dcaljax.montecarlo.sample_scenarios(hw=True)`: delay 0-2 samples, joint
        stiffness +-30 %, and section 6's payloads, a_max, I_arm error, noise and Gamma_d), with
        the current loop's bandwidth drawn too (TRAIN_RANGES).
    plant "rigid": S1 and S2, the ideal plant.

Training draws, validation draws and their noise keys come from disjoint streams of one seed
(TRAIN_SALT, VALIDATE_SALT): the held-out Monte Carlo is never seen in training.
"""
from __future__ import annotations

import jax

import dcaljax as dj
from dcaljax.montecarlo import sample_scenarios

from .validate import k01

PLANTS = ("hw", "rigid")
NOMINAL = {"hw": ("S1-hw", "S2-hw"), "rigid": ("S1", "S2")}
TRAIN_RANGES = {"torque_bw_hz": (700.0, 1300.0)}  # Hz: S1-hw's 1 kHz current loop +- 30 %
N_DRAWS = 6        # default training draws besides the two nominal scenarios
TRAIN_SALT, VALIDATE_SALT = 7_001, 9_002


def start_gains(controller: str, plant: str) -> dict | None:
    """Default start: Table 2 on the rigid plant (None); Table 2 with K x 0.1 on the hardware
    plant, where Table 2's K diverges (docs/RESULTS.md section 7)."""
    return None if plant == "rigid" else k01(controller)


def unstack(sc, n: int) -> list:
    return [jax.tree_util.tree_map(lambda a: a[i], sc) for i in range(n)]


def training_set(plant: str, seed: int, n_draws: int = N_DRAWS) -> tuple[list, tuple]:
    """(scenarios, names) of a plant's training family (names: 'S1-hw', ..., 'hw0', 'hw1', ...)."""
    if plant not in PLANTS:
        raise ValueError(f"unknown plant {plant!r}; choose one of {', '.join(PLANTS)}")
    nominal = list(NOMINAL[plant])
    if plant == "rigid" or n_draws == 0:
        return nominal, tuple(nominal)
    draws = sample_scenarios(jax.random.fold_in(jax.random.key(seed), TRAIN_SALT), n_draws, hw=True,
                             **TRAIN_RANGES)
    return [dj.scenario(s) for s in nominal] + unstack(draws, n_draws), \
        tuple(nominal) + tuple(f"hw{i}" for i in range(n_draws))


def validation_draws(seed: int, n: int, **ranges):
    """(batched Scenario of n held-out hardware draws, noise key): the Monte Carlo's default
    hardware ranges (`sample_scenarios(hw=True)`), a stream training never uses."""
    k = jax.random.fold_in(jax.random.key(seed), VALIDATE_SALT)
    return sample_scenarios(jax.random.fold_in(k, 0), n, hw=True, **ranges), jax.random.fold_in(k, 1)
