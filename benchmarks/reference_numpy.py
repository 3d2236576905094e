"""The closed loop of `dcaljax.simulate` written without JAX: NumPy and one Python loop over time.

A peer for speed (benchmarks/throughput.py) and an independent check of the simulator
(tests/test_reference_numpy.py): DCAL (eq. 12), RDCAL-AG (eq. 13), adaptive RISE (eq. 14) and
DCAL + sliding (Fig. 11) with adaptation eq. (4), the unmodelled friction, constant disturbance
torque and torque saturation of the scenario,
the same plant (eq. 1/9 on the platform state, RK4 under zero-order-hold torque), the same
noisy sensor (white noise on q, backward-difference error derivative, optional first-order
filter) and the same ZOH-compensated feedforward (model terms averaged over samples k, k+1).
The kinematics are derived independently of dcaljax/model/kinematics.py: the loop-closure
constraint |u_i|^2 = l^2 with u_i = C_i - E_i (forearm vector) differentiated geometrically,
K_i = u_i^T dC_i/dX / (u_i . dE_i/dq_i). Inputs are plain arrays (the Task, the Scenario and
the noise samples drawn by dcaljax, so both see the same numbers).

    python -m benchmarks.reference_numpy [--controller dcal] [--n-steps 1500]

prints both loops' RMSEs on the first samples of S1 (Table 2 gains, noise key 0).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

S_BAR = np.array([1.0, -1.0, -1.0, 1.0])  # bar of each chain (docs/MODEL.md)
DIVERGENCE_RAD = 0.2
LAWS = ("dcal", "rdcal_ag", "arise", "dcal_sliding")


@dataclass
class Geometry:
    """T3KR geometry and inertia as floats/arrays: rho (4, 3) chain directions, A (4, 3) shoulders,
    v (4, 3) platform offsets, half_m, L, l, I_arm, g, m_req, i_ip, m_ip0, tau_limit."""

    rho: np.ndarray
    A: np.ndarray
    v: np.ndarray
    half_m: float
    L: float
    l: float
    I_arm: float
    g: float
    m_req: float
    i_ip: float
    m_ip0: float
    tau_limit: float

    @classmethod
    def from_robot(cls, robot) -> "Geometry":
        f = lambda x: float(np.asarray(x))
        alpha = f(robot.alpha0) + np.arange(4) * np.pi / 2
        rho = np.stack([np.cos(alpha), np.sin(alpha), np.zeros(4)], -1)
        half_m = f(robot.r) * math.cos(f(robot.alpha0))
        v = f(robot.r) * rho - half_m * S_BAR[:, None] * np.array([1.0, 0.0, 0.0])
        return cls(
            rho,
            f(robot.R) * rho,
            v,
            half_m,
            f(robot.L),
            f(robot.l),
            f(robot.I_arm),
            f(robot.g),
            f(robot.m_req),
            f(robot.i_ip),
            f(robot.m_ip0),
            f(robot.tau_limit),
        )


def attachments(geo: Geometry, X):
    """C_i (4, 3), dC_i/dpsi and d2C_i/dpsi2 (4, 3) at pose X (4,)."""
    c, s = math.cos(X[3]), math.sin(X[3])
    bar = S_BAR[:, None] * geo.half_m * np.array([c, s, 0.0])
    return X[:3] + bar + geo.v, S_BAR[:, None] * geo.half_m * np.array([-s, c, 0.0]), -bar


def ik(geo: Geometry, X):
    """Closed-form IK q (4,) (elbow-out root of a cos q + b sin q = c)."""
    C = attachments(geo, X)[0]
    d = C - geo.A
    a = np.sum(d * geo.rho, 1)
    b = d[:, 2]
    c = (np.sum(d * d, 1) + geo.L**2 - geo.l**2) / (2 * geo.L)
    return np.arctan2(b, a) + np.arccos(c / np.hypot(a, b))


def chain_kinematics(geo: Geometry, X, Xd):
    """q, K = dq/dX (4, 4), qd = K Xd and Kdot Xd at (X, Xd), from |C_i - E_i|^2 = l^2."""
    q = ik(geo, X)
    C, dC, ddC = attachments(geo, X)
    cq, sq = np.cos(q), np.sin(q)
    ez = np.array([0.0, 0.0, 1.0])
    E = geo.A + geo.L * (cq[:, None] * geo.rho + sq[:, None] * ez)
    u = C - E
    dE = geo.L * (-sq[:, None] * geo.rho + cq[:, None] * ez)  # dE/dq
    ddE = -geo.L * (cq[:, None] * geo.rho + sq[:, None] * ez)  # d2E/dq2
    den = np.sum(u * dE, 1)
    K = np.concatenate([u, np.sum(u * dC, 1, keepdims=True)], 1) / den[:, None]
    qd = K @ Xd
    Cd = Xd[:3] + dC * Xd[3]  # dC/dt
    ud = Cd - dE * qd[:, None]
    # d2/dt2 |u|^2 = 0 with Xdd = 0: |ud|^2 + u . (ddC psi_dot^2 - dE qdd - ddE qd^2) = 0
    kdx = (np.sum(ud * ud, 1) + np.sum(u * (ddC * Xd[3] ** 2 - ddE * qd[:, None] ** 2), 1)) / den
    return q, K, qd, kdx


def plant_acceleration(geo: Geometry, X, Xd, tau, m_tp, viscous, coulomb):
    """Platform acceleration of eq. (1)/(9): (K^T I K + M_ip) Xdd = K^T (tau - Gamma_d - I Kdot Xd
    - g m_req cos q) - M_ip G."""
    q, K, qd, kdx = chain_kinematics(geo, X, Xd)
    tau = tau - (viscous * qd + coulomb * np.tanh(qd / 1e-2))
    M = np.array([m_tp, m_tp, m_tp, geo.i_ip])
    Lam = geo.I_arm * K.T @ K + np.diag(M)
    f = K.T @ (tau - geo.I_arm * kdx - geo.g * geo.m_req * np.cos(q)) - M * np.array([0.0, 0.0, geo.g, 0.0])
    return np.linalg.solve(Lam, f)


def rk4(geo, X, Xd, tau, m_tp, dt, viscous, coulomb):
    f = lambda x, v: plant_acceleration(geo, x, v, tau, m_tp, viscous, coulomb)
    a1 = f(X, Xd)
    a2 = f(X + dt / 2 * Xd, Xd + dt / 2 * a1)
    a3 = f(X + dt / 2 * (Xd + dt / 2 * a1), Xd + dt / 2 * a2)
    a4 = f(X + dt * (Xd + dt / 2 * a2), Xd + dt * a3)
    return X + dt * Xd + dt**2 / 6 * (a1 + a2 + a3), Xd + dt / 6 * (a1 + 2 * a2 + 2 * a3 + a4)


def regressor(geo: Geometry, X, Xdd):
    """W_u = J^T (Xdd + G) (psi row excluded) = K^-T (...), eq. (11)."""
    _, K, _, _ = chain_kinematics(geo, X, np.zeros(4))
    acc = Xdd + np.array([0.0, 0.0, geo.g, 0.0])
    acc[3] = 0.0
    return np.linalg.solve(K.T, acc)


def simulate(robot, controller: str, gains: dict, scenario, task, noise, exact_sign: bool = False) -> dict:
    """Closed loop of `controller` (one of LAWS) on `task` with sensor noise `noise` (n, 4).

    scenario, task: dcaljax's Scenario and Task (any array type; converted to NumPy). Returns
    {"rmse_tc" mm, "rmse_j" deg, "diverged", "n", "tau_peak" (4,) max |commanded tau| (N m,
    joint side), "sat_steps" samples with some |tau_i| >= limit, "m_hat" final estimate (kg)}
    over the task's mask.
    """
    if controller not in LAWS:
        raise ValueError(f"reference controller must be one of {', '.join(LAWS)}, got {controller!r}")
    geo = Geometry.from_robot(robot)
    a = lambda x: np.asarray(x, float)
    sc = {k: a(v) for k, v in scenario._asdict().items()}
    g = {k: float(v) for k, v in gains.items()}
    dt = float(task.dt)
    Xr, Xddr, qr, qddr = a(task.X), a(task.Xdd), a(task.q), a(task.qdd)  # qd_d cancels in de = qd_d - qd_m
    mask, obj, noise = a(task.mask), np.asarray(task.obj), a(noise)
    n = qr.shape[0]
    I_hat, gm = (1 + float(sc["I_arm_error"])) * geo.I_arm, geo.g * geo.m_req
    m_tp = geo.m_ip0 + np.where(obj >= 0, sc["payloads"][np.maximum(obj, 0)], 0.0)
    alpha = float(sc["vel_tau"]) / (float(sc["vel_tau"]) + dt)
    lim = geo.tau_limit
    sgn = np.sign if exact_sign else (lambda x: np.tanh(x / g["eps"]))

    W = np.stack([regressor(geo, Xr[k], Xddr[k]) for k in range(n)])
    ff = I_hat * qddr + gm * np.cos(qr)
    mid = lambda v: 0.5 * (v + np.concatenate([v[1:], v[-1:]]))
    W, ff = mid(W), mid(ff)

    X, Xd = Xr[0].copy(), a(task.Xd)[0].copy()
    e_prev = qr[0] - (ik(geo, X) + noise[0])
    de_f = np.zeros(4)
    m_hat = float(sc["m_hat0"])
    eta_p, eta_v = np.zeros(4), np.zeros(4)
    integral, e2_0 = np.zeros(4), None  # adaptive RISE: the Euler sum of eq. (14) and e2(t0)
    cnt = se_cart = se_joint = 0.0
    tau_peak, sat_steps = np.zeros(4), 0.0
    diverged = False
    for k in range(n):
        q = ik(geo, X)
        qm = q + noise[k]
        e = qr[k] - qm
        de = alpha * de_f + (1 - alpha) * (e - e_prev) / dt
        if controller == "arise":
            e_v = de + g["alpha1"] * e  # e2, the combined error of eq. (14)
            e2_0 = e_v if e2_0 is None else e2_0
            ks1 = g["Ks"] + 1
            tau = W[k] * m_hat + ff[k] + ks1 * (e_v - e2_0) + integral
            integral = integral + dt * (ks1 * g["alpha2"] * e_v + g["beta"] * sgn(e_v))
        elif controller == "rdcal_ag":
            e_v = de + g["lam"] * e
            Lp = g["Lambda_p_bar"] * np.abs(eta_p) + g["Lambda_pm"]
            Lv = g["Lambda_v_bar"] * np.abs(eta_v) + g["Lambda_vm"]
            tau = W[k] * m_hat + ff[k] + Lp * e + Lv * e_v + g["sigma"] * (e @ e) * e_v + g["beta"] * sgn(e_v)
            eta_p = eta_p + dt * (np.tanh(e) - eta_p)
            eta_v = eta_v + dt * (np.tanh(e_v) - eta_v)
        else:  # DCAL, and DCAL + sliding: eq. (12) [+ beta sgn(e_v)]
            e_v = de + g["lam"] * e
            tau = W[k] * m_hat + ff[k] + g["Lambda_p"] * e + g["Lambda_v"] * e_v + g["sigma"] * (e @ e) * e_v
            if controller == "dcal_sliding":
                tau = tau + g["beta"] * sgn(e_v)
        m_hat = m_hat + dt * g["K"] * (W[k] @ e_v)
        tau_app = np.clip(tau, -lim, lim) if sc["saturate"] > 0 else tau
        ex, eq = X[:3] - Xr[k, :3], q - qr[k]
        cnt += mask[k]
        se_cart += mask[k] * (ex @ ex)
        se_joint += mask[k] * (eq @ eq)
        tau_peak = np.maximum(tau_peak, mask[k] * np.abs(tau))
        sat_steps += mask[k] * float(np.any(np.abs(tau) >= lim))
        diverged |= (not np.all(np.isfinite(X))) or np.max(np.abs(eq)) > DIVERGENCE_RAD
        X, Xd = rk4(geo, X, Xd, tau_app - sc["tau_dist"], m_tp[k], dt, sc["viscous"], sc["coulomb"])
        e_prev, de_f = e, de
    rmse_tc = 1e3 * math.sqrt(se_cart / cnt)
    rmse_j = math.degrees(math.sqrt(se_joint / cnt))
    return {
        "rmse_tc": math.nan if diverged else rmse_tc,
        "rmse_j": math.nan if diverged else rmse_j,
        "diverged": diverged,
        "n": cnt,
        "tau_peak": tau_peak,
        "sat_steps": sat_steps,
        "m_hat": m_hat,
    }


PROG = "python -m benchmarks.reference_numpy"


def _main(argv) -> int:
    from dcaljax import cli

    from . import output

    p = output.parser(PROG, __doc__, json=False)
    p.add_argument("--controller", default="dcal", choices=LAWS)
    p.add_argument("--n-steps", type=cli.positive_int, default=1500, help="first samples of S1's task (default 1500)")
    a = p.parse_args(argv)
    if a.n_steps < 2:
        raise cli.UsageError("--n-steps must be >= 2")
    cli.use_float64()
    import jax

    import dcaljax as dj
    from dcaljax.model.trajectory import default_horizon

    robot, sc = dj.T3KR(), dj.scenario("S1")
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=default_horizon())
    n = min(a.n_steps, task.t.shape[0])
    task = jax.tree_util.tree_map(lambda x: x[:n] if x.ndim and x.shape[0] == task.t.shape[0] else x, task)
    key, g = jax.random.key(0), dj.paper_gains(a.controller)
    noise = np.asarray(sc.noise_std * jax.random.normal(key, (n, 4), task.X.dtype))  # as simulate draws it
    out = dj.simulate(robot, a.controller, g, sc, key, task, record=False)
    r = simulate(robot, a.controller, g, sc, task, noise)
    print(
        f"{a.controller}, S1, first {n} samples: RMSE_Tc JAX {float(dj.rmse_cartesian(out)):.12g} mm, NumPy "
        f"{r['rmse_tc']:.12g} mm; RMSE_J JAX {float(dj.rmse_joint(out)):.12g} deg, NumPy {r['rmse_j']:.12g} deg"
    )
    return 0


def main(argv=None) -> int:
    from . import output

    return output.run(PROG, _main, argv)


if __name__ == "__main__":
    import sys

    sys.exit(main())
