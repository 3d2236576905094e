"""The adaptation-error mode of the laws along the P&T reference: why Table 2's K rings.

Linearised about the reference, the combined error s (e_v, or e2 for RISE) and the mass
error m~ = m_hat - m_tp form the loop  m_eff s' = -c s - W m~,  m~' = K W^T s  (eq. 4), a
second-order mode with  omega = sqrt(K |W|^2 / m_eff)  and  zeta = c / (2 sqrt(K |W|^2 m_eff)),
where W = W_u(q_d, qdd_d) (eq. 11), m_eff = W^T M(q_d) W / |W|^2 the joint inertia along W
and c the damping the law puts on s: Lambda_v (DCAL), Lambda_vm + beta/eps (RDCAL-AG and
DCAL + sliding: the smooth sign tanh(s/eps) is a gain beta/eps in its linear range),
Ks + 1 (RISE, whose sign term is integrated and so adds no damping).

Keeping the position loop too (m_eff e'' = -c (e' + lam e) - k_p e - W m~, m~' = K W^T (e' + lam e))
gives m_eff s^3 + c s^2 + (c lam + k_p + K |W|^2) s + K |W|^2 lam = 0, which Routh-Hurwitz
keeps stable only while  K |W|^2 (m_eff lam - c) < c (c lam + k_p):  a frozen-time bound
K_max(t) on the adaptation gain (lam = alpha1, k_p = 0 for RISE; the minimum gains for RDCAL-AG).
Both are frozen-time heuristics of a time-varying loop: indicators, not proofs.

    python -m benchmarks.adaptation_mode [--k-scale 1,0.1]
"""

import argparse
import sys

import jax
import numpy as np

import dcaljax as dj
from dcaljax import cli
from dcaljax.model.dynamics import cartesian_regressor, mass_matrix
from dcaljax.model.trajectory import default_horizon

from . import output

PROG = "python -m benchmarks.adaptation_mode"


def damping(law, g):
    """The damping c (N m s/rad) that law `law` with gains g puts on its combined error."""
    if law == "arise":
        return g["Ks"] + 1
    c = g["Lambda_v"] if law == "dcal" else g.get("Lambda_v", g.get("Lambda_vm"))
    return c + (g["beta"] / g["eps"] if law in ("rdcal_ag", "dcal_sliding") else 0.0)


def k_max(law, g, w2, m_eff):
    """The frozen-time Routh-Hurwitz bound on K (N,) (inf where m_eff lam <= c)."""
    c = damping(law, g)
    lam = g["alpha1"] if law == "arise" else g["lam"]
    kp = 0.0 if law == "arise" else g.get("Lambda_p", g.get("Lambda_pm"))
    slack = m_eff * lam - c
    return np.where(slack > 0, c * (c * lam + kp) / np.where(slack > 0, slack, 1.0) / w2, np.inf)


def mode(robot, sc):
    """|W|^2 and m_eff (N,) along the masked reference of scenario sc."""
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=default_horizon())
    m = np.asarray(task.mask) > 0
    W = jax.vmap(lambda x, a: cartesian_regressor(robot, x, a))(task.X, task.Xdd)
    M = jax.vmap(lambda q: mass_matrix(robot, q, robot.m_ip0))(task.q)
    W, M = np.asarray(W)[m], np.asarray(M)[m]
    w2 = np.sum(W * W, 1)
    return w2, np.einsum("ni,nij,nj->n", W, M, W) / w2


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    p = output.parser(PROG, __doc__, json=False)
    p.add_argument("--k-scale", default="1,0.1,0.01", help="comma-separated factors of each law's K")
    a = p.parse_args(argv)
    try:
        scales = [cli.positive_float(s) for s in a.k_scale.split(",")]
    except argparse.ArgumentTypeError as e:
        raise cli.UsageError(f"--k-scale {a.k_scale!r}: each factor {e}") from None
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    robot = dj.T3KR()
    print(
        "| scenario | law | K | damping c | omega max (rad/s) | zeta min | time with zeta < 0.1 "
        "| K_max median | time with K > K_max |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|")
    for sn in ("S1", "S2"):
        w2, m_eff = mode(robot, dj.scenario(sn))
        for law in dj.sim.controllers.PAPER:
            g = dj.paper_gains(law)
            for f in scales:
                k, c = f * g["K"], damping(law, g)
                om = np.sqrt(k * w2 / m_eff)
                zeta = c / (2 * np.sqrt(k * w2 * m_eff))
                km = k_max(law, g, w2, m_eff)
                print(
                    f"| {sn} | {law} | {k:g} | {c:g} | {om.max():.0f} | {zeta.min():.3f} | "
                    f"{100 * np.mean(zeta < 0.1):.0f} % | {np.median(km):.1f} | {100 * np.mean(k > km):.0f} % |"
                )


if __name__ == "__main__":
    sys.exit(main())
