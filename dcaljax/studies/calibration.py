"""The model calibration's objective (no files, no arguments; `python -m tune.calibrate` runs the
search): the model parameters the paper does not print, its discrete readings, our Table 3 at a
batch of points, and the mean squared log ratio of our 12 Table 3 numbers (RMSE_Tc, RMSE_J; S1,
S2; the three laws) to the paper's, a diverged run counting as DIVERGED_RATIO; the adaptive-RISE
adaptation law is chosen per point as the best of its options (dcaljax/sim/controllers/arise_r.py)."""

from __future__ import annotations

import dataclasses
import itertools
import math
from functools import lru_cache
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax.sim import controllers as ctl
from dcaljax.model.dynamics import cartesian_regressor, mass_matrix
from dcaljax.sim.metrics import summary_rmse
from dcaljax.studies.paper import PAPER  # Table 3 of the paper: RMSE_Tc (mm) and RMSE_J (deg), (S1, S2)
from dcaljax.model.trajectory import default_horizon

LAWS = ctl.PAPER_LAWS
SCENARIOS = ("S1", "S2")
DIVERGED_RATIO = 100.0  # a diverged run counts as 100 x the paper's value in the loss
A_MAX = {s: float(dj.scenario(s).a_max) for s in SCENARIOS}  # m/s^2, concrete (the task's static timing)
TRAIN_SEED, EVAL_SEED0 = 0, 1000  # calibration noise key; held-out keys EVAL_SEED0, +1, ... (dcaljax.studies.paper)


@dataclasses.dataclass(frozen=True)
class Param:
    """A continuous model parameter searched in [lo, hi] (in log space when `log`)."""

    name: str
    lo: float
    hi: float
    log: bool
    doc: str

    def value(self, u):
        """u in [0, 1] -> the parameter."""
        if self.log:
            return jnp.exp(math.log(self.lo) + u * (math.log(self.hi) - math.log(self.lo)))
        return self.lo + u * (self.hi - self.lo)

    def unit(self, v):
        if self.log:
            return (math.log(v) - math.log(self.lo)) / (math.log(self.hi) - math.log(self.lo))
        return (v - self.lo) / (self.hi - self.lo)


# Admissible bounds, fixed before fitting (docs/RESULTS.md section 8 gives the reasons).
PARAMS = (
    Param("R", 0.20, 0.40, False, "base radius (m): a Quattro-size base for L = 0.4 m; every corner reaches the task"),
    Param("r", 0.05, 0.15, False, "platform attachment radius (m)"),
    Param("i_ip", 0.005, 0.10, True, "platform inertia for psi (kg m^2): m_n (3-13 cm)^2"),
    Param("noise_std", 1e-6, 1e-4, True, "white joint-position noise std (rad): 22- to 16-bit encoder counts"),
    Param("vel_tau", 0.0, 2e-3, False, "time constant of the velocity low-pass filter (s): 0 to 5 samples"),
    Param("eps", 0.005, 0.1, True, "width of the smooth sign tanh(x/eps) of RISE and RDCAL-AG (rad/s)"),
)
NAMES = tuple(p.name for p in PARAMS)
DEFAULT = {"R": 0.30, "r": 0.10, "i_ip": 0.03, "noise_std": 1e-5, "vel_tau": 0.0, "eps": ctl.EPS_SIGN}

# Discrete readings: numeric ones are vmapped, the adaptation-law ones name controllers.
N_GEAR = 20.0
I_ACT_SIDE = {"joint": 1.0, "motor": N_GEAR**2}  # Table 1's I_act at the joint, or the rotor's behind N
I_ARM_SIGN = {"+10 %": 0.10, "-10 %": -0.10}  # the controller's I_arm 10 % above / below the plant's
TORQUE_LIMIT = {"unclipped": 0.0, "clipped": 1.0}  # N tau_max joint side, as in MODEL.md
UNITS = {"kg": "", "normalised": "_nrm"}  # eq. (4) as printed / K on a normalised regressor
RISE = {"e2": "arise", "r": "arise_r", "dr": "arise_rd"}  # dcaljax/sim/controllers/arise.py, arise_r.py


class Reading(NamedTuple):
    """A discrete model reading: I_act side, I_arm error sign, torque limit, adaptation-law units."""

    i_act: str
    i_arm: str
    limit: str
    units: str


