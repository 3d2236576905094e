"""Why identification closes the loop: the logged command replayed open loop drifts.

    python -m benchmarks.identify_replay --log out/log/log.csv --plant out/plant.json

Replays the log's commanded torque through the plant of the scenario file (its true plant) and
through the same plant with I_arm 1 % higher, and prints the joint error against the log's true
joints after 0.01, 0.1, 0.5, 1 and 4 s; then the same for the closed loop (the log's law and
gains), whose error stays bounded (docs/RESULTS.md section 10).
"""

from __future__ import annotations

import argparse
import jax
import jax.numpy as jnp
import numpy as np


def replay(robot, sc, task, tau_cmd, n_sub=1):
    """True joints q (N, 4) of simulate's plant (dcaljax.sim.plant) driven open loop by tau_cmd (N, 4)."""
    from dcaljax.model.dynamics import platform_mass
    from dcaljax.model.kinematics import chain_angles, chain_constants, chain_state
    from dcaljax.sim.plant import make_plant, plant_init, plant_step

    dtype = task.dt.dtype
    ch = chain_constants(robot, dtype)
    P = make_plant(robot, sc, ch, task.dt, n_sub)
    m_tp = robot.m_ip0 + jnp.where(task.obj >= 0, sc.payloads[jnp.maximum(task.obj, 0)], 0.0)
    s0, _ = plant_init(P, task.X[0], task.Xd[0], m_tp[0])

    def body(c, xs):
        X, Xd, s = c
        tau, mk = xs
        cs = chain_state(ch, X)
        Xn, Xdn, s, _ = plant_step(P, X, Xd, cs, s, tau, platform_mass(robot, mk, dtype))
        return (Xn, Xdn, s), chain_angles(cs)

    return jax.lax.scan(body, (task.X[0], task.Xd[0], s0), (jnp.asarray(tau_cmd), m_tp))[1]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", required=True)
    ap.add_argument("--plant", required=True)
    a = ap.parse_args(argv)
    import dcaljax as dj
    from dcaljax import cli

    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    from dcaljax.studies.closed_loop import closed_loop
    from dcaljax.model.trajectory import pick_and_throw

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
