"""Random operating conditions for Monte Carlo studies: the sampling ranges and their draws.

`sample_scenarios` draws payload masses per object, a_max, the I_arm model error, the joint
noise std and the unmodelled disturbance Gamma_d of eq. (1) (viscous and Coulomb friction
plus a constant torque, which the paper names but never simulates) uniformly from `RANGES`;
with hw=True also the hardware plant of S1-hw with its joint stiffness and delay drawn from
`HW_RANGES`. Scenario i depends only on fold_in(key, i).
"""

from __future__ import annotations

import math
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np

from ..checks import positive_int
from ..model.robot import G0
from ..model.trajectory import default_geometry, min_accel_for
from ..precision import check_dtype
from ..sim.scenarios import DELAY_MAX, HW_FIELDS, HW_OFF, SENSING_FIELDS, Scenario, scenario

# Default sampling ranges (lo, hi), each drawn uniformly and independently per run (and per
# object / per joint for the vector fields). Units: kg, G (9.81 m/s^2), relative, rad,
# N m s/rad, N m, N m (joint side, where the limit is gear_ratio * tau_max = 578 N m).
RANGES = {
    "payload": (0.0, 0.4),  # each of the 8 object masses (paper: 0.05-0.2 kg)
    "a_max_g": (4.2, 9.0),  # maximum acceleration of the reference, S1 .. S2
    "I_arm_error": (-0.2, 0.2),  # I_hat = (1 + err) I_arm, both signs (paper: +10 %)
    "noise_std": (0.0, 3e-5),  # white noise on the measured joint positions (nominal 1e-5)
    "viscous": (0.0, 2.0),  # Gamma_d: viscous friction per joint
    "coulomb": (0.0, 5.0),  # Gamma_d: Coulomb friction per joint
    "tau_dist": (-10.0, 10.0),  # Gamma_d: constant torque per joint
}
_NON_NEGATIVE = ("payload", "noise_std", "viscous", "coulomb")
# The hardware plant (opt-in: `sample_scenarios(hw=True)`, CLI --hw): S1-hw's fields (`hw_fixed`)
# with these two drawn per run. One stiffness per run, as the Scenario holds it (the four
# chains are alike); "inf inf" keeps rigid joints with the other effects on.
HW_RANGES = {
    "joint_stiffness": (3.5e4, 6.5e4),  # N m/rad, joint side: S1-hw's 5e4 +- 30 %
    "delay_steps": (0, 2),  # whole control periods, each integer lo..hi equally likely
}
# Hardware fields that stay S1-hw's unless a range is given (drawn from a stream of their own,
# so the default draws do not change): e.g. torque_bw_hz=(700, 1300), the current loop's bandwidth.
HW_OPTIONAL = ("torque_bw_hz",)


# Largest a_max of a study: the rigid-body torque of the P&T reference itself (W_u m + I_arm qdd
# + g M_r cos q, 0.2 kg object) peaks at 490 N m at 15 G and 631 N m at 20 G, past the
# joint-side limit N tau_max = 578 N m.
A_MAX_G_MAX = 20.0


def min_a_max_g() -> float:
    """Smallest a_max (in G) of the default task: below it (4.1958 G) the S-curve cannot reach
    a throw's release speed before its release point, so `pick_and_throw` raises ValueError
    (and gives NaN samples under jit)."""
    geo = default_geometry()
    return float(np.max(min_accel_for(geo.v_release, np.linalg.norm(geo.releases - geo.picks, axis=1)))) / G0


def hw_fixed() -> dict:
    """The hardware fields a hw study holds fixed: those of dj.scenario("S1-hw") not in HW_RANGES."""
    s = scenario("S1-hw")
    return {k: float(getattr(s, k)) for k in HW_FIELDS if k not in HW_RANGES}


