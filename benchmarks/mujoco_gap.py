"""The MuJoCo model gap (docs/MODEL.md, *MuJoCo plant*): the joint torques of the `full` mass model
(uniform forearm rods, nacelle bars and link as bodies) against the `paper` model (eq. 9 exactly)
along the S1 (4.2 G) and S2 (9 G) tasks with the task's payloads, by MuJoCo's exact inverse
dynamics at every `--every`-th sample of each task; the paper model's torques against dcaljax's
(W_u m_tp + I_arm qdd + g M_r cos q) and its exact accelerations against eq. (9) at random states;
and mj_step (RK4, 0.4 ms) for both mass models on the whole 11,586-sample horizon of S2 under dcaljax's
torques and a joint PD: its cost, the connect residual at every step and, for the paper model, the
joint angles against dcaljax's own RK4 plant under the same law.

    python -m benchmarks.mujoco_gap [--every N] [--json FILE [--overwrite]]
"""

from __future__ import annotations

import sys
import time

import numpy as np

from benchmarks import output

PROG = "python -m benchmarks.mujoco_gap"
TASKS = {"S1": 4.2, "S2": 9.0}  # a_max in G
KP, KD = 2e4, 300.0  # the rollouts' joint PD (N m/rad, N m s/rad)
N_STATES = 100  # random states of the forward check


def _torques(robot, m, task, idx):
    """MuJoCo's exact inverse torques (len(idx), 4) on the task's samples idx, with its payloads."""
    import mujoco

    from dcaljax.mujoco import exact

    d = mujoco.MjData(m)
    X, Xd, Xdd, pl = (np.asarray(a) for a in (task.X, task.Xd, task.Xdd, task.payload))
    return np.array([exact.inverse(robot, m, X[k], Xd[k], Xdd[k], pl[k], d=d) for k in idx])


def _dcaljax_torques(robot, task, idx):
    import jax
    import jax.numpy as jnp

    from dcaljax.model.dynamics import cartesian_regressor

    m_tp = robot.m_ip0 + task.payload[idx]
    W = jax.jit(jax.vmap(lambda X, Xdd: cartesian_regressor(robot, X, Xdd)))(task.X[idx], task.Xdd[idx])
    return np.asarray(m_tp[:, None] * W + robot.I_arm * task.qdd[idx] + robot.g * robot.m_req * jnp.cos(task.q[idx]))


def forward_error(robot, m, n=N_STATES, seed=0) -> dict:
    """Max relative error against eq. (9) of MuJoCo's exact Xdd and of mj_forward's (soft constraints) at n
    random states: poses uniform in the workspace of docs/workspace.md (radius 0.35 m, z in [-1, -0.65] m,
    |psi| <= 0.3), Xd ~ N(0, 1.5), torques ~ N(0, 100 N m), payloads in [0, 0.2] kg."""
    import jax
    import mujoco

    from dcaljax.model.dynamics import cartesian_forward_dynamics
    from dcaljax.mujoco import exact

    rng, d = np.random.default_rng(seed), mujoco.MjData(m)
    eq9 = jax.jit(lambda X, Xd, tau, m_tp: cartesian_forward_dynamics(robot, X, Xd, tau, m_tp))
    worst = dict(exact=0.0, mj_forward=0.0)
    for _ in range(n):
        rad, th = 0.35 * np.sqrt(rng.uniform()), rng.uniform(0, 2 * np.pi)
        X = np.array([rad * np.cos(th), rad * np.sin(th), rng.uniform(-1.0, -0.65), rng.uniform(-0.3, 0.3)])
        Xd, tau, pl = rng.normal(0, 1.5, 4), rng.normal(0, 100, 4), rng.uniform(0, 0.2)
        ref = np.asarray(eq9(X, Xd, tau, robot.m_ip0 + pl))
        Xdd = exact.forward(robot, m, X, Xd, tau, pl, d=d).Xdd
        mujoco.mj_forward(m, d)
        soft = exact.platform_acceleration(m, d, d.qacc.copy())
        for k, v in (("exact", Xdd), ("mj_forward", soft)):
            worst[k] = max(worst[k], float(np.max(np.abs(v - ref)) / np.max(np.abs(ref))))
    return worst


def dcaljax_rollout(robot, task, tau_ff):
    """Joint angles (n, 4) of dcaljax's RK4 plant under tau_ff + the joint PD (the same law as `rollout`)."""
    import jax
    import jax.numpy as jnp

    from dcaljax.model.dynamics import cartesian_forward_dynamics
    from dcaljax.model.kinematics import ik_derivatives
    from dcaljax.sim.plant import rk4

    m_tp, ff = robot.m_ip0 + task.payload, jnp.asarray(tau_ff)

    def step(c, k):
        X, Xd = c
        q, qd, _ = ik_derivatives(robot, X, Xd)
        tau = ff[k] + KP * (task.q[k] - q) + KD * (task.qd[k] - qd)
        return rk4(lambda x, v: cartesian_forward_dynamics(robot, x, v, tau, m_tp[k]), X, Xd, task.dt), q

    run = jax.jit(lambda: jax.lax.scan(step, (task.X[0], task.Xd[0]), jnp.arange(len(tau_ff)))[1])
    return np.asarray(run())


