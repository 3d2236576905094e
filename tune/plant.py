"""The scenario families the tuner trains and validates on.

    plant "hw" (default): S1-hw and S2-hw nominal, plus `n_draws` training draws of the hardware
        Monte Carlo (`dcaljax.montecarlo.sample_scenarios(hw=True)`: delay 0-2 samples, joint
        stiffness +-30 %, and section 6's payloads, a_max, I_arm error, noise and Gamma_d), with
        the current loop's bandwidth drawn too (TRAIN_RANGES).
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
from dcaljax.montecarlo import sample_scenarios
from dcaljax.scenarios import DELAY_MAX, HW_FIELDS, HW_OFF, SENSING_FIELDS

from .validate import k01

PLANTS = ("hw", "rigid")
NOMINAL = {"hw": ("S1-hw", "S2-hw"), "rigid": ("S1", "S2")}
TRAIN_RANGES = {"torque_bw_hz": (700.0, 1300.0)}  # Hz: S1-hw's 1 kHz current loop +- 30 %
N_DRAWS = 6  # default training draws besides the two nominal scenarios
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
    draws = sample_scenarios(jax.random.fold_in(jax.random.key(seed), TRAIN_SALT), n_draws, hw=True, **TRAIN_RANGES)
    return [dj.scenario(s) for s in nominal] + unstack(draws, n_draws), tuple(nominal) + tuple(
        f"hw{i}" for i in range(n_draws)
    )


def validation_draws(seed: int, n: int, **ranges):
    """(batched Scenario of n held-out hardware draws, noise key): the Monte Carlo's default
    hardware ranges (`sample_scenarios(hw=True)`), a stream training never uses."""
    k = jax.random.fold_in(jax.random.key(seed), VALIDATE_SALT)
    return sample_scenarios(jax.random.fold_in(k, 0), n, hw=True, **ranges), jax.random.fold_in(k, 1)


def is_hardware(sc) -> bool:
    """Whether Scenario sc has a hardware field (a two-mass, delayed... plant)."""
    return any(getattr(sc, f) is not None for f in HW_FIELDS)


def draws_around(sc, key, n: int, bandwidth: bool = True):
    """n hardware Monte Carlo draws (`sample_scenarios(hw=True)`, batched) centred on scenario sc's
    hardware fields: joint stiffness +-30 % and delay +-1 sample (within 0..DELAY_MAX) about sc's,
    the current loop's bandwidth +-30 % about sc's when `bandwidth` (and finite), sc's encoder,
    joint damping, rotor reading and sensing; a field sc lacks takes the ideal plant's value (HW_OFF). The
    other fields (payloads, a_max, I_arm error, noise, Gamma_d) are the usual draws."""
    hw = {f: (HW_OFF[f] if getattr(sc, f) is None else float(np.asarray(getattr(sc, f)))) for f in HW_FIELDS}
    d = round(hw["delay_steps"])
    ranges = {"delay_steps": (max(0, d - 1), min(DELAY_MAX, d + 1))}
    k, bw = hw["joint_stiffness"], hw["torque_bw_hz"]
    if np.isfinite(k):
        ranges["joint_stiffness"] = (0.7 * k, 1.3 * k)
    if bandwidth and np.isfinite(bw):
        ranges["torque_bw_hz"] = (0.7 * bw, 1.3 * bw)
    out = sample_scenarios(key, n, hw=True, **ranges)
    fixed = {f: v for f, v in hw.items() if f not in ranges}
    rep = {f: jnp.full((n,), v, dtype=getattr(out, f).dtype) for f, v in fixed.items()}
    rep.update(
        {
            f: jnp.broadcast_to(jnp.asarray(getattr(sc, f)), (n,) + np.shape(getattr(sc, f)))
            for f in SENSING_FIELDS
            if getattr(sc, f) is not None
        }
    )  # its sensing, as it is
    return out._replace(**rep)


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