def check_ranges(*, hw: bool = False, **ranges) -> dict:
    """Default RANGES (and HW_RANGES with hw) updated with `ranges`; ValueError for an unknown
    name, a hardware range without hw, a non-finite or inverted (lo > hi) range, or one
    outside the physical domain. A scalar v means (v, v). delay_steps comes back as ints."""
    out = dict(RANGES, **(HW_RANGES if hw else {}))
    for name, r in ranges.items():
        if (name in HW_RANGES or name in HW_OPTIONAL) and not hw:
            raise ValueError(f"range {name} belongs to the hardware plant: sample it with hw=True (--hw)")
        if name not in out and name not in HW_OPTIONAL:
            raise ValueError(f"unknown range {name!r}; choose from {', '.join((*RANGES, *HW_RANGES, *HW_OPTIONAL))}")
        lo, hi = (r, r) if np.ndim(r) == 0 else tuple(r)
        lo, hi = float(lo), float(hi)
        rigid = name == "joint_stiffness" and lo == hi == math.inf
        if not rigid and not (math.isfinite(lo) and math.isfinite(hi)):
            raise ValueError(
                f"range {name} must be finite, got ({lo}, {hi})"
                + (" (inf inf: rigid joints)" if name == "joint_stiffness" else "")
            )
        if lo > hi:
            raise ValueError(f"range {name} is inverted: lo = {lo} > hi = {hi}")
        out[name] = (lo, hi)
    for name in _NON_NEGATIVE:
        if out[name][0] < 0:
            raise ValueError(f"range {name} must be non-negative, got {out[name]}")
    if out["I_arm_error"][0] <= -1:
        raise ValueError(f"range I_arm_error must stay > -1 (a positive inertia), got {out['I_arm_error']}")
    a_min = min_a_max_g()
    if out["a_max_g"][0] < a_min - 1e-9:
        raise ValueError(
            f"range a_max_g starts at {out['a_max_g'][0]} G, below the task's minimum {a_min:.4f} G "
            "(the S-curve cannot reach the release speeds before the release points)"
        )
    if out["a_max_g"][1] > A_MAX_G_MAX:
        raise ValueError(
            f"range a_max_g ends at {out['a_max_g'][1]} G, above {A_MAX_G_MAX:g} G, where the "
            "reference's own rigid-body torque passes the drives' limit"
        )
    if hw:
        if out["joint_stiffness"][0] <= 0:
            raise ValueError(f"range joint_stiffness must be positive (N m/rad), got {out['joint_stiffness']}")
        d = out["delay_steps"]
        if any(v != round(v) for v in d) or d[0] < 0 or d[1] > DELAY_MAX:
            raise ValueError(f"range delay_steps must be whole numbers of control periods in 0..{DELAY_MAX}, got {d}")
        out["delay_steps"] = (int(d[0]), int(d[1]))
        if "torque_bw_hz" in out and out["torque_bw_hz"][0] <= 0:
            raise ValueError(f"range torque_bw_hz must be positive (Hz), got {out['torque_bw_hz']}")
    return out


def sample_scenarios(
    key,
    n: int,
    *,
    saturate: bool = False,
    vel_tau: float = 0.0,
    m_hat0: float = 0.0,
    hw: bool = False,
    dtype=None,
    **ranges,
) -> Scenario:
    """n random scenarios as one batched Scenario (leading axis n).

    Ranges (lo, hi) override RANGES (uniform draws, scalar = fixed): payload (kg, each of
    the 8 objects), a_max_g (G, 4.1958 .. A_MAX_G_MAX = 20), I_arm_error (relative, > -1), noise_std (rad),
    viscous (N m s/rad), coulomb (N m), tau_dist (N m) -- the last three are Gamma_d of
    eq. (1), drawn per joint. Scenario i depends only on fold_in(key, i), not on n.
    saturate, vel_tau (s), m_hat0 (kg) are fixed for every run. ValueError for n <= 0, bad
    ranges or a negative or non-finite vel_tau or m_hat0.

    hw=False (default): the rigid, ideal plant, hardware fields None. hw=True: the hardware
    plant of S1-hw (`hw_fixed`: current loop, encoder, joint damping, rotor reading) with
    joint_stiffness (N m/rad, one per run, uniform) and delay_steps (int32, uniform over the
    integers lo..hi) drawn from HW_RANGES; the other fields are the same numbers as with
    hw=False for the same key (paired studies). A range for a field of HW_OPTIONAL (torque_bw_hz,
    Hz) draws it too, from a stream of its own: the other draws stay the same numbers.
    """
    positive_int(n, "n")
    for name, v in (("vel_tau", vel_tau), ("m_hat0", m_hat0)):
        if isinstance(v, (bool, str)) or not isinstance(v, (int, float, np.number)) or not (0 <= float(v) < math.inf):
            raise ValueError(f"{name} must be a finite non-negative number, got {v!r}")
    r = check_ranges(hw=bool(hw), **ranges)
    fixed = tuple(hw_fixed().items()) if hw else None
    return _sample(
        key,
        int(n),
        tuple(r.items()),
        float(saturate),
        float(vel_tau),
        float(m_hat0),
        jnp.dtype(check_dtype(dtype) or jnp.result_type(float)),
        fixed,
    )