def gap(tau_paper, tau_full) -> dict:
    """Per joint and over all: peak |tau_paper|, max and RMS of tau_full - tau_paper (N m), max in % of
    the joint's own peak (all: of the overall peak)."""
    dt = tau_full - tau_paper
    peak = np.max(np.abs(tau_paper), 0)
    mx, rms = np.max(np.abs(dt), 0), np.sqrt(np.mean(dt**2, 0))
    rows = [dict(joint=str(j + 1), peak=peak[j], max=mx[j], rms=rms[j], pct=100 * mx[j] / peak[j]) for j in range(4)]
    rows.append(
        dict(joint="all", peak=peak.max(), max=mx.max(), rms=np.sqrt(np.mean(dt**2)), pct=100 * mx.max() / peak.max())
    )
    return {"rows": [{k: (float(v) if k != "joint" else v) for k, v in r.items()} for r in rows]}


def rollout(robot, m, task, tau_ff):
    """mj_step on the task's whole horizon (payloads switched as the task carries them) under tau_ff + the
    joint PD: (joint angles (n, 4), {microseconds per step (median, mean), seconds in mj_step and in the
    loop, max connect residual over every step})."""
    import mujoco

    from dcaljax.mujoco import mjcf, state

    d, L = mujoco.MjData(m), state.layout(m)
    state.set_state(robot, m, d, np.asarray(task.X[0]), np.asarray(task.Xd[0]))
    qr, qdr, pl = (np.asarray(a) for a in (task.q, task.qd, task.payload))
    n = len(tau_ff)
    steps, res, q = np.zeros(n), 0.0, np.zeros((n, 4))
    t0 = time.perf_counter()
    for k in range(n):
        q[k] = d.qpos[L.q]
        d.ctrl[:] = tau_ff[k] + KP * (qr[k] - d.qpos[L.q]) + KD * (qdr[k] - d.qvel[L.q])
        mjcf.set_payload(m, pl[k])
        t1 = time.perf_counter()
        mujoco.mj_step(m, d)
        steps[k] = time.perf_counter() - t1
        res = max(res, state.connect_residual(m, d, L))
    wall = time.perf_counter() - t0
    mjcf.set_payload(m, 0.0)
    t = dict(n=n, us_median=1e6 * np.median(steps), us_mean=1e6 * steps.mean(), step_s=steps.sum(), loop_s=wall)
    return q, {**t, "residual": res}


def _table(results):
    print(f"full - paper joint torques, MuJoCo exact inverse dynamics, every {results['every']} sample(s) of each task")
    print(f"{'task':5} {'joint':>5} {'peak N m':>9} {'max N m':>8} {'RMS N m':>8} {'max % peak':>10}")
    for name, r in results["gap"].items():
        for row in r["rows"]:
            print(
                f"{name:5} {row['joint']:>5} {row['peak']:9.1f} {row['max']:8.2f} {row['rms']:8.2f} {row['pct']:10.2f}"
            )
    for name, e in results["paper_vs_dcaljax"].items():
        print(f"{name}: paper model against dcaljax, max |d tau| = {e:.2e} N m over {results['samples'][name]} samples")
    f = results["forward"]
    print(
        f"paper model against eq. (9), {N_STATES} random states: max relative |d Xdd| = {f['exact']:.2e} "
        f"(exact solve), {f['mj_forward']:.2e} (mj_forward)"
    )
    print("mj_step, RK4 0.4 ms, the S2 horizon under dcaljax's torques + joint PD:")
    for name, t in results["timing"].items():
        print(
            f"  {name:5}: {t['us_median']:.1f} us/step median ({t['us_mean']:.1f} mean), {t['n']} steps: "
            f"{t['step_s']:.2f} s in mj_step, {t['loop_s']:.2f} s loop; connect residual {1e6 * t['residual']:.3f} um"
        )
    print(f"  paper against dcaljax's RK4 plant (same law): max |d q| = {results['rollout_dq']:.2e} rad")


def _main(argv) -> int:
    p = output.parser(PROG, __doc__)
    p.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th sample of each task (default 1)")
    a = p.parse_args(argv)
    from dcaljax import cli

    if a.every < 1:
        raise cli.UsageError(f"--every must be a positive integer, got {a.every}")
    json_path = output.check_json(a, PROG)
    cli.use_float64()
    import dcaljax as dj
    from dcaljax.mujoco import mjcf

    robot = dj.T3KR()
    models = {name: mjcf.model(robot, name) for name in ("paper", "full")}
    R = dict(every=a.every, gap={}, paper_vs_dcaljax={}, samples={}, timing={})
    R["forward"] = forward_error(robot, models["paper"])
    for name, g in TASKS.items():
        task = dj.pick_and_throw(g * dj.model.robot.G0)
        idx = np.flatnonzero(np.asarray(task.mask))[:: a.every]
        tau = {k: _torques(robot, m, task, idx) for k, m in models.items()}
        R["gap"][name] = gap(tau["paper"], tau["full"])
        R["paper_vs_dcaljax"][name] = float(np.max(np.abs(tau["paper"] - _dcaljax_torques(robot, task, idx))))
        R["samples"][name] = int(len(idx))
    tau_ff = _dcaljax_torques(robot, task, np.arange(task.t.shape[0]))  # S2's whole horizon
    q = {}
    for k, m in models.items():
        q[k], R["timing"][k] = rollout(robot, m, task, tau_ff)
    R["rollout_dq"] = float(np.max(np.abs(q["paper"] - dcaljax_rollout(robot, task, tau_ff))))
    _table(R)
    output.write_json(json_path, R, PROG)
    return 0


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


if __name__ == "__main__":
    sys.exit(main())
