"""Control laws: DCAL (eq. 12), RDCAL-AG (eq. 13), adaptive RISE (eq. 14), DCAL + sliding (Fig. 11)."""

from __future__ import annotations


import jax
import jax.numpy as jnp
import numpy as np

from . import arise, arise_r, dcal, dcal_sliding, deflection, normalised, rdcal_ag
from ...rules import FINITE, NON_NEGATIVE, NOT_NAN, POSITIVE, broken, first_broken
from .base import Controller, Meas, Model, Ref, sgn

_LAWS = {
    "dcal": dcal,
    "arise": arise,
    "rdcal_ag": rdcal_ag,
    "dcal_sliding": dcal_sliding,
    **arise_r.VARIANTS,
    **normalised.VARIANTS,
}  # adaptation-law options (docs/MODEL.md)
_LAWS.update({f"{n}_defl": deflection.wrap(m) for n, m in list(_LAWS.items())})  # deflection feedforward
NAMES = tuple(_LAWS)
PAPER_LAWS = ("dcal", "arise", "rdcal_ag")  # the paper's three laws (Table 3)
PAPER = (*PAPER_LAWS, "dcal_sliding")  # and the Fig. 11 ablation

POSITIVE_GAINS = ("eps", "k_hat")  # gains that must be > 0 (the others >= 0)
INF_OK = ("k_hat",)  # gains that may be inf (k_hat = inf: no deflection feedforward)
EPS_SIGN = 0.05  # width of the smooth sign tanh(x/eps), in the units of e_v (rad/s); docs/MODEL.md

# Table 2 of the paper (SI units: N m/rad, N m s/rad, 1/s, kg/(N m s)...). beta of the
# Fig. 11 ablation is RDCAL-AG's, since the paper does not print it.
_TABLE2 = {
    "dcal": {"Lambda_p": 1135.0, "Lambda_v": 22.7, "lam": 100.0, "sigma": 4.5e6, "K": 200.0},
    "arise": {"alpha1": 150.0, "alpha2": 0.3, "Ks": 22.0, "beta": 2.5, "K": 180.0, "eps": EPS_SIGN},
    "rdcal_ag": {
        "Lambda_pm": 1135.0,
        "Lambda_p_bar": 4e7,
        "Lambda_vm": 22.7,
        "Lambda_v_bar": 105.0,
        "lam": 100.0,
        "sigma": 4.5e6,
        "K": 300.0,
        "beta": 2.5,
        "eps": EPS_SIGN,
    },
    "dcal_sliding": {
        "Lambda_p": 1135.0,
        "Lambda_v": 22.7,
        "lam": 100.0,
        "sigma": 4.5e6,
        "K": 200.0,
        "beta": 2.5,
        "eps": EPS_SIGN,
    },
}
# The adaptation-law options (docs/MODEL.md) keep the gains of the law they vary.
_TABLE2.update(
    {
        n: _TABLE2["arise" if n.startswith("arise") else n[: -len("_nrm")]]
        for n in (*arise_r.VARIANTS, *normalised.VARIANTS)
    }
)
_TABLE2.update({f"{n}_defl": {**g, "k_hat": deflection.K_HAT0} for n, g in list(_TABLE2.items())})


def check_name(name: str) -> str:
    if name not in _LAWS:
        raise ValueError(f"unknown controller {name!r}; choose one of {', '.join(NAMES)}")
    return name


def gain_names(name: str) -> tuple[str, ...]:
    return _LAWS[check_name(name)].GAINS


def paper_gains(name: str) -> dict:
    """Table 2's gains of law `name` ("dcal", "arise", "rdcal_ag", "dcal_sliding") as a dict pytree."""
    return dict(_TABLE2[check_name(name)])


def validate_gains(name: str, gains, phases: int = 1) -> dict:
    """Check that `gains` has exactly the law's keys, each a real number: a scalar or a per-joint
    array of shape (4,) (never a bool or a string), finite (k_hat may be inf) and non-negative,
    eps and k_hat positive (when concrete;
    a tracer's shape and dtype are checked too). phases > 1 (a gain schedule of `simulate`):
    each gain has a leading axis of that length, (phases,) or (phases, 4). ValueError naming the
    gain otherwise."""
    names = gain_names(name)
    if not isinstance(gains, dict):
        raise ValueError(f"gains for {name} must be a dict of {names}, got {type(gains).__name__}")
    missing = [k for k in names if k not in gains]
    extra = [k for k in gains if k not in names]
    if missing:
        raise ValueError(f"gains for {name} miss {', '.join(missing)}")
    if extra:
        raise ValueError(f"gains for {name} have unknown key(s) {', '.join(extra)} (expected {', '.join(names)})")
    for k in names:
        v = gains[k]
        kind = np.dtype(v.dtype).kind if hasattr(v, "dtype") else None
        if (
            isinstance(v, (bool, np.bool_))
            or kind == "b"
            or (kind is None and not isinstance(v, (int, float, list, tuple, np.number)))
            or kind not in (None, "i", "u", "f")
        ):
            raise ValueError(f"gain {k} of {name} must be a real number, got {v!r}")
        lead = (phases,) if phases > 1 else ()
        if np.shape(v) not in (lead, lead + (4,)):
            what = (
                f"an array of shape ({phases},) or ({phases}, 4), one value per phase of the schedule"
                if phases > 1
                else "a scalar or a per-joint array of shape (4,)"
            )
            hint = (
                "; gains of a schedule need simulate(..., schedule=...)"
                if phases == 1 and np.ndim(v) and np.shape(v)[0] != 4
                else ""
            )
            raise ValueError(f"gain {k} of {name} must be {what}, got shape {np.shape(v)}{hint}")
        if isinstance(v, jax.core.Tracer):
            continue
        try:
            a = np.asarray(v, float)
        except (TypeError, ValueError, OverflowError):  # strings in a list, an int too large for a float
            raise ValueError(f"gain {k} of {name} must be a real number, got {v!r}") from None
        if isinstance(v, (list, tuple)) and any(isinstance(x, (bool, np.bool_, str)) for x in v):
            raise ValueError(f"gain {k} of {name} must be a real number, got {v!r}")
        rule = first_broken(gain_rules(k), a)
        if rule is not None:
            raise ValueError(f"gain {k} of {name} {rule.what}, got {v!r}")
    return gains


def gain_rules(k: str) -> tuple:
    """The domain of gain k (`rules.Rule`s): finite (k_hat may be inf), non-negative, eps and k_hat
    positive; behind both `validate_gains` and `gains_out_of_domain`."""
    return (NOT_NAN if k in INF_OK else FINITE, NON_NEGATIVE) + ((POSITIVE,) if k in POSITIVE_GAINS else ())


def gains_out_of_domain(gains: dict):
    """The jitted path's `validate_gains` (the same `gain_rules`): True where a gain is outside its
    domain, so that `simulate` flags the run as diverged instead of returning a plausible number."""
    bad = [broken(gain_rules(k), v) for k, v in gains.items()]
    return jnp.any(jnp.stack(bad)) if bad else jnp.zeros((), bool)


def get(name: str, exact_sign: bool = False) -> Controller:
    """The (init, step, log) triple of law `name`; `exact_sign` uses sgn instead of tanh(x/eps)."""
    return _LAWS[check_name(name)].make(exact_sign)


__all__ = [
    "Controller",
    "Meas",
    "Model",
    "Ref",
    "sgn",
    "NAMES",
    "paper_gains",
    "validate_gains",
    "get",
    "gain_names",
    "check_name",
    "gains_out_of_domain",
]
