"""The hardware plant (S1-hw, S2-hw): its modes, its cost, and gains on it (docs/RESULTS.md section 7).

    python -m benchmarks.hw_plant modes                  first joint modes, damping, omega dt
    python -m benchmarks.hw_plant speed                  steps/s, rigid vs hw plant, one process
    python -m benchmarks.hw_plant evaluate [NAME=FILE ...]   RMSE_Tc, peak torque on S1, S2, S1-hw, S2-hw
    python -m benchmarks.hw_plant robustness FILE        perturbed S1-hw / S2-hw for one gains file
    python -m benchmarks.hw_plant deflection FILE        RMSE_Tc against the joint deflection tau / k

evaluate always includes Table 2 and Table 2 with K x 0.1 (the law of each file is read from
it; rdcal_ag for the built-in ones). Gains for the hardware plant are tuned by the tuner itself:
`python -m tune.optimize` (its default plant is S1-hw / S2-hw with training draws, dcaljax/tuning/families.py).
"""

from __future__ import annotations

import argparse
import os
import time

import jax
import jax.numpy as jnp
import numpy as np

import dcaljax as dj
from dcaljax import cli
from dcaljax.sim.scenarios import hardware
from dcaljax.sim.plant import OMEGA_H, substeps_for
from dcaljax.model.trajectory import DT, default_horizon

from .timing import machine, rate, fmt_rate

KEYS = (1000, 1001, 1002)  # evaluation noise seeds, as in docs/RESULTS.md
SCENARIOS = ("S1", "S2", "S1-hw", "S2-hw")


def _gains_k01(law):
    g = dict(dj.paper_gains(law))
    return {**g, "K": 0.1 * g["K"]}


# ------------------------------------------------------------------------------ modes


@jax.jit
def _link_mass(robot, X, m_tp, I_l):
    """M_l(q) = I_l + J^T M_ip J at pose X (J = K^-1 from the closed-form IK Jacobian)."""
    J = jnp.linalg.inv(dj.ik_jacobian(robot, X))
    M_ip = jnp.stack([m_tp, m_tp, m_tp, robot.i_ip + 0 * m_tp])
    return I_l * jnp.eye(4) + J.T @ (M_ip[:, None] * J)


def joint_modes(robot, sc, X, m_tp):
    """Undamped elastic modes of the two-mass joints linearised at pose X (gravity and velocity
    terms left out): (frequencies Hz (4,), modal damping ratios (4,)). Masses
    diag(J_m) (rotors) and M_l(q) = I_l + J^T M_ip J (link side), stiffness k [[I, -I], [-I, I]],
    damping c [[I, -I], [-I, I]]."""
    J_m = (
        float(robot.gear_ratio) ** 2 * float(robot.I_act) if float(sc.I_act_motor_side or 0) > 0 else float(robot.I_act)
    )
    I_l = float(robot.I_arm) - float(robot.I_act)
    M_l = np.asarray(_link_mass(robot, X, m_tp, I_l))
    M = np.zeros((8, 8))
    M[:4, :4] = J_m * np.eye(4)
    M[4:, 4:] = M_l
    S = np.block([[np.eye(4), -np.eye(4)], [-np.eye(4), np.eye(4)]])
    k, c = float(sc.joint_stiffness), float(sc.joint_damping or 0.0)
    L = np.linalg.cholesky(M)
    Li = np.linalg.inv(L)
    w2, V = np.linalg.eigh(Li @ (k * S) @ Li.T)
    phi = Li.T @ V  # mass-normalised mode shapes
    idx = np.argsort(w2)[4:]  # the 4 rigid-body modes (w = 0) dropped
    w = np.sqrt(w2[idx])
    zeta = np.array([phi[:, i] @ (c * S) @ phi[:, i] / (2 * wi) for i, wi in zip(idx, w)])
    return w / (2 * np.pi), zeta


