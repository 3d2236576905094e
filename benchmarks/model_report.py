"""Model report: Jacobian conditioning, holding torques, peak torques and the gear-ratio decision.

    python -m benchmarks.model_report [--out docs/workspace.md] [--overwrite]

Every number in the generated markdown is computed here from `dcaljax` (T3KR defaults);
nothing is typed in. Workspace grid: x, y on circles of radius r in a disk of 0.35 m,
z in [-1.0, -0.65] m, psi = 0 (plus psi = +-0.3 for the conditioning).

Peak torques (item 3) are swept in closed form on the Cartesian side, per pose
(q = IK(X), K = dq/dX, H = d2q/dX2 from autodiff of the closed-form IK):

    tau = I_arm K Xdd            (arm inertia)
        + J^T M_ip Xdd           (platform inertia, J = K^-1)
        + g m_req cos q + J^T M_ip G   (gravity, G(q))
        + I_arm H[Xd, Xd]        (velocity terms: I_arm Kdot Xd)

which is eq. (9) rewritten with qd = K Xd, qdd = K Xdd + Kdot Xd: M qdd + C qd =
I_arm qdd + J^T M_ip (J qdd + Jdot qd) = I_arm qdd + J^T M_ip Xdd, so the platform's Coriolis
term is absorbed in J^T M_ip Xdd and only the arms keep a velocity term. The sweep is
checked sample by sample against `dj.inverse_dynamics` (joint space, Newton FK) on a
random subset and at every reported worst case.
"""

from __future__ import annotations

import math
import os
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax import cli

from . import output

PROG = "python -m benchmarks.model_report"


# ----------------------------------------------------------------------------- settings
Z_ROWS = (-0.65, -0.70, -0.75, -0.80, -0.85, -0.90, -0.95, -1.00)  # m
R_COLS = (0.0, 0.10, 0.20, 0.30, 0.35)  # m
N_AZ = 32  # azimuth samples per circle
PSI_TILT = 0.3  # rad, the extra conditioning rows use psi = +-PSI_TILT
M_EMPTY_EXTRA, M_PAYLOAD = 0.0, 0.2  # kg on top of robot.m_ip0 (= 7.28 kg)
ACC_G = (4.2, 9.0)  # S1 / S2 maximum acceleration, in G = robot.g
SPEEDS = (0.0, 4.0)  # m/s along the acceleration direction; tau is affine in |Xd|^2, so the
# max over the whole range [0, 4] m/s (throw speed ~3.8 m/s inside) is at one of these two ends
N_DIR = 2000  # acceleration directions on the unit sphere (Fibonacci + the 6 axes)
GEAR_SERIES = (1, 2, 3, 4, 5, 6, 7, 8, 10, 12, 15, 16, 20, 25, 30, 40, 50)  # "round" ratios
N_GRID = np.arange(1, 61)  # integer ratios scanned for the reflected-inertia variant
N_CHECK = 4096  # random samples re-evaluated with dj.inverse_dynamics


# ----------------------------------------------------------------------------- helpers


def grid_poses(psi):
    """(nz, nr, naz, 4) poses; r = 0 is repeated over azimuth (harmless for a max)."""
    az = np.linspace(0.0, 2 * np.pi, N_AZ, endpoint=False)
    z, r, a = np.meshgrid(np.asarray(Z_ROWS), np.asarray(R_COLS), az, indexing="ij")
    return np.stack([r * np.cos(a), r * np.sin(a), z, np.full_like(z, psi)], -1)


def fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    th = np.pi * (1 + 5**0.5) * i
    u = np.stack([np.cos(th) * np.sin(phi), np.sin(th) * np.sin(phi), np.cos(phi)], -1)
    return np.concatenate([u, np.eye(3), -np.eye(3)])


def md_table(head, rows):
    out = ["| " + " | ".join(head) + " |", "|" + "|".join("---:" for _ in head) + "|"]
    out += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(out)


def cell_table(vals, fmt, corner):
    """Rows z, columns r for a (nz, nr) array."""
    head = [corner] + [f"r = {r:.2f}" for r in R_COLS]
    rows = [[f"{z:+.2f}"] + [fmt(v) for v in vals[i]] for i, z in enumerate(Z_ROWS)]
    return md_table(head, rows)


# ----------------------------------------------------------------------------- item 1