def readings():
    return [Reading(*c) for c in itertools.product(I_ACT_SIDE, I_ARM_SIGN, TORQUE_LIMIT, UNITS)]


def controller(law: str, units: str, rise: str = "e2") -> str:
    """The controller name that simulates `law` under the adaptation-law reading."""
    base = RISE[rise] if law == "arise" else law
    return base + UNITS[units]


def params(u) -> dict:
    """u (..., 6) in [0, 1] -> {name: value}."""
    u = jnp.asarray(u)
    return {p.name: p.value(u[..., i]) for i, p in enumerate(PARAMS)}


def unit(values: dict) -> np.ndarray:
    return np.array([p.unit(values[p.name]) for p in PARAMS])


def numeric(reading: Reading) -> np.ndarray:
    """The numeric part of a reading: [I_act factor, I_arm error, saturate] (traced in batches)."""
    return np.array([I_ACT_SIDE[reading.i_act], I_ARM_SIGN[reading.i_arm], TORQUE_LIMIT[reading.limit]])


def model(values: dict, reading):
    """(robot, {"S1", "S2": scenario}, eps) of one parameter point; `reading` a Reading or its
    `numeric` array (values and the array may be traced)."""
    d = numeric(reading) if isinstance(reading, Reading) else reading
    base = dj.T3KR()
    robot = base.replace(R=values["R"], r=values["r"], i_ip=values["i_ip"], I_act=base.I_act * d[0], gear_ratio=N_GEAR)
    scen = {
        s: dj.scenario(s, noise_std=values["noise_std"], vel_tau=values["vel_tau"], I_arm_error=d[1])._replace(
            saturate=jnp.asarray(d[2], jnp.result_type(float))
        )
        for s in SCENARIOS
    }
    return robot, scen, values["eps"]


def gains(name: str, eps):
    g = ctl.paper_gains(name)
    if "eps" in g:
        g["eps"] = eps
    return g


@lru_cache(maxsize=64)
def _batch(name: str, scen: str, n_steps: int):
    """jit: U (P, 6), D (P, 3) numeric readings, keys (S,) -> (tc, j, diverged) (P, S) for controller `name`."""
    a_max = A_MAX[scen]

    def one(u, d, key):
        robot, sc, eps = model(params(u), d)
        task = dj.pick_and_throw(a_max, robot, n_steps=n_steps)
        out = dj.simulate(robot, name, gains(name, eps), sc[scen], key, task, record=False)
        tc, j = summary_rmse(out.summary)
        return tc, j, out.diverged

    return jax.jit(jax.vmap(jax.vmap(one, (None, None, 0)), (0, 0, None)))


class Stopped(Exception):
    """should_stop() turned true between two batches of `table3`: the table was not finished."""


def table3(U, reading, keys, n_steps: int, rise=tuple(RISE), should_stop=None) -> dict:
    """Our Table 3 at each point of U (P, 6): {controller: array (P, 2 scenarios, 2 indices)}
    (RMSE_Tc mm, RMSE_J deg; mean over keys; NaN where any key diverged), for DCAL,
    RDCAL-AG and every RISE option in `rise`. `reading`: one Reading, or a list of P readings
    sharing the adaptation-law units (one point each). should_stop(): polled before each of the
    (controller, scenario) batches (each a compilation and a batched run); once true, Stopped."""
    U = jnp.atleast_2d(jnp.asarray(U))
    rds = reading if isinstance(reading, list) else [reading] * U.shape[0]
    if len({r.units for r in rds}) != 1 or len(rds) != U.shape[0]:
        raise ValueError("table3: one reading per point, all with the same adaptation-law units")
    reading = rds[0]
    D = jnp.asarray(np.stack([numeric(r) for r in rds]))
    out = {}
    names = [controller("dcal", reading.units), controller("rdcal_ag", reading.units)]
    names += [controller("arise", reading.units, r) for r in rise]
    for name in names:
        cells = []
        for s in SCENARIOS:
            if should_stop is not None and should_stop():
                raise Stopped(f"stopped before {name} on {s}")
            tc, j, div = (np.asarray(a) for a in _batch(name, s, n_steps)(U, D, keys))
            bad = div.any(1) | ~np.isfinite(tc).all(1)
            cells.append(np.where(bad[:, None], np.nan, np.stack([tc.mean(1), j.mean(1)], -1)))
        out[name] = np.stack(cells, 1)
    return out


