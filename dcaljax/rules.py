"""Domain rules of the library's pytrees (Scenario, gains, T3KR): one table per pytree behind both
the raising check of concrete values (`first_broken`, then a ValueError with the rule's message)
and the traced mask (`broken`) that flags a run as diverged under jit instead of computing it.

A rule is `Rule(bad, what)`: bad(xp, a) the boolean array of refused values (xp: numpy or
jax.numpy), `what` the message's clause ("must be non-negative").
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax.numpy as jnp
import numpy as np


class Rule(NamedTuple):
    bad: Callable
    what: str


NOT_NAN = Rule(lambda xp, a: xp.isnan(a), "is not finite")
FINITE = Rule(lambda xp, a: ~xp.isfinite(a), "is not finite")
NON_NEGATIVE = Rule(lambda xp, a: a < 0, "must be non-negative")
POSITIVE = Rule(lambda xp, a: a <= 0, "must be positive")
WHOLE = Rule(lambda xp, a: a != xp.round(a), "must be a whole number")


def one_of(values, what) -> Rule:
    """The values must be among `values`."""
    return Rule(lambda xp, a: ~xp.isin(a, xp.asarray(values, a.dtype)), what)


def first_broken(rules, a) -> Rule | None:
    """The first rule the concrete array a breaks (None: none)."""
    a = np.asarray(a, float)
    return next((r for r in rules if np.any(r.bad(np, a))), None)


def broken(rules, a):
    """Traced: True where a (jax array) breaks any rule."""
    a = jnp.asarray(a)
    return jnp.any(jnp.stack([jnp.any(r.bad(jnp, a)) for r in rules])) if rules else jnp.zeros((), bool)