@partial(jax.jit, static_argnums=(1, 2, 3, 4, 5, 6, 7))
def _sample(key, n, ranges, saturate, vel_tau, m_hat0, dtype, hw_fixed=None):
    r = dict(ranges)

    sizes = dict(a_max_g=1, payload=8, I_arm_error=1, noise_std=1, viscous=4, coulomb=4, tau_dist=4)
    ends = dict(zip(sizes, np.cumsum(list(sizes.values()))))
    lo = jnp.asarray(np.concatenate([np.full(m, r[k][0]) for k, m in sizes.items()]), dtype)
    hi = jnp.asarray(np.concatenate([np.full(m, r[k][1]) for k, m in sizes.items()]), dtype)

    def one(i):  # one uniform draw of all 23 numbers of run i
        ki = jax.random.fold_in(key, i)
        v = lo + (hi - lo) * jax.random.uniform(ki, lo.shape, dtype)
        f = lambda k: v[ends[k] - sizes[k] : ends[k]]
        z = jnp.zeros((), dtype)
        sc = Scenario(
            a_max=G0 * f("a_max_g")[0],
            payloads=f("payload"),
            I_arm_error=f("I_arm_error")[0],
            noise_std=f("noise_std")[0],
            vel_tau=z + vel_tau,
            viscous=f("viscous"),
            coulomb=f("coulomb"),
            tau_dist=f("tau_dist"),
            saturate=z + saturate,
            m_hat0=z + m_hat0,
        )
        if hw_fixed is None:
            return sc
        kk, kd = jax.random.split(jax.random.fold_in(ki, 1))  # a stream of its own: the draws above stay
        (k_lo, k_hi), (d_lo, d_hi) = r["joint_stiffness"], r["delay_steps"]
        k = z + k_lo if k_lo == k_hi else k_lo + (k_hi - k_lo) * jax.random.uniform(kk, (), dtype)
        sc = sc._replace(
            joint_stiffness=k,
            delay_steps=jax.random.randint(kd, (), d_lo, d_hi + 1, jnp.int32),
            **{name: z + val for name, val in hw_fixed},
        )
        for j, name in enumerate(HW_OPTIONAL):  # opt-in draws, each from a stream of its own
            if name in r:
                b_lo, b_hi = r[name]
                sc = sc._replace(
                    **{name: b_lo + (b_hi - b_lo) * jax.random.uniform(jax.random.fold_in(ki, 2 + j), (), dtype)}
                )
        return sc

    return jax.vmap(one)(jnp.arange(n))


def draws_around(sc: Scenario, key, n: int, bandwidth: bool = True, saturate: bool = False, **ranges) -> Scenario:
    """n hardware Monte Carlo draws (`sample_scenarios(hw=True)`, batched) centred on scenario sc's
    hardware fields: joint stiffness +-30 % and delay +-1 sample (within 0..DELAY_MAX) about sc's,
    the current loop's bandwidth +-30 % about sc's when `bandwidth` (and finite), sc's encoder,
    joint damping, rotor reading and sensing; a field sc lacks takes the ideal plant's value
    (HW_OFF). The other fields (payloads, a_max, I_arm error, noise, Gamma_d) are the usual draws,
    from `ranges` where given (names of RANGES); `saturate` as in `sample_scenarios`."""
    hw = {f: (HW_OFF[f] if getattr(sc, f) is None else float(np.asarray(getattr(sc, f)))) for f in HW_FIELDS}
    d = round(hw["delay_steps"])
    about = {"delay_steps": (max(0, d - 1), min(DELAY_MAX, d + 1))}
    k, bw = hw["joint_stiffness"], hw["torque_bw_hz"]
    if np.isfinite(k):
        about["joint_stiffness"] = (0.7 * k, 1.3 * k)
    if bandwidth and np.isfinite(bw):
        about["torque_bw_hz"] = (0.7 * bw, 1.3 * bw)
    bad = set(ranges) - set(RANGES)
    if bad:
        raise ValueError(f"draws_around takes ranges of {', '.join(RANGES)}; not {', '.join(sorted(bad))}")
    out = sample_scenarios(key, n, saturate=saturate, hw=True, **ranges, **about)
    fixed = {f: v for f, v in hw.items() if f not in about}
    rep = {f: jnp.full((n,), v, dtype=getattr(out, f).dtype) for f, v in fixed.items()}
    rep.update(
        {
            f: jnp.broadcast_to(jnp.asarray(getattr(sc, f)), (n,) + np.shape(getattr(sc, f)))
            for f in SENSING_FIELDS
            if getattr(sc, f) is not None
        }
    )  # its sensing, as it is
    return out._replace(**rep)
