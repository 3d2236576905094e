"""Plant identification from run logs: Levenberg-Marquardt through the differentiable closed loop.

Residuals: measured minus simulated joint positions, r = (q_m,log - q_m,sim(p)) / NOISE_STD over
every sample, q_m,sim from `closed_loop` driven by the log's own law and gains on the log's
task, noise-free and without encoder counts (the log's noise, counts and the loop's response to
its noise stay in r). Closing the loop, not replaying the logged command: a replay carries every
early parameter error to the end of the log (measured: docs/RESULTS.md section 10).
Parameters p (`spec`): payloads, I_arm, viscous and Coulomb friction and tau_dist per joint and,
where the log's plant has them, joint stiffness, damping and current-loop bandwidth; positive
ones on log-parameters, tau_dist in N m, each inside bounds. The delay is enumerated; the noise
level is the residual's white part. Jacobians by forward mode (one tangent per parameter).
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from .. import lm
from .closed_loop import closed_loop, controller_inertia
from ..sim.scenarios import NOISE_STD, Scenario
from ..sim.plant import substeps_for
from ..model.trajectory import pick_and_throw

CI_Z = 1.959963984540054  # 95 % two-sided normal quantile
UNIDENTIFIED_REL = 0.5  # a parameter whose 95 % interval exceeds +-50 % (+-0.5 N m for tau_dist) is not identified
# name: (shape, log-parameter?, lower, upper, start) -- start None: the log's scenario value
PARAMS = {
    "payloads": ((8,), True, 1e-3, 5.0, None),
    "I_arm": ((), True, 0.05, 2.0, None),
    "viscous": ((4,), True, 1e-3, 100.0, 1.0),
    "coulomb": ((4,), True, 1e-3, 100.0, 1.0),
    "tau_dist": ((4,), False, -100.0, 100.0, None),
    "joint_stiffness": ((), True, 1e3, 2e5, None),
    "joint_damping": ((), True, 1e-2, 1e3, None),
    "torque_bw_hz": ((), True, 10.0, 1e5, None),
}
HW_PARAMS = ("joint_stiffness", "joint_damping", "torque_bw_hz")


class Problem(NamedTuple):
    """One log made ready to fit: robot (the log's), controller, gains, sc (the fit's structure:
    no noise, no counts), task, I_hat (the controller's inertia), q_m (N, 4), n_sub."""

    robot: object
    controller: str
    gains: dict
    sc: Scenario
    task: object
    I_hat: object
    q_m: jax.Array
    n_sub: int


def problem(robot, controller, gains, sc: Scenario, q_m, I_hat=None, n_sub=None) -> Problem:
    """The Problem of a log made by `controller` with `gains` and the controller's inertia I_hat
    (None: `controller_inertia(robot, sc)`) under `sc`: its a_max gives the task, the length of q_m
    the horizon; its plant structure (which hardware fields exist, the encoder) the model's."""
    n = int(np.shape(q_m)[0])
    task = pick_and_throw(sc.a_max, robot, n_steps=n)
    fit_sc = sc._replace(
        noise_std=jnp.zeros_like(sc.noise_std),
        encoder_counts=None if sc.encoder_counts is None else jnp.zeros_like(sc.encoder_counts),
    )
    if n_sub is None:  # enough for the stiffest plant the bounds allow
        hi = sc if sc.joint_stiffness is None else sc._replace(joint_stiffness=PARAMS["joint_stiffness"][3])
        n_sub = substeps_for(robot, hi)
    I_hat = controller_inertia(robot, sc) if I_hat is None else I_hat
    return Problem(robot, controller, gains, fit_sc, task, I_hat, jnp.asarray(q_m), n_sub)


def spec(sc: Scenario) -> dict:
    """{name: shape} of the parameters fitted for a plant of `sc`'s structure."""
    return {k: v[0] for k, v in PARAMS.items() if k not in HW_PARAMS or getattr(sc, k) is not None}


def initial(names) -> dict:
    """Start values: the nominal plant (T3KR(), the paper's payloads, `scenarios.hardware()`, no
    disturbance), friction at PARAMS' start (its nominal 0 has no logarithm). Never the log's
    own scenario, which for a simulated log is the answer."""
    from ..model.robot import T3KR
    from ..sim.scenarios import hardware
    from ..model.trajectory import PAYLOADS

    nominal = dict(hardware(), payloads=PAYLOADS, I_arm=T3KR().I_arm, tau_dist=0.0)
    out = {}
    for k in names:
        shape, _, lo, hi, start = PARAMS[k]
        out[k] = np.clip(np.broadcast_to(np.asarray(nominal[k] if start is None else start, float), shape), lo, hi)
    return out


def to_x(p: dict, names) -> np.ndarray:
    """The fit's coordinates: log of positive parameters, tau_dist in N m."""
    return np.concatenate([np.ravel(np.log(p[k]) if PARAMS[k][1] else p[k]) for k in names])


def from_x(x, names) -> dict:
    out, i = {}, 0
    for k in names:
        shape, is_log = PARAMS[k][0], PARAMS[k][1]
        m = int(np.prod(shape))
        v = x[i : i + m].reshape(shape)
        out[k], i = (jnp.exp(v) if is_log else v), i + m
    return out


def bounds(names) -> tuple[np.ndarray, np.ndarray]:
    lo = [np.full(int(np.prod(PARAMS[k][0])), np.log(PARAMS[k][2]) if PARAMS[k][1] else PARAMS[k][2]) for k in names]
    hi = [np.full(int(np.prod(PARAMS[k][0])), np.log(PARAMS[k][3]) if PARAMS[k][1] else PARAMS[k][3]) for k in names]
    return np.concatenate(lo), np.concatenate(hi)


def labels(names) -> list[str]:
    """One label per coordinate: payloads[0], ..., I_arm, viscous[0], ..."""
    return [k if PARAMS[k][0] == () else f"{k}[{i}]" for k in names for i in range(int(np.prod(PARAMS[k][0])))]


def plant(robot, sc: Scenario, p: dict, delay=None):
    """(robot, scenario) of parameters p: the robot's I_r carries I_arm; `sc`'s other fields stay."""
    rb = robot.replace(I_r=p["I_arm"] - robot.I_act - robot.m_f / 2 * robot.L**2) if "I_arm" in p else robot
    fields = {k: v for k, v in p.items() if k != "I_arm"}
    if delay is not None and sc.delay_steps is not None:
        fields["delay_steps"] = jnp.asarray(delay, jnp.int32)
    return rb, sc._replace(**fields)


def simulate_measured(pr: Problem, p: dict, delay=None):
    """q_m (N, 4) the encoder would read (noise-free) on the plant of parameters p."""
    rb, sc = plant(pr.robot, pr.sc, p, delay)
    return closed_loop(rb, pr.controller, pr.gains, sc, jax.random.key(0), pr.task, pr.I_hat, False, pr.n_sub).q_m


def residual_fn(problems, names):
    """(x, delay, q_ms) -> r: every log's (q_m,log - q_m,sim) / NOISE_STD, flattened and
    concatenated; q_ms the logs' measured joints (traced like the delay: one compilation serves
    every candidate delay and every log of the same length)."""

    def r(x, delay, q_ms):
        p = from_x(x, names)
        return (
            jnp.concatenate([jnp.ravel(q - simulate_measured(pr, p, delay)) for pr, q in zip(problems, q_ms)])
            / NOISE_STD
        )

    return r


class Fit(NamedTuple):
    """The best point of a fit: x, cost 0.5 |r|^2, r, Jacobian J at x, iterations, delay, costs."""

    x: np.ndarray
    cost: float
    r: np.ndarray
    J: np.ndarray
    iterations: int
    delay: object
    history: list


class Stopped(Exception):
    """should_stop() turned true between two rollouts of a fit: it ended early, nothing returned."""


def _polled(fn, should_stop):
    """fn, raising Stopped before a call once should_stop() is true (None: never)."""
    if should_stop is None:
        return fn

    def call(x):
        if should_stop():
            raise Stopped("the fit was stopped")
        return fn(x)

    return call


def levenberg_marquardt(f, jac, x0, lo, hi, iters=10, mu=1e-3, tol=1e-4, callback=None, should_stop=None) -> Fit:
    """Projected Levenberg-Marquardt on r = f(x), J = jac(x) inside [lo, hi]: the project's LM step
    (`dcaljax.lm`) with Marquardt's scaling (mu diag(J^T J)), damping raised x4 until the cost
    falls (one rollout per trial), lowered /3 after; stops after `iters` Jacobians, or when a step
    lowers the cost by less than `tol` relatively, or when no damping finds a lower cost.
    callback(i, cost) per Jacobian. should_stop(): polled before every rollout (f) and Jacobian;
    once true, Stopped is raised."""
    f, jac = _polled(f, should_stop), _polled(jac, should_stop)
    x = np.clip(np.asarray(x0, float), lo, hi)
    r = np.asarray(f(x))
    cost = 0.5 * float(r @ r) if np.all(np.isfinite(r)) else np.inf
    hist, it, J = [cost], 0, None
    if not np.isfinite(cost):
        return Fit(x, cost, r, None, 0, None, hist)
    for it in range(1, iters + 1):
        J = np.asarray(jac(x))
        if callback:
            callback(it, cost)
        A, g = J.T @ J, J.T @ r
        improved, rel = False, 0.0
        for _ in range(10):
            xn = np.clip(x + lm.step(g, A, lm.marquardt(A, mu)), lo, hi)
            rn = np.asarray(f(xn))
            cn = 0.5 * float(rn @ rn) if np.all(np.isfinite(rn)) else np.inf
            if cn < cost:
                improved, rel = True, (cost - cn) / cost
                x, r, cost, mu, J = xn, rn, cn, max(mu / 3, 1e-9), None
                break
            mu *= 4
        hist.append(cost)
        if not improved or rel < tol:
            break
    J = np.asarray(jac(x)) if J is None else J
    return Fit(x, cost, r, J, it, None, hist)


def truncated(pr: Problem, n: int) -> Problem:
    """The first n samples of a Problem (the same task, a shorter horizon)."""
    n = min(n, int(pr.q_m.shape[0]))
    task = pick_and_throw(pr.sc.a_max, pr.robot, n_steps=n)
    return pr._replace(task=task, q_m=pr.q_m[:n])


def compiled(problems, names, x0, has_delay, should_stop=None):
    """(f, jac, seconds): (x, delay, q_ms=None) -> r and its forward-mode Jacobian on `problems`'
    logs (or on other measured joints q_ms of the same lengths), compiled ahead of time;
    Stopped between the two compilations once should_stop() is true."""
    t0 = time.perf_counter()
    rf = residual_fn(problems, names)
    d0 = jnp.asarray(0, jnp.int32) if has_delay else None
    q_ms = [pr.q_m for pr in problems]
    fc = jax.jit(rf).lower(jnp.asarray(x0), d0, q_ms).compile()
    _polled(lambda _: None, should_stop)(None)
    jc = jax.jit(jax.jacfwd(rf)).lower(jnp.asarray(x0), d0, q_ms).compile()
    dl = (lambda d: jnp.asarray(d, jnp.int32)) if has_delay else (lambda d: None)
    return (
        (lambda x, d, q=None: fc(jnp.asarray(x), dl(d), q_ms if q is None else q)),
        (lambda x, d, q=None: jc(jnp.asarray(x), dl(d), q_ms if q is None else q)),
        time.perf_counter() - t0,
    )


def _starts(x_start, lo, hi, starts, seed):
    """The nominal start and starts - 1 random draws within +-0.3 of it (fit coordinates)."""
    rng = np.random.default_rng(seed)
    return [x_start] + [np.clip(x_start + rng.uniform(-0.3, 0.3, x_start.shape), lo, hi) for _ in range(starts - 1)]


def _choose_delay(fs, js, delays, points, lo, hi, prefix_iters, cb, should_stop):
    """Stage 1: LM from every start for every candidate delay; ({delay: lowest cost}, best Fit)."""
    profile, best = {}, None
    for d in delays:
        for j, x0 in enumerate(points):
            fit = levenberg_marquardt(
                lambda x, d=d: fs(x, d),
                lambda x, d=d: js(x, d),
                x0,
                lo,
                hi,
                prefix_iters,
                callback=cb(f"delay {d}, start {j + 1}"),
                should_stop=should_stop,
            )
            profile[d] = min(profile.get(d, np.inf), fit.cost)
            if best is None or fit.cost < best.cost:
                best = fit._replace(delay=d)
    return profile, best


def identify(
    problems,
    delays=None,
    starts=2,
    iters=8,
    prefix=800,
    prefix_iters=8,
    seed=0,
    names=None,
    callback=None,
    should_stop=None,
):
    """Fit the plant shared by `problems` (one per log), in two stages. 1: on the first `prefix`
    samples of every log, LM (`prefix_iters` Jacobians) for each candidate delay (`delays`; None:
    0..3 where the plant has one) from each of `starts` points: the nominal plant (`initial`) and
    random draws within +-0.3 of it in the fit's coordinates (seed); the lowest cost picks the
    delay and the start. 2: LM on the whole logs from there (`iters` Jacobians). names: the
    parameters fitted (default `spec`; the others keep the logs' scenario values).
    callback(stage, iteration, cost). should_stop(): polled before every rollout and Jacobian
    (a Ctrl-C flag): once true, `Stopped` is raised within one rollout. ValueError when the
    closed loop is not finite from any start. Returns (Fit, names, {delay: stage-1 cost},
    {"compile_s", "fit_s"})."""
    sc0 = problems[0].sc
    names = list(spec(sc0)) if names is None else list(names)
    lo, hi = bounds(names)
    x_start = to_x(initial(names), names)
    has_delay = sc0.delay_steps is not None
    delays = (list(range(4)) if has_delay else [None]) if delays is None else list(delays)
    cb = (lambda stage: lambda i, c: callback(stage, i, c)) if callback else (lambda stage: None)
    points = _starts(x_start, lo, hi, starts, seed)
    profile, best, times = {}, None, {"compile_s": 0.0, "fit_s": 0.0}
    f, jac, times["compile_s"] = compiled(problems, names, x_start, has_delay, should_stop)
    if len(delays) > 1 or len(points) > 1:
        fs, js, tc = (f, jac, 0.0)
        if prefix < min(int(pr.q_m.shape[0]) for pr in problems):
            fs, js, tc = compiled([truncated(pr, prefix) for pr in problems], names, x_start, has_delay, should_stop)
        times["compile_s"] += tc
        t0 = time.perf_counter()
        profile, best = _choose_delay(fs, js, delays, points, lo, hi, prefix_iters, cb, should_stop)
        times["fit_s"] += time.perf_counter() - t0
    delay = best.delay if best is not None else delays[0]
    t0 = time.perf_counter()
    x0 = x_start if best is None else best.x
    fit = levenberg_marquardt(
        lambda x: f(x, delay),
        lambda x: jac(x, delay),
        x0,
        lo,
        hi,
        iters,
        callback=cb("whole logs"),
        should_stop=should_stop,
    )
    times["fit_s"] += time.perf_counter() - t0
    if not np.isfinite(fit.cost):
        raise ValueError(
            "the simulated closed loop does not stay finite on these logs from any start (the cost is not "
            "finite); check that each header's law, gains and scenario are those of its run"
        )
    return fit._replace(delay=delay if has_delay else None), names, profile, times
