"""Why identification closes the loop: the logged command replayed open loop drifts.

    python -m benchmarks.identify_replay --log out/log/log.csv --plant out/plant.json

Replays the log's commanded torque through the plant of the scenario file (its true plant) and
through the same plant with I_arm 1 % higher, and prints the joint error against the log's true
joints after 0.01, 0.1, 0.5, 1 and 4 s; then the same for the closed loop (the log's law and
gains), whose error stays bounded (docs/RESULTS.md section 10).
"""

from __future__ import annotations

import argparse
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np


def replay(robot, sc, task, tau_cmd, n_sub=1):
    """True joints q (N, 4) of the plant driven open loop by tau_cmd (N, 4)."""
    from dcaljax.closed_loop import _plant
    from dcaljax.dynamics import _M_ip
    from dcaljax.kinematics import chain_angles, chain_constants, chain_rates, chain_state, inverse_kinematics
    from dcaljax.scenarios import DELAY_MAX
    from dcaljax.simulation import _hold_torque, _motor_link

    dtype = task.dt.dtype
    one = jnp.ones(4, dtype)
    ch = chain_constants(robot, dtype)
    m_tp = robot.m_ip0 + jnp.where(task.obj >= 0, sc.payloads[jnp.maximum(task.obj, 0)], 0.0)
    X0, Xd0 = task.X[0], task.Xd[0]
    rest = _hold_torque(robot, X0, m_tp[0], dtype) + sc.tau_dist
    J_m, I_l = (jnp.asarray(v, dtype) for v in _motor_link(robot, sc, jnp))
    k = jnp.asarray(sc.joint_stiffness, dtype)
    P = dict(
        k=k,
        c=jnp.asarray(sc.joint_damping, dtype),
        rigid=jnp.isinf(k),
        J_m=J_m * one,
        I_l=I_l * one,
        ideal=jnp.isinf(sc.torque_bw_hz),
        w_c=2 * jnp.pi * sc.torque_bw_hz,
        d=jnp.asarray(sc.delay_steps).astype(jnp.int32),
    )
    p0 = dict(
        theta=inverse_kinematics(robot, X0) + (rest - sc.tau_dist) / k,
        thetad=chain_rates(ch, chain_state(ch, X0), Xd0)[0],
        tau_a=rest,
        buf=jnp.broadcast_to(rest, (DELAY_MAX, 4)),
    )
    plant = partial(
        _plant,
        ch=ch,
        sc=sc,
        P=P,
        I_true=(J_m + I_l) * one,
        g_m_req=robot.g * robot.m_req * one,
        grav=jnp.zeros(4, dtype).at[2].set(robot.g),
        dt=task.dt,
        n_sub=n_sub,
    )

    def body(c, xs):
        X, Xd, p = c
        tau, mk = xs
        Xn, Xdn, p, _ = plant(X, Xd, p, tau, _M_ip(robot, mk, dtype))
        return (Xn, Xdn, p), chain_angles(chain_state(ch, X))

    return jax.lax.scan(body, (X0, Xd0, p0), (jnp.asarray(tau_cmd), m_tp))[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", required=True)
    ap.add_argument("--plant", required=True)
    a = ap.parse_args(argv)
    import dcaljax as dj
    from dcaljax import cli

    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    from dcaljax.closed_loop import closed_loop
    from dcaljax.trajectory import pick_and_throw

    log = dj.load_log(a.log)
    rb, sc = dj.load_robot(a.plant), dj.load_scenario(a.plant)
    task = pick_and_throw(sc.a_max, rb, n_steps=log.t.shape[0])
    gains = {k: float(v) for k, v in log.header["gains"].items()}
    rb1 = rb.replace(I_r=rb.I_r + 0.01 * rb.I_arm)
    idx = [int(round(t / log.header["dt"])) for t in (0.01, 0.1, 0.5, 1.0, 4.0)]
    rows = {
        "replay, true plant": replay(rb, sc, task, log.tau_cmd),
        "replay, I_arm +1 %": replay(rb1, sc, task, log.tau_cmd),
    }
    for name, r in (("closed loop, true plant", rb), ("closed loop, I_arm +1 %", rb1)):
        rows[name] = closed_loop(
            r,
            log.header["controller"],
            gains,
            sc,
            jax.random.key(log.header["seed"]),
            task,
            log.header["controller_I_arm"],
        ).q
    print("| run | " + " | ".join(f"max abs(q - q_log) to {t} s (rad)" for t in (0.01, 0.1, 0.5, 1.0, 4.0)) + " |")
    print("|---|" + "---:|" * len(idx))
    for name, q in rows.items():
        e = np.abs(np.asarray(q) - log.q)
        e = np.where(np.isfinite(e), e, np.inf)
        print(f"| {name} | " + " | ".join(f"{np.max(e[: i + 1]):.3g}" for i in idx) + " |")


if __name__ == "__main__":
    main()