def paper_table() -> np.ndarray:
    """The paper's Table 3 as (3 laws, 2 scenarios, 2 indices)."""
    return np.array([[[PAPER[law]["tc"][s], PAPER[law]["j"][s]] for s in range(2)] for law in LAWS])


def log_ratio(ours, paper):
    """log(ours / paper), a diverged (NaN) cell counted as log(DIVERGED_RATIO)."""
    r = np.log(np.where(np.isfinite(ours), ours, 1.0) / paper)
    return np.where(np.isfinite(ours), r, math.log(DIVERGED_RATIO))


def score(tab: dict, reading: Reading, rise=tuple(RISE)):
    """Loss (P,) = mean over the 12 cells of log-ratio^2, with each point's best RISE option;
    returns (loss, index of that option in `rise`, the (P, 3, 2, 2) table used)."""
    P = paper_table()
    d = log_ratio(tab[controller("dcal", reading.units)], P[0])
    a = log_ratio(tab[controller("rdcal_ag", reading.units)], P[2])
    rs = np.stack([log_ratio(tab[controller("arise", reading.units, r)], P[1]) for r in rise])  # (R, P, 2, 2)
    rsum = np.sum(rs**2, (2, 3))
    best = np.argmin(rsum, 0)
    loss = (np.sum(d**2, (1, 2)) + np.sum(a**2, (1, 2)) + rsum[best, np.arange(len(best))]) / 12
    rise_tab = np.stack([tab[controller("arise", reading.units, r)] for r in rise])[best, np.arange(len(best))]
    full = np.stack([tab[controller("dcal", reading.units)], rise_tab, tab[controller("rdcal_ag", reading.units)]], 1)
    return loss, best, full


def objective(u, reading: Reading, rise: str, keys, n_steps: int, laws=LAWS, scenarios=SCENARIOS):
    """The calibration loss at one point u (6,) as a differentiable JAX function (for a fixed
    reading and RISE option; divergence is not masked, so use it where the loss is smooth):
    mean over the chosen cells of log(ours / paper)^2."""
    robot, sc, eps = model(params(u), reading)
    P, terms = paper_table(), []
    for li, law in enumerate(LAWS):
        if law not in laws:
            continue
        name = controller(law, reading.units, rise)
        for si, s in enumerate(SCENARIOS):
            if s not in scenarios:
                continue
            task = dj.pick_and_throw(A_MAX[s], robot, n_steps=n_steps)
            sm = jax.vmap(
                lambda k, name=name, s=s, task=task: (
                    dj.simulate(robot, name, gains(name, eps), sc[s], k, task, record=False).summary
                )
            )(keys)
            tc_k, j_k = summary_rmse(sm)  # per key; pooled over the keys below
            tc, j = jnp.sqrt(jnp.mean(tc_k**2)), jnp.sqrt(jnp.mean(j_k**2))
            terms += [jnp.log(tc / P[li, si, 0]) ** 2, jnp.log(j / P[li, si, 1]) ** 2]
    return sum(terms) / len(terms)


def ordering(full) -> np.ndarray:
    """(..., 2, 2) booleans: RDCAL-AG < RISE < DCAL in each (scenario, index) of a (..., 3, 2, 2) table."""
    d, r, a = full[..., 0, :, :], full[..., 1, :, :], full[..., 2, :, :]
    return (a < r) & (r < d)


def routh(robot, reading: Reading, law="dcal"):
    """Frozen-time Routh-Hurwitz bound on K of the m_hat-s loop along both scenarios' reference
    (benchmarks/adaptation_mode.py), for DCAL: the fraction of task samples where Table 2's K
    exceeds K_max, and the lower bound m_eff >= I_arm against Lambda_v / lambda."""
    g = ctl.paper_gains(law)
    c, lam, kp = g["Lambda_v"], g["lam"], g["Lambda_p"]
    out = {"I_arm": float(robot.I_arm), "Lambda_v_over_lambda": c / lam}
    for s in SCENARIOS:
        task = dj.pick_and_throw(A_MAX[s], robot, n_steps=default_horizon())
        m = np.asarray(task.mask) > 0
        W = np.asarray(jax.vmap(lambda x, a: cartesian_regressor(robot, x, a))(task.X, task.Xdd))[m]
        M = np.asarray(jax.vmap(lambda q: mass_matrix(robot, q, robot.m_ip0))(task.q))[m]
        w2 = np.sum(W * W, 1)
        m_eff = np.einsum("ni,nij,nj->n", W, M, W) / w2
        kw2 = g["K"] * w2 / (1 + w2) if reading.units == "normalised" else g["K"] * w2  # K |W|^2 of the law
        slack = m_eff * lam - c
        unstable = (slack > 0) & (kw2 * slack >= c * (c * lam + kp))
        out[s] = {
            "m_eff_min": float(m_eff.min()),
            "time_K_above_K_max": float(unstable.mean()),
            "K_max_median": float(
                np.median(
                    np.where(slack > 0, c * (c * lam + kp) / np.where(slack > 0, slack, 1) / (kw2 / g["K"]), np.inf)
                )
            ),
        }
    return out


