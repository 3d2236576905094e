"""Stability margins of gains beyond the training ranges, found by bisection.

    m = margins(robot, law, gains)   {"delay": samples, "stiffness": ratio, "alpha_lo", "alpha_hi"}

On S1-hw and S2-hw (n_keys noise keys each, the full task), with one change at a time:
    delay      the largest computation delay (whole samples, from the nominal scenarios': S1-hw's 1)
               with no run diverged
    stiffness  the lowest joint-stiffness ratio k / k_nominal that stays stable
    alpha      the interval [alpha_lo, alpha_hi] of a common scale on every feedback gain
               (FEEDBACK: the gains that multiply a tracking error in the torque) that stays stable
Each is a bisection on a predicate assumed monotone (stable on one side of one threshold);
the reported value is the last stable probe, within `tol` (relative for the scales).
"""

from __future__ import annotations

import math

import jax
import numpy as np

import dcaljax as dj
from dcaljax.sim.scenarios import DELAY_MAX, stack

from .validation import held_out

NOT_FEEDBACK = ("lam", "K", "eps")  # a filter slope, the adaptation gain, the sign's width
KEY = 1000  # noise keys fold_in(key(KEY), i), as the held-out seeds of section 7


def bisect(stable, good: float, bad: float, tol: float, log: bool = False) -> float:
    """The last stable value between good (stable) and bad (unstable), to within tol (in log space
    if log: a relative tolerance). stable(x) -> bool, assumed monotone between the two."""
    f, finv = (math.log, math.exp) if log else ((lambda x: x), (lambda x: x))
    a, b = f(good), f(bad)
    while abs(b - a) > tol:
        m = 0.5 * (a + b)
        a, b = (m, b) if stable(finv(m)) else (a, m)
    return finv(a)


def bisect_int(stable, good: int, bad: int) -> int:
    """The largest stable integer between good (stable) and bad (unstable, bad > good)."""
    while bad - good > 1:
        m = (good + bad) // 2
        good, bad = (m, bad) if stable(m) else (good, m)
    return good


def feedback_names(controller: str) -> tuple:
    return tuple(k for k in dj.sim.controllers.gain_names(controller) if k not in NOT_FEEDBACK)


def _probe(robot, controller, gains, schedule, n_keys, nominal, n_steps=None):
    """stable(alpha, **changes): no run of the nominal scenarios x n_keys noise keys diverges, with
    every feedback gain x alpha and each scenario field k replaced by changes[k](old value)."""
    fb = feedback_names(controller)

    def stable(alpha=1.0, **changes):
        g = {k: (alpha * np.asarray(v, float) if k in fb else v) for k, v in gains.items()}
        scs = stack(
            [
                s._replace(
                    **{k: np.asarray(f(getattr(s, k)), np.asarray(getattr(s, k)).dtype) for k, f in changes.items()}
                )
                for s in nominal
                for _ in range(n_keys)
            ]
        )
        runs = held_out(
            robot, controller, g, scs, jax.random.key(KEY), schedule=schedule, substeps=substeps, n_steps=n_steps
        )
        return not bool(np.any(runs["diverged"]))

    substeps = dj.sim.plant.substeps_for(robot, stack(nominal))
    return stable


def margins(
    robot,
    controller: str,
    gains: dict,
    *,
    schedule: str | None = None,
    n_keys: int = 2,
    scenarios=("S1-hw", "S2-hw"),
    tol: float = 0.02,
    alpha_range: float = 16.0,
    n_steps: int | None = None,
    log=None,
) -> dict:
    """The margins of `gains` (module doc): delay (int; DELAY_MAX when stable up to the buffer),
    stiffness (ratio; its lowest probe 0.05 when stable there), alpha_lo, alpha_hi (bounded by
    1/alpha_range, alpha_range), and `stable_nominal`; all None where the nominal plant is not.
    n_steps: the task's first samples only (tests); default the full task."""
    nominal = [dj.scenario(s) if isinstance(s, str) else s for s in scenarios]
    stable = _probe(robot, controller, gains, schedule, n_keys, nominal, n_steps)
    say = log or (lambda s: None)
    out = dict(stable_nominal=stable(), delay=None, stiffness=None, alpha_lo=None, alpha_hi=None)
    if not out["stable_nominal"]:
        return out
    d0 = int(np.asarray(nominal[0].delay_steps))
    delay = lambda d: stable(delay_steps=lambda _: d)
    out["delay"] = DELAY_MAX if delay(DELAY_MAX) else bisect_int(delay, d0, DELAY_MAX)
    say(f"margin: delay {out['delay']} samples")
    ratio = lambda r: lambda k: r * k
    lo = 0.05
    out["stiffness"] = (
        lo if stable(joint_stiffness=ratio(lo)) else bisect(lambda r: stable(joint_stiffness=ratio(r)), 1.0, lo, tol)
    )
    say(f"margin: stiffness x {out['stiffness']:.3f}")
    hi_ok, lo_ok = stable(alpha=alpha_range), stable(alpha=1 / alpha_range)
    out["alpha_hi"] = alpha_range if hi_ok else bisect(lambda a: stable(alpha=a), 1.0, alpha_range, tol, log=True)
    out["alpha_lo"] = (
        1 / alpha_range if lo_ok else bisect(lambda a: stable(alpha=a), 1.0, 1 / alpha_range, tol, log=True)
    )
    say(f"margin: feedback gains x [{out['alpha_lo']:.3f}, {out['alpha_hi']:.3f}]")
    return out