def conditioning(robot):
    @jax.jit
    @jax.vmap
    def conds(X):
        K = dj.ik_jacobian(robot, X)  # dq/dX = J^-1 (closed form, no Newton)
        s_full = jnp.linalg.svd(K, compute_uv=False)
        s_t = jnp.linalg.svd(K[:, :3], compute_uv=False)  # dq/d(x,y,z) at fixed psi, 4x3
        J = jnp.linalg.inv(K)
        s_blk = jnp.linalg.svd(J[:3, :3], compute_uv=False)  # literal sub-block (q4 fixed)
        return (s_full[0] / s_full[-1], s_t[0] / s_t[-1], s_blk[0] / s_blk[-1], s_t[0], s_t[-1], dj.reachable(robot, X))

    res = {}
    for label, psis in (("psi0", (0.0,)), ("tilt", (PSI_TILT, -PSI_TILT))):
        outs = [conds(jnp.asarray(grid_poses(p).reshape(-1, 4))) for p in psis]
        shape = (len(Z_ROWS), len(R_COLS), N_AZ)
        cat = lambda k: np.stack([np.asarray(o[k]).reshape(shape) for o in outs])  # (npsi, nz, nr, naz)
        res[label] = dict(
            cond_J=cat(0).max((0, 3)),
            cond_t=cat(1).max((0, 3)),
            cond_blk=cat(2).max((0, 3)),
            smax_t=cat(3).max(),
            smin_t=cat(4).min(),
            reach=bool(cat(5).all()),
            cond_J_min=cat(0).min(),
            cond_t_min=cat(1).min(),
        )
    return res


# ----------------------------------------------------------------------------- item 2


def holding_torques(robot, masses):
    X = jnp.asarray(grid_poses(0.0).reshape(-1, 4))
    q = jax.vmap(lambda x: dj.inverse_kinematics(robot, x))(X)
    z4 = jnp.zeros(4)
    f = jax.jit(jax.vmap(lambda qq, m: dj.inverse_dynamics(robot, qq, z4, z4, m), in_axes=(0, None)))
    shape = (len(Z_ROWS), len(R_COLS), N_AZ)
    return {m: np.abs(np.asarray(f(q, m))).max(-1).reshape(shape).max(-1) for m in masses}


# ----------------------------------------------------------------------------- item 3


def pose_terms(robot, X, m_tp):
    """Per pose: the pieces of tau, linear in Xdd, quadratic in Xd (translational parts only)."""
    f = lambda x: dj.inverse_kinematics(robot, x)
    q = f(X)
    K = jax.jacfwd(f)(X)
    H = jax.jacfwd(jax.jacfwd(f))(X)[:, :3, :3]  # (4, 3, 3): Kdot Xd = H[Xd, Xd]
    JT = jnp.linalg.inv(K).T  # J^T (4x4)
    A_arm = robot.I_arm * K[:, :3]  # (4, 3) N m per m/s^2
    A_plat = m_tp * JT[:, :3]  # (4, 3) N m per m/s^2
    grav = robot.g * robot.m_req * jnp.cos(q) + m_tp * robot.g * JT[:, 2]
    return q, K[:, :3], H, A_arm, A_plat, grav


def sweep_pose(robot, X, m_tp, U, accs, gears):
    """Worst |tau_i| at one pose over directions U (nd, 3) and speeds SPEEDS, per acceleration.

    Returns, per acceleration level (leading axis na): the max joint torque per speed (na, ns),
    the flat argmax over (dir, joint) per speed (na, ns), the max motor torque per gear ratio
    with reflected rotor inertia (na, nN), and the max |qdd| (na,).
    """
    q, Kt, H, A_arm, A_plat, grav = pose_terms(robot, X, m_tp)
    lin = U @ (A_arm + A_plat).T  # (nd, 4) per unit acceleration
    quad = jnp.einsum("ijk,dj,dk->di", H, U, U)  # (nd, 4): Kdot Xd per (m/s)^2 along u
    kqdd = U @ Kt.T  # (nd, 4): K u
    v2 = jnp.asarray(SPEEDS) ** 2
    Ng = jnp.asarray(gears, lin.dtype)[:, None]

    def per_acc(a):
        tau = a * lin[:, None, :] + robot.I_arm * v2[None, :, None] * quad[:, None, :] + grav  # (nd, ns, 4)
        qdd = a * kqdd[:, None, :] + v2[None, :, None] * quad[:, None, :]
        absf = jnp.abs(jnp.moveaxis(tau, 1, 0)).reshape(len(SPEEDS), -1)  # (ns, nd*4)
        # Reflected inertia: the rotor I_act sits behind the reducer, so on the joint side it weighs
        # N^2 I_act instead of I_act; motor torque = tau_load / N + N I_act qdd.
        load = (tau - robot.I_act * qdd).reshape(-1)
        aq = (robot.I_act * qdd).reshape(-1)
        mot = jnp.max(jnp.abs(load[None] / Ng + Ng * aq[None]), -1)  # (nN,)
        return jnp.max(absf, -1), jnp.argmax(absf, -1), mot, jnp.max(jnp.abs(qdd))

    return jax.vmap(per_acc)(jnp.asarray(accs))