def iarm_floor(robot, reading, law: str, key, i_arm_error=None):
    """RMSE_Tc (S1, S2) in mm of `law` (a controller name, Table 2 gains, K = 0) with the mass
    known exactly and no payload: what the 10 % I_arm error alone leaves with Table 2's feedback."""
    d = numeric(reading) if isinstance(reading, Reading) else np.asarray(reading)
    err = d[1] if i_arm_error is None else i_arm_error
    out = []
    for s in SCENARIOS:
        sc = dj.scenario(s, payloads=np.zeros(8), m_hat0=robot.m_ip0, I_arm_error=float(err))
        r = dj.simulate(robot, law, {**ctl.paper_gains(law), "K": 0.0}, sc, key, record=False)
        out.append(float(dj.rmse_cartesian(r)))
    return out


class Table3Loss:
    """The loss as an objective of tune/methods (CMA-ES): `batch_loss(U)` scores U (P, 6), each point
    with its best RISE option, one row per batch in `records` (best point and its RISE option,
    median, ordered cells); `loss(u)` scores u in a batch of `popsize` (one compiled shape).
    should_stop: passed to `table3` (a batch stopped half-way raises Stopped, records unchanged)."""

    names = ("table3",)

    def __init__(self, reading: Reading, keys, n_steps: int, popsize: int, should_stop=None):
        self.reading, self.keys, self.n_steps, self.popsize = reading, keys, n_steps, popsize
        self.records, self.start, self.should_stop = [], None, should_stop

    def _score(self, U):
        return score(table3(U, self.reading, self.keys, self.n_steps, should_stop=self.should_stop), self.reading)

    def loss(self, u):
        loss, ri, _ = self._score(np.tile(np.asarray(u, float), (self.popsize, 1)))
        self.start = {"u": np.asarray(u, float).tolist(), "loss": float(loss[0]), "rise": list(RISE)[ri[0]]}
        return float(loss[0]), {}

    def batch_loss(self, U):
        U = np.asarray(U, float)
        loss, ri, full = self._score(U)
        i = int(np.argmin(loss))
        n_ord = ordering(full).sum((1, 2))  # cells (of 4) where RDCAL-AG < RISE < DCAL
        dc = full[:, 0, :, 0]
        self.records.append(
            {
                "generation": len(self.records),
                "best": float(loss[i]),
                "u": U[i].tolist(),
                "rise": list(RISE)[ri[i]],
                "median": float(np.median(loss)),
                "ordered_cells_max": int(n_ord.max()),
                "ordered_cells": n_ord.tolist(),
                "dcal_tc_min_mm": float(np.nanmin(dc)) if np.isfinite(dc).any() else None,
            }
        )
        return loss

    def rise_of(self, u) -> str:
        """The RISE option scored best at point u (one of the recorded best points)."""
        u = list(u)
        return next(r["rise"] for r in [self.start, *self.records] if r is not None and r["u"] == u)


class SmoothLoss:
    """`objective` at one reading and RISE option for tune/methods: (loss, forward-mode gradient, {})."""

    names = ("table3",)

    def __init__(self, reading: Reading, rise: str, keys, n_steps: int):
        f = jax.jit(lambda u: objective(u, reading, rise, keys, n_steps))
        self._vg = jax.jit(lambda u: (f(u), jax.jacfwd(f)(u)))

    def value_and_grad(self, mode="forward"):
        return lambda u: (*self._vg(jnp.asarray(u)), {})
