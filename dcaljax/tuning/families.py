"""The scenario families the tuner trains and validates on.

    plant "hw" (default): S1-hw and S2-hw nominal, plus `n_draws` training draws of the hardware
        Monte Carlo (`dcaljax.studies.montecarlo.sample_scenarios(hw=True)`: delay 0-2 samples, joint
        stiffness +-30 %, and section 6's payloads, a_max, I_arm error, noise and Gamma_d), with
        the current loop's bandwidth drawn too (TRAIN_RANGES); the tuner adds the nominal
        scenarios' unfavourable corners (`corner`, its --corners).
    plant "rigid": S1 and S2, the ideal plant.

    a scenario file (`--scenario-file`, e.g. an identified plant): that scenario, plus hardware
        draws around it (`draws_around`): the same draws with its own hardware fields as the
        centre -- joint stiffness +-30 %, delay +-1 sample, bandwidth +-30 % (training only) about
        its values, its encoder, joint damping and rotor reading.

Training draws, validation draws and their noise keys come from disjoint streams of one seed
(TRAIN_SALT, VALIDATE_SALT): the held-out Monte Carlo is never seen in training.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.studies.montecarlo import sample_scenarios
from dcaljax.studies.sampling import draws_around  # noqa: F401 -- the tuner's draws about a scenario file
from dcaljax.sim.scenarios import DELAY_MAX, Scenario, is_hardware  # noqa: F401

from .validation import k01

PLANTS = ("hw", "rigid")
NOMINAL = {"hw": ("S1-hw", "S2-hw"), "rigid": ("S1", "S2")}
TRAIN_RANGES = {"torque_bw_hz": (700.0, 1300.0)}  # Hz: S1-hw's 1 kHz current loop +- 30 %
N_DRAWS = 6  # default training draws besides the two nominal scenarios
TRAIN_SALT, VALIDATE_SALT = 7_001, 9_002
RISK_HW = "cvar:0.25"  # the default risk on the hardware plant (docs/RESULTS.md section 5)


# The unfavourable end of each hardware range for a training corner (`corner`): one more sample of
# delay, the stiffness and the current loop's bandwidth 30 % low, I_hat 20 % below I_arm. Measured
# (docs/RESULTS.md section 5): every held-out failure of gains trained on draws alone had delay 2,
# most with a soft joint and an under-estimated I_arm.
CORNER = dict(delay_steps=1, joint_stiffness=0.7, torque_bw_hz=0.7, I_arm_error=-0.2)


def corner(sc):
    """Scenario sc at the unfavourable corner of the ranges about it (CORNER): one more sample of
    delay (at most DELAY_MAX), joint stiffness and current-loop bandwidth x 0.7, I_arm_error -0.2;
    sc's payloads, a_max, noise, Gamma_d and the rest. For S1-hw / S2-hw these are the ends of the
    training ranges (delay 2, 3.5e4 N m/rad, 700 Hz, -0.2). ValueError for a scenario without
    hardware fields."""
    if not is_hardware(sc):
        raise ValueError("a training corner needs a hardware scenario (delay, stiffness, current loop)")
    v = lambda f: float(np.asarray(dj.sim.scenarios.hw_value(sc, f)))
    dt = jnp.asarray(sc.I_arm_error).dtype
    return sc._replace(
        delay_steps=jnp.asarray(min(DELAY_MAX, round(v("delay_steps")) + CORNER["delay_steps"]), jnp.int32),
        joint_stiffness=jnp.asarray(CORNER["joint_stiffness"] * v("joint_stiffness"), dt),
        torque_bw_hz=jnp.asarray(CORNER["torque_bw_hz"] * v("torque_bw_hz"), dt),
        I_arm_error=jnp.asarray(CORNER["I_arm_error"], dt),
    )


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
    draws = sample_scenarios(jax.random.fold_in(jax.random.key(seed), TRAIN_SALT), n_draws, hw=True, **TRAIN_RANGES)
    return [dj.scenario(s) for s in nominal] + unstack(draws, n_draws), tuple(nominal) + tuple(
        f"hw{i}" for i in range(n_draws)
    )


def validation_draws(seed: int, n: int, **ranges):
    """(batched Scenario of n held-out hardware draws, noise key): the Monte Carlo's default
    hardware ranges (`sample_scenarios(hw=True)`), a stream training never uses."""
    k = jax.random.fold_in(jax.random.key(seed), VALIDATE_SALT)
    return sample_scenarios(jax.random.fold_in(k, 0), n, hw=True, **ranges), jax.random.fold_in(k, 1)


def training_around(sc, seed: int, n_draws: int, label: str) -> tuple[list, tuple]:
    """(scenarios, names) of training on scenario sc (named `label`): sc, plus n_draws
    `draws_around` it ('hw0', ...) when it is a hardware scenario, from the training stream."""
    if not n_draws or not is_hardware(sc):
        return [sc], (label,)
    draws = draws_around(sc, jax.random.fold_in(jax.random.key(seed), TRAIN_SALT), n_draws)
    return [sc] + unstack(draws, n_draws), (label,) + tuple(f"hw{i}" for i in range(n_draws))


def validation_around(sc, seed: int, n: int):
    """(batched Scenario, noise key) of `validation_draws`' stream, drawn around scenario sc
    (`draws_around`, its bandwidth held as the default validation holds S1-hw's)."""
    k = jax.random.fold_in(jax.random.key(seed), VALIDATE_SALT)
    return draws_around(sc, jax.random.fold_in(k, 0), n, bandwidth=False), jax.random.fold_in(k, 1)


def training(nominal, seed: int, draws: int = 0, corners: bool = False, label: str | None = None) -> tuple[list, tuple]:
    """(scenarios, names) trained on: the named scenarios `nominal` (names) plus `draws` hardware
    training draws, or one Scenario `nominal` (a scenario file's, named `label`) plus `draws`
    draws around it (`training_around`); with `corners`, the training corner (`corner`) of each
    nominal scenario last. Named scenarios stay names where nothing is added."""
    if isinstance(nominal, Scenario):  # a scenario file's scenario (a NamedTuple: a tuple too)
        scs, names = training_around(nominal, seed, draws, label)
        return (scs + [corner(nominal)], names + (f"{label}-corner",)) if corners else (scs, names)
    names = list(nominal)
    scs = [dj.scenario(s) for s in names] if draws or corners else names
    if draws:
        drawn, dnames = training_set("hw", seed, draws)
        scs, names = scs + drawn[2:], names + list(dnames[2:])
    if corners:
        scs, names = scs + [corner(dj.scenario(s)) for s in nominal], names + [f"{s}-corner" for s in nominal]
    return scs, tuple(names)