def exact_static_bound(robot, X, m_tp, a):
    """max over unit u of |a (A_arm + A_plat)_i u + grav_i| = a ||row_i|| + |grav_i| (v = 0, exact)."""
    _, _, _, A_arm, A_plat, grav = pose_terms(robot, X, m_tp)
    return jnp.max(a * jnp.linalg.norm(A_arm + A_plat, axis=1) + jnp.abs(grav))


def peak_torques(robot, m_tp):
    X = jnp.asarray(grid_poses(0.0).reshape(-1, 4))
    U = jnp.asarray(fibonacci_sphere(N_DIR))
    accs = np.asarray(ACC_G) * float(robot.g)
    fn = jax.jit(lambda Xb: jax.lax.map(lambda x: sweep_pose(robot, x, m_tp, U, accs, N_GRID), Xb, batch_size=64))
    peak, arg, mot, qddmax = (np.asarray(v) for v in fn(X))  # (nP,na,ns) (nP,na,ns) (nP,na,nN) (nP,na)
    bound = np.asarray(
        jax.jit(jax.vmap(lambda x: jax.vmap(lambda a: exact_static_bound(robot, x, m_tp, a))(jnp.asarray(accs))))(X)
    )  # (nP, na)

    shape = (len(Z_ROWS), len(R_COLS), N_AZ)
    out = []
    for k, aG in enumerate(ACC_G):
        a = accs[k]
        cases = []
        for ks in range(len(SPEEDS)):
            ip = int(np.argmax(peak[:, k, ks]))
            idir, ij = np.unravel_index(int(arg[ip, k, ks]), (U.shape[0], 4))
            Xw, u, v = np.asarray(X[ip]), np.asarray(U[idir]), SPEEDS[ks]
            q, Kt, H, A_arm, A_plat, grav = (np.asarray(t) for t in pose_terms(robot, jnp.asarray(Xw), m_tp))
            parts = dict(
                arm=a * A_arm @ u,
                plat=a * A_plat @ u,
                grav=grav,
                vel=float(robot.I_arm) * v**2 * np.einsum("ijk,j,k->i", H, u, u),
            )
            cases.append(
                dict(
                    peak=float(peak[ip, k, ks]),
                    X=Xw,
                    u=u,
                    v=v,
                    joint=int(ij),
                    parts={kk: float(vv[ij]) for kk, vv in parts.items()},
                )
            )
        iw = int(np.argmax([c["peak"] for c in cases]))
        out.append(
            dict(
                aG=aG,
                a=a,
                cases=cases,
                worst=cases[iw],
                peak=cases[iw]["peak"],
                cell=peak[:, k, :].max(-1).reshape(shape).max(-1),
                mot_refl=mot[:, k, :].max(0),
                mot_cell=mot[:, k, :].reshape(shape + (len(N_GRID),)).max(2),
                qddmax=float(qddmax[:, k].max()),
                bound_v0=float(bound[:, k].max()),
            )
        )
    return out, X, U


def check_against_library(robot, m_tp, X, U, results, seed=0):
    """Re-evaluate random samples and every reported case with dj.inverse_dynamics (joint space)."""
    rng = np.random.default_rng(seed)
    accs = np.asarray(ACC_G) * float(robot.g)
    ip = rng.integers(0, X.shape[0], N_CHECK)
    Xs, Us = np.asarray(X)[ip], np.asarray(U)[rng.integers(0, U.shape[0], N_CHECK)]
    v = rng.uniform(0.0, SPEEDS[-1], N_CHECK)  # continuous speeds, not only the swept endpoints
    a = rng.choice(accs, N_CHECK)
    cases = [c for r in results for c in r["cases"]]
    Xs = np.vstack([Xs] + [c["X"] for c in cases])
    Us = np.vstack([Us] + [c["u"] for c in cases])
    v = np.concatenate([v, [c["v"] for c in cases]])
    a = np.concatenate([a, [r["a"] for r in results for _ in r["cases"]]])
    pad = lambda t: np.concatenate([t, np.zeros((t.shape[0], 1))], 1)
    Xd, Xdd = pad(Us * v[:, None]), pad(Us * a[:, None])

    def lib(x, xd, xdd):
        q, qd, qdd = dj.ik_derivatives(robot, x, xd, xdd)
        return dj.inverse_dynamics(robot, q, qd, qdd, m_tp)

    def mine(x, u, vv, aa):
        _, _, H, A_arm, A_plat, grav = pose_terms(robot, x, m_tp)
        return aa * (A_arm + A_plat) @ u + grav + robot.I_arm * vv**2 * jnp.einsum("ijk,j,k->i", H, u, u)

    t_lib = np.asarray(jax.jit(jax.vmap(lib))(jnp.asarray(Xs), jnp.asarray(Xd), jnp.asarray(Xdd)))
    t_me = np.asarray(jax.jit(jax.vmap(mine))(jnp.asarray(Xs), jnp.asarray(Us), jnp.asarray(v), jnp.asarray(a)))
    err = float(np.abs(t_lib - t_me).max())
    lib_cases = np.abs(t_lib[N_CHECK:]).max(-1)
    k = 0
    for r in results:
        for c in r["cases"]:
            c["peak_lib"] = float(lib_cases[k])
            k += 1
    return err, len(Xs)