def cmd_modes(a):
    robot = dj.T3KR()
    task = dj.pick_and_throw(4.2 * dj.model.robot.G0, robot, n_steps=default_horizon())
    idx = np.flatnonzero(np.asarray(task.mask))[::100]
    m_tp = robot.m_ip0 + np.where(
        np.asarray(task.obj) >= 0, np.asarray(dj.scenario("S1").payloads)[np.maximum(np.asarray(task.obj), 0)], 0.0
    )
    for label, sc in (
        (
            "S1-hw (I_act as rotor, N^2 I_act = %.4f kg m^2)" % (float(robot.gear_ratio) ** 2 * robot.I_act),
            dj.scenario("S1-hw"),
        ),
        ("I_act joint side (0.000969 kg m^2), same k, c", dj.scenario("S1-hw", I_act_motor_side=0.0)),
    ):
        f0, z0 = joint_modes(robot, sc, task.X[0], robot.m_ip0)
        fs = np.array([joint_modes(robot, sc, task.X[i], m_tp[i])[0] for i in idx])
        n = substeps_for(robot, sc)
        J_m = float(robot.gear_ratio) ** 2 * robot.I_act if float(sc.I_act_motor_side) > 0 else robot.I_act
        w_max = np.sqrt(float(sc.joint_stiffness) * (1 / J_m + 1 / (robot.I_arm - robot.I_act)))
        print(label)
        print(
            f"  at P0, 7.28 kg: modes {', '.join(f'{v:.1f}' for v in f0)} Hz; damping ratios "
            f"{', '.join(f'{v * 100:.1f} %' for v in z0)}"
        )
        print(
            f"  over the S1 task ({len(idx)} poses, with payloads): first mode {fs[:, 0].min():.1f}-"
            f"{fs[:, 0].max():.1f} Hz, highest {fs[:, -1].min():.1f}-{fs[:, -1].max():.1f} Hz"
        )
        print(
            f"  bound omega_max = sqrt(k (1/J_m + 1/I_l)) = {w_max:.0f} rad/s ({w_max / 2 / np.pi:.0f} Hz): "
            f"omega_max dt = {w_max * DT:.3f} at dt = 0.4 ms -> {n} RK4 substep(s) (omega h <= {OMEGA_H})"
        )
        print(f"  Nyquist of the 0.4 ms loop: {0.5 / DT:.0f} Hz")
        for law in ("dcal", "rdcal_ag"):
            out = dj.simulate(robot, law, _gains_k01(law), sc, jax.random.key(1000), task, record=False)
            print(
                f"  {law}, Table 2 with K x 0.1, full S1 task, {n} substep(s): "
                + ("diverged" if bool(out.diverged) else f"RMSE_Tc {float(dj.rmse_cartesian(out)):.4f} mm")
            )


# ------------------------------------------------------------------------------ speed


def cmd_speed(a):
    robot = dj.T3KR()
    law, g = "rdcal_ag", _gains_k01("rdcal_ag")
    task = dj.pick_and_throw(4.2 * dj.model.robot.G0, robot, n_steps=default_horizon())
    n = int(task.t.shape[0])
    hw = hardware()
    cases = {
        "rigid (S1)": dj.scenario("S1"),
        "hw (S1-hw)": dj.scenario("S1-hw"),
        "delay only": dj.scenario("S1", delay_steps=hw["delay_steps"]),
        "current loop only": dj.scenario("S1", torque_bw_hz=hw["torque_bw_hz"]),
        "encoder only": dj.scenario("S1", encoder_counts=hw["encoder_counts"]),
        "two-mass joints only": dj.scenario(
            "S1", joint_stiffness=hw["joint_stiffness"], joint_damping=hw["joint_damping"], I_act_motor_side=1.0
        ),
    }
    fns = {}
    for name, sc in cases.items():
        f = jax.jit(lambda k, sc=sc: dj.simulate(robot, law, g, sc, k, task, record=False).summary.se_cart)
        t0 = time.perf_counter()
        jax.block_until_ready(f(jax.random.key(0)))
        fns[name] = f
        print(f"compiled {name} in {time.perf_counter() - t0:.1f} s", flush=True)
    ts = {name: [] for name in cases}
    for r in range(a.repeats):  # interleaved, so that load changes hit every case alike
        for name, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(jax.random.key(r)))
            ts[name].append(time.perf_counter() - t0)
    m = machine()
    print(
        f"one full S1 rollout ({n} steps), {law}, record=False, {a.repeats} interleaved runs; "
        f"{m.get('cpu', '?')}, load {os.getloadavg()[0]:.2f}"
    )
    base = np.median(ts["rigid (S1)"])
    for name, t in ts.items():
        print(f"  {name:22s} {fmt_rate(rate(n, t), ' steps/s')}  time/step x{np.median(t) / base:.2f}")


# ------------------------------------------------------------------------------ evaluate


def rollouts(robot, law, g, sc, keys=KEYS):
    """RMSE_Tc (mm), peak motor torque (N m), diverged over the noise keys (vmapped, full task)."""
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=default_horizon())
    ks = jnp.stack([jax.random.key(k) for k in keys])
    out = jax.vmap(lambda k: dj.simulate(robot, law, g, sc, k, task, record=False))(ks)
    rm = np.asarray(jax.vmap(dj.rmse_cartesian)(out))
    pk = np.asarray(jax.vmap(dj.peak_torque)(out)).max(-1)
    return rm, pk, np.asarray(out.diverged)


def fmt(rm, pk, dv):
    if dv.any():
        return f"diverged ({int(dv.sum())}/{dv.size})", "—"
    return f"{rm.mean():.4f} ± {rm.std():.4f}", f"{pk.max():.1f}"


def load(spec):
    """(name, law, gains) of "NAME=path" or "path" (name: the file's folder)."""
    name, _, path = spec.rpartition("=")
    law, g = dj.load_gains(path)
    return name or os.path.basename(os.path.dirname(os.path.abspath(path))), law, g