# ----------------------------------------------------------------------------- item 4


def smallest(series, ok):
    """Smallest n in series with ok(n), else None."""
    return next((n for n in series if ok(n)), None)


def gear_decision(robot, results, margins):
    tmax = float(robot.tau_max)
    out = []
    for r in results:
        refl = dict(zip(N_GRID.tolist(), r["mot_refl"].tolist()))
        n_opt = min(refl, key=refl.get)
        d = dict(aG=r["aG"], peak=r["peak"], dd_ratio=r["peak"] / tmax, refl=refl, n_opt=n_opt, t_opt=refl[n_opt])
        for m in margins:
            budget = (1 - m) * tmax
            need = r["peak"] / budget  # ideal reducer, I_act as modelled (not reflected)
            d[m] = dict(
                budget=budget,
                need=need,
                n_int=math.ceil(need - 1e-9),
                n_round=smallest(GEAR_SERIES, lambda n: n >= need - 1e-9),
                n_refl=smallest(N_GRID.tolist(), lambda n: refl[n] <= budget),
                n_refl_round=smallest([n for n in GEAR_SERIES if n in refl], lambda n: refl[n] <= budget),
            )
        out.append(d)
    return out


# ----------------------------------------------------------------------------- report


def _where(cells):
    iz, ir = np.unravel_index(int(np.argmax(cells)), cells.shape)
    return f"z = {Z_ROWS[iz]:.2f} m, r = {R_COLS[ir]:.2f} m"


def _fmt_n(n):
    return "none" if n is None else f"{n}"


def build_report(robot, cmd, margin):
    t0 = time.perf_counter()
    L = []
    w = L.append
    m_empty, m_pay = float(robot.m_ip0) + M_EMPTY_EXTRA, float(robot.m_ip0) + M_PAYLOAD
    tmax = float(robot.tau_max)
    try:
        from importlib.metadata import version

        ver = version("dcaljax")
    except Exception:  # pragma: no cover - not installed
        ver = "?"
    w(
        f"Produced by `{cmd}` (dcaljax {ver}, jax {jax.__version__}, "
        f"{'float64' if jax.config.jax_enable_x64 else 'float32'}); every number below is computed by the script.\n"
    )
    w("# T3KR workspace: conditioning, holding torques, peak torques, gear ratio\n")
    w(
        f"Robot: `dj.T3KR()` defaults — L = {robot.L} m, l = {robot.l} m, R = {robot.R} m, r = {robot.r} m, "
        f"I_arm = I_act + I_r + m_f L²/2 = {float(robot.I_arm):.6f} kg m², m_req = {float(robot.m_req):.4f} kg m, "
        f"m_ip0 = m_n + 2 m_f = {float(robot.m_ip0):.2f} kg, i_ip = {robot.i_ip} kg m², g = {robot.g} m/s², "
        f"tau_max = {robot.tau_max} N m (motor side), gear_ratio = {robot.gear_ratio:g} "
        f"(tau_limit = {float(robot.tau_limit):.1f} N m joint side).\n"
    )
    w(
        f"Grid: z ∈ {{{', '.join(f'{z:.2f}' for z in Z_ROWS)}}} m, radius r ∈ {{{', '.join(f'{r:.2f}' for r in R_COLS)}}} m, "
        f"{N_AZ} azimuths per circle; each cell is the worst value over azimuth.\n"
    )

    # ---- 1
    c = conditioning(robot)
    p0, pt = c["psi0"], c["tilt"]
    w("## 1. Conditioning of the Jacobian\n")
    w("Two measures, because J (Ẋ = J q̇, 4×4) mixes m/s and rad/s in its rows:\n")
    w(
        "- **cond(J)**: 2-norm condition number of the full 4×4 J (= cond(K), K = ∂q/∂X). "
        "It depends on the unit chosen for ψ (rad against m), so its absolute value is not physical."
    )
    w(
        "- **cond(J_t)**: the translational Jacobian with ψ held fixed, J_t = pinv(K_t), K_t = ∂q/∂(x,y,z)|ψ (4×3, "
        "all entries rad/m). Its condition number is unit-consistent and is the one to read for "
        "translational dexterity.\n"
    )
    w(f"All grid poses reachable: ψ = 0: {p0['reach']}, ψ = ±{PSI_TILT}: {pt['reach']}.\n")
    w("### cond(J), full 4×4, ψ = 0 (worst over azimuth)\n")
    w(cell_table(p0["cond_J"], lambda v: f"{v:.1f}", "z (m)") + "\n")
    w("### cond(J_t), translational (ψ fixed), ψ = 0 (worst over azimuth)\n")
    w(cell_table(p0["cond_t"], lambda v: f"{v:.2f}", "z (m)") + "\n")
    w(f"### ψ = ±{PSI_TILT} rad (worst over azimuth and over both signs)\n")
    w("cond(J), full 4×4:\n")
    w(cell_table(pt["cond_J"], lambda v: f"{v:.1f}", "z (m)") + "\n")
    w("cond(J_t), translational:\n")
    w(cell_table(pt["cond_t"], lambda v: f"{v:.2f}", "z (m)") + "\n")
    w(
        f"Summary: worst cond(J) = {p0['cond_J'].max():.1f} (ψ = 0) / {pt['cond_J'].max():.1f} (ψ = ±{PSI_TILT}), "
        f"best {p0['cond_J_min']:.1f}; worst cond(J_t) = {p0['cond_t'].max():.2f} (ψ = 0) / "
        f"{pt['cond_t'].max():.2f} (ψ = ±{PSI_TILT}), best {p0['cond_t_min']:.2f}. Worst cells: cond(J) at "
        f"{_where(pt['cond_J'])}, cond(J_t) at {_where(pt['cond_t'])}. "
        f"Singular values of K_t over the grid: "
        f"{min(p0['smin_t'], pt['smin_t']):.2f} – {max(p0['smax_t'], pt['smax_t']):.2f} rad/m, i.e. at most "
        f"{max(p0['smax_t'], pt['smax_t']) * SPEEDS[-1]:.1f} rad/s of joint speed at {SPEEDS[-1]:g} m/s.\n"
    )
    w(
        f"Note: the literal upper-left 3×3 sub-block J[:3, :3] is *not* the ψ-fixed Jacobian (it holds q4 fixed and "
        f"lets ψ move); its condition number reaches {p0['cond_blk'].max():.1f} at ψ = 0 and "
        f"{pt['cond_blk'].max():.0f} at ψ = ±{PSI_TILT}, a property of that coordinate slice, not of the robot — "
        f"hence J_t above.\n"
    )

    # ---- 2
    G = holding_torques(robot, (m_empty, m_pay))
    w("## 2. Static holding torques G(q)\n")
    w(
        "max_i |G_i(q)| (joint side, N m), G(q) = g m_req cos q + Jᵀ M_ip [0, 0, g, 0], computed as "
        "`dj.inverse_dynamics(robot, q, 0, 0, m_tp)`; ψ = 0, worst over azimuth.\n"
    )
    for m, lab in ((m_empty, "no payload"), (m_pay, f"{M_PAYLOAD * 1000:.0f} g payload")):
        w(f"### m_tp = {m:.2f} kg ({lab})\n")
        w(cell_table(G[m], lambda v: f"{v:.2f}", "z (m)") + "\n")
    w(
        f"Worst holding torque: {G[m_empty].max():.2f} N m (m_tp = {m_empty:.2f} kg), {G[m_pay].max():.2f} N m "
        f"(m_tp = {m_pay:.2f} kg); the 200 g payload adds at most {(G[m_pay] - G[m_empty]).max():.2f} N m. "
        f"In direct drive that is already {G[m_pay].max() / tmax * 100:.0f} % of the {tmax} N m limit, "
        f"with the platform at rest.\n"
    )

    # ---- 3
    t3 = time.perf_counter()
    res, Xg, U = peak_torques(robot, m_pay)
    err, nchk = check_against_library(robot, m_pay, Xg, U, res)
    t3 = time.perf_counter() - t3
    w("## 3. Peak joint torque at 4.2 G and 9 G\n")
    w(
        f"m_tp = {m_pay:.2f} kg (7.28 kg + 200 g); the ψ = 0 grid above ({Xg.shape[0]} poses); {U.shape[0]} unit "
        f"acceleration directions u (Fibonacci sphere + the 6 axes; translational, ψ̈ = 0), Ẍ = a u with "
        f"a = 4.2 G or 9 G (G = {robot.g} m/s²); Ẋ = v u with v ∈ [0, {SPEEDS[-1]:g}] m/s (the throw speed ≈ 3.8 m/s "
        f"lies inside). For a fixed u, τ is affine in v², so the max over v is exact at v = 0 or v = {SPEEDS[-1]:g} "
        f"— those two ends are swept (a negative v gives the same torque).\n"
    )
    w(
        "τ = M(q) q̈ + C(q, q̇) q̇ + G(q) with q̇ = K Ẋ, q̈ = K Ẍ + K̇ Ẋ, split into four parts: "
        "**arm inertia** I_arm K Ẍ, **platform inertia** Jᵀ M_ip Ẍ, **gravity** G(q), **velocity terms** I_arm K̇ Ẋ "
        "(the platform's Coriolis term Jᵀ M_ip J̇ q̇ cancels against the J̇ part of Jᵀ M_ip J q̈, so in this split "
        "only the arms carry a velocity term).\n"
    )
    w(
        f"Check against the library: {nchk} samples ({N_CHECK} random poses/directions/accelerations with v uniform in "
        f"[0, {SPEEDS[-1]:g}] m/s, plus every case in the table) re-evaluated with "
        f"`dj.inverse_dynamics(robot, q, qd, qdd, m_tp)` (q, q̇, q̈ from `dj.ik_derivatives`): "
        f"max |Δτ| = {err:.1e} N m.\n"
    )
    rows = []
    for r in res:
        for cc in r["cases"]:
            rows.append(
                [
                    f"{r['aG']:g} G ({r['a']:.1f} m/s²)",
                    f"{cc['v']:g}",
                    f"**{cc['peak']:.1f}**",
                    f"{cc['peak_lib']:.1f}",
                    f"({cc['X'][0]:+.3f}, {cc['X'][1]:+.3f}, {cc['X'][2]:+.3f})",
                    f"({cc['u'][0]:+.2f}, {cc['u'][1]:+.2f}, {cc['u'][2]:+.2f})",
                    f"q{cc['joint'] + 1}",
                ]
                + [f"{cc['parts'][k]:+.1f}" for k in ("arm", "plat", "grav", "vel")]
            )
    w(
        md_table(
            [
                "acceleration",
                "v (m/s)",
                "max abs(τ_i) (N m)",
                "by dj.inverse_dynamics",
                "worst pose (x, y, z) m",
                "direction u",
                "joint",
                "arm inertia",
                "platform inertia",
                "gravity",
                "velocity",
            ],
            rows,
        )
        + "\n"
    )
    for r in res:
        wc = r["worst"]
        tot = sum(abs(v) for v in wc["parts"].values())
        w(
            f"- **{r['aG']:g} G: peak {r['peak']:.1f} N m** (joint side, at v = {wc['v']:g} m/s, joint q{wc['joint'] + 1}); "
            f"shares of the worst case: "
            + ", ".join(
                f"{n} {wc['parts'][k]:+.1f} N m ({abs(wc['parts'][k]) / tot * 100:.0f} %)"
                for k, n in (
                    ("arm", "arm inertia"),
                    ("plat", "platform inertia"),
                    ("grav", "gravity"),
                    ("vel", "velocity terms"),
                )
            )
            + f". Exact maximum at v = 0 over the whole sphere (a ‖(I_arm K + m_tp Jᵀ)_i‖ + |G_i|, no sampling): "
            f"{r['bound_v0']:.1f} N m, so direction sampling misses at most "
            f"{max(r['bound_v0'] - r['cases'][0]['peak'], 0.0):.2f} N m. Max joint acceleration {r['qddmax']:.0f} rad/s²."
        )
    w("")
    for r in res:
        w(f"### max abs(τ_i) per cell at {r['aG']:g} G (N m, joint side; worst over azimuth, direction, speed)\n")
        w(cell_table(r["cell"], lambda v: f"{v:.1f}", "z (m)") + "\n")

    # ---- 4
    margins = sorted({0.30, margin, 0.40})
    gd = gear_decision(robot, res, margins)
    w("## 4. Gear ratio\n")
    w(
        f"Limit: {tmax} N m per actuator, read as motor side. Motor torque = joint torque / N (ideal reducer, "
        f"efficiency 1). Margin m: the feed-forward peak must stay under (1 − m) × {tmax} N m, leaving m of the "
        f"limit for feedback and noise.\n"
    )
    for d in gd:
        w(
            f"- **Direct drive (N = 1) at {d['aG']:g} G**: peak {d['peak']:.1f} N m = {d['dd_ratio']:.1f} × the "
            f"{tmax} N m limit → {'cannot' if d['peak'] > tmax else 'can'} carry the platform"
            + (
                " (even the best cell, " + f"{res[gd.index(d)]['cell'].min():.1f} N m, is "
                f"{res[gd.index(d)]['cell'].min() / tmax:.1f} × the limit)."
                if d["peak"] > tmax
                else "."
            )
        )
    w("")
    w(
        "Two readings of the reducer: *as modelled* — the simulator's I_arm counts I_act = "
        f"{robot.I_act} kg m² once on the joint side (this is what `dj.T3KR(gear_ratio=N)` simulates); "
        "*reflected* — Table 1's I_act is the rotor inertia behind the reducer, so it weighs N² I_act on the joint "
        "side and the motor torque is τ_load/N + N I_act q̈ (τ_load = τ without the I_act q̈ part), which has a "
        "minimum over N.\n"
    )
    rows = []
    for N in GEAR_SERIES:
        rw = [f"{N}"]
        rw += [f"{r['peak'] / N:.1f} ({r['peak'] / N / tmax * 100:.0f} %)" for r in res]
        rw += [f"{d['refl'][N]:.1f} ({d['refl'][N] / tmax * 100:.0f} %)" if N in d["refl"] else "—" for d in gd]
        rows.append(rw)
    w("Peak motor-side torque in N m (and % of the limit):\n")
    w(
        md_table(["N"] + [f"as modelled, {r['aG']:g} G" for r in res] + [f"reflected, {d['aG']:g} G" for d in gd], rows)
        + "\n"
    )
    rows = []
    for d in gd:
        for m in margins:
            e = d[m]
            rows.append(
                [
                    f"{d['aG']:g} G",
                    f"{m * 100:.0f} %",
                    f"{e['budget']:.1f}",
                    f"{e['need']:.2f}",
                    f"{e['n_int']}",
                    _fmt_n(e["n_round"]),
                    _fmt_n(e["n_refl"]),
                    _fmt_n(e["n_refl_round"]),
                ]
            )
    w(
        md_table(
            [
                "acceleration",
                "margin",
                "budget (N m)",
                "N needed (as modelled)",
                "smallest integer N",
                "smallest round N",
                f"smallest integer N ≤ {N_GRID[-1]} (reflected)",
                "smallest round N (reflected)",
            ],
            rows,
        )
        + "\n"
    )
    for d in gd:
        w(
            f"- Reflected, {d['aG']:g} G: the best ratio is N = {d['n_opt']} with {d['t_opt']:.1f} N m "
            f"({d['t_opt'] / tmax * 100:.0f} % of the limit, margin {(1 - d['t_opt'] / tmax) * 100:.0f} %)."
        )
    w("")
    d9, d42 = gd[-1], gd[0]
    rec = d9[margin]["n_round"]
    pk9, pk42 = res[-1]["peak"], res[0]["peak"]
    refl9 = d9["refl"].get(rec)
    w(
        f"**Recommendation** (9 G, {margin * 100:.0f} % margin, round series {', '.join(map(str, GEAR_SERIES))}): "
        f"**N = {rec}** (smallest integer {d9[margin]['n_int']}; N = {d9[0.30]['n_round']} is the bare 30 % edge: "
        f"{pk9 / d9[0.30]['n_round'] / tmax * 100:.0f} % of the limit, i.e. a margin of "
        f"{(tmax / (pk9 / d9[0.30]['n_round']) - 1) * 100:.0f} % if counted relative to the peak instead). "
        f"At N = {rec} the worst-case feed-forward motor torque is {pk9 / rec:.1f} N m at 9 G "
        f"({pk9 / rec / tmax * 100:.0f} % of {tmax} N m, margin {(1 - pk9 / rec / tmax) * 100:.0f} %) and "
        f"{pk42 / rec:.1f} N m at 4.2 G ({pk42 / rec / tmax * 100:.0f} %) as modelled"
        + (
            f"; counting the reflected rotor inertia N² I_act it is {refl9:.1f} N m at 9 G "
            f"({refl9 / tmax * 100:.0f} %, margin {(1 - refl9 / tmax) * 100:.0f} %) and "
            f"{d42['refl'][rec]:.1f} N m at 4.2 G ({d42['refl'][rec] / tmax * 100:.0f} %)"
            if refl9 is not None
            else ""
        )
        + f". The current default gear_ratio = {robot.gear_ratio:g} gives {pk9 / float(robot.gear_ratio):.1f} N m "
        f"({pk9 / float(robot.gear_ratio) / tmax * 100:.0f} %) at 9 G as modelled: over the limit in the worst case. "
        f"If the rotor inertia is reflected, no ratio keeps a {margin * 100:.0f} % margin at 9 G over this whole grid "
        f"(best: N = {d9['n_opt']}, {d9['t_opt'] / tmax * 100:.0f} %), so N ≈ {rec} is also the inertia-matched choice; "
        f"the margin then has to come from the task using less than the worst corner. "
        f"Not applied: the robot default is left unchanged.\n"
    )
    if rec in N_GRID:
        iN = int(np.where(N_GRID == rec)[0][0])
        w(
            f"Reflected reading at N = {rec}, 9 G: peak motor torque per cell (N m, worst over azimuth, direction, "
            f"speed; cells over the {(1 - margin) * tmax:.1f} N m budget are marked *):\n"
        )
        budget = (1 - margin) * tmax
        w(cell_table(res[-1]["mot_cell"][..., iN], lambda v: f"{v:.1f}" + ("*" if v > budget else ""), "z (m)") + "\n")
    w(
        "Caveats: a worst case — every grid pose, including the rim r = 0.35 m and both ends of the z range, with the full "
        "acceleration in the worst direction and up to 4 m/s collinear with it; the P&T reference visits a subset. "
        "Reducer efficiency and friction (neglected, Assumption 3) would raise the motor torque.\n"
    )
    w(
        f"Run time: {time.perf_counter() - t0:.1f} s of computation (item 3 sweep and library check: {t3:.1f} s), "
        f"{jax.devices()[0].platform.upper()}, {os.cpu_count()} cores."
    )
    summary = dict(
        cond_J=max(p0["cond_J"].max(), pt["cond_J"].max()),
        cond_t=max(p0["cond_t"].max(), pt["cond_t"].max()),
        G=G[m_pay].max(),
        peak42=pk42,
        peak9=pk9,
        rec=rec,
        n_opt=d9["n_opt"],
        t_opt=d9["t_opt"],
        err=err,
    )
    return "\n".join(L) + "\n", summary


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    ap = output.parser(PROG, __doc__, json=False)
    ap.add_argument("--out", default="docs/workspace.md", help="markdown output path ('-' for stdout)")
    ap.add_argument("--overwrite", action="store_true", help="replace an existing --out file (never a link)")
    ap.add_argument(
        "--margin",
        type=cli.finite_float,
        default=0.35,
        help="fraction of tau_max kept free for feedback/noise in the gear recommendation (default 0.35)",
    )
    args = ap.parse_args(argv)
    if not 0.0 <= args.margin < 1.0:
        raise cli.UsageError(f"--margin must be in [0, 1), got {args.margin}")
    if args.out != "-":
        cli.check_output_file(args.out, args.overwrite, "--out")  # nothing replaced without --overwrite
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    t0 = time.perf_counter()
    cmd = (
        "python -m benchmarks.model_report --out "
        + args.out
        + (f" --margin {args.margin:g}" if args.margin != 0.35 else "")
    )
    text, s = build_report(dj.T3KR(), cmd, args.margin)
    if args.out == "-":
        sys.stdout.write(text)
    else:
        with cli.atomic_open(args.out) as fh:
            fh.write(text)
    print(
        f"worst cond(J) {s['cond_J']:.1f}, worst cond(J_t) {s['cond_t']:.2f}, max holding {s['G']:.1f} N m, "
        f"peak joint torque {s['peak42']:.1f} N m @4.2 G / {s['peak9']:.1f} N m @9 G, recommended gear ratio "
        f"{s['rec']} (reflected-inertia optimum N = {s['n_opt']}: {s['t_opt']:.1f} N m), check |dtau| "
        f"{s['err']:.1e}; {time.perf_counter() - t0:.1f} s" + ("" if args.out == "-" else f" -> {args.out}"),
        file=sys.stderr,
    )


if __name__ == "__main__":
    sys.exit(main())