def cmd_evaluate(a):
    robot = dj.T3KR()
    sets = [
        ("Table 2", "rdcal_ag", dict(dj.paper_gains("rdcal_ag"))),
        ("Table 2, K x 0.1", "rdcal_ag", _gains_k01("rdcal_ag")),
        ("DCAL Table 2, K x 0.1", "dcal", _gains_k01("dcal")),
    ] + [load(s) for s in a.gains]
    print(
        f"RMSE_Tc [mm] mean ± std over noise keys {KEYS}, peak motor torque [N m] (limit "
        f"{float(robot.tau_max)}), full task"
    )
    print(
        "| gains | law | " + " | ".join(f"RMSE_Tc {s}" for s in SCENARIOS) + " | peak " + " / ".join(SCENARIOS) + " |"
    )
    print("|---|---|" + "---|" * (len(SCENARIOS) + 1))
    for name, law, g in sets:
        cells = [fmt(*rollouts(robot, law, g, dj.scenario(s))) for s in SCENARIOS]
        print(
            f"| {name} | {law} | " + " | ".join(c[0] for c in cells) + " | " + " / ".join(c[1] for c in cells) + " |",
            flush=True,
        )


# ------------------------------------------------------------------------------ robustness


def perturbations():
    hw = hardware()
    return {
        "nominal": {},
        f"delay {hw['delay_steps']} -> {hw['delay_steps'] + 1}": dict(delay_steps=hw["delay_steps"] + 1),
        "stiffness -30 %": dict(joint_stiffness=0.7 * hw["joint_stiffness"]),
        "current loop 1/2": dict(torque_bw_hz=0.5 * hw["torque_bw_hz"]),
        "I_arm error 10 % -> 20 %": dict(I_arm_error=0.20),
        "all four at once": dict(
            delay_steps=hw["delay_steps"] + 1,
            joint_stiffness=0.7 * hw["joint_stiffness"],
            torque_bw_hz=0.5 * hw["torque_bw_hz"],
            I_arm_error=0.20,
        ),
    }


def cmd_robustness(a):
    robot = dj.T3KR()
    name, law, g = load(a.gains)
    print(
        f"{name} ({law}); RMSE_Tc [mm] mean ± std over keys {KEYS}; peak motor torque [N m] "
        f"(limit {float(robot.tau_max)}); ratio = RMSE / nominal RMSE"
    )
    print("| perturbation | RMSE_Tc S1-hw | ratio | peak S1-hw | RMSE_Tc S2-hw | ratio | peak S2-hw | diverged |")
    print("|---|---|---|---|---|---|---|---|")
    nom = {}
    for label, kw in perturbations().items():
        row, div = [], 0
        for s in ("S1-hw", "S2-hw"):
            rm, pk, dv = rollouts(robot, law, g, dj.scenario(s, **kw))
            nom.setdefault(s, rm.mean())
            div += int(dv.sum())
            row += [fmt(rm, pk, dv)[0], "—" if dv.any() else f"{rm.mean() / nom[s]:.2f}", fmt(rm, pk, dv)[1]]
        print(f"| {label} | " + " | ".join(row) + f" | {div}/{2 * len(KEYS)} |", flush=True)


# ------------------------------------------------------------------------------ deflection


def cmd_deflection(a):
    """How much of RMSE_Tc the motor encoder cannot see: the joint deflection tau_j / k
    (quasi-static: the spring carries the applied torque), mapped to the platform by J."""
    robot = dj.T3KR()
    name, law, g = load(a.gains)
    print(f"{name} ({law}), key {KEYS[0]}: RMSE_Tc against the RMS of the quasi-static deflection J tau_j / k")
    for s in ("S1-hw", "S2-hw"):
        sc = dj.scenario(s)
        task = dj.pick_and_throw(sc.a_max, robot, n_steps=default_horizon())
        out = dj.simulate(robot, law, g, sc, jax.random.key(KEYS[0]), task)
        dq = (out.tau_applied - sc.tau_dist) / sc.joint_stiffness
        dX = jax.vmap(lambda X, d: jnp.linalg.solve(dj.ik_jacobian(robot, X), d))(out.X, dq)[:, :3]
        m = np.asarray(out.mask) > 0
        rms = 1e3 * np.sqrt(np.mean(np.sum(np.asarray(dX)[m] ** 2, -1)))
        print(f"  {s}: RMSE_Tc {float(dj.rmse_cartesian(out)):.4f} mm, deflection RMS {rms:.4f} mm")


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m benchmarks.hw_plant", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    sub.add_parser("modes")
    sp = sub.add_parser("speed")
    sp.add_argument("--repeats", type=int, default=7)
    ev = sub.add_parser("evaluate")
    ev.add_argument("gains", nargs="*", help="NAME=path/gains.json (or a path)")
    ro = sub.add_parser("robustness")
    ro.add_argument("gains")
    de = sub.add_parser("deflection")
    de.add_argument("gains")
    a = p.parse_args(argv)
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    {
        "modes": cmd_modes,
        "speed": cmd_speed,
        "evaluate": cmd_evaluate,
        "robustness": cmd_robustness,
        "deflection": cmd_deflection,
    }[a.cmd](a)


if __name__ == "__main__":
    main()
