"""The checks docs/RESULTS.md section 2 uses to rule out causes of the Table 2 ringing.

    python -m benchmarks.ablations

1. perfect model (no I_arm error, no noise, no payload, m_hat(0) = m_tp, K = 0), full S1 task:
   what integration, sampling and the sensor loop alone cost, per law;
2. DCAL with Table 2 gains at dt = 0.4 ms and 0.1 ms (same task path, 4x the samples);
3. Table 2's torque gains read as motor-side gains: multiplied by N^2 on the joint side.
"""

import sys

import jax

import dcaljax as dj
from dcaljax import cli
from dcaljax.model.trajectory import DT, default_horizon

from . import output

PROG = "python -m benchmarks.ablations"

TORQUE_GAINS = ("Lambda_p", "Lambda_v", "sigma", "beta", "Lambda_pm", "Lambda_p_bar", "Lambda_vm", "Lambda_v_bar")


def rmse(robot, law, g, sc, task, key=jax.random.key(1000)):
    out = dj.simulate(robot, law, g, sc, key, task, record=False)
    return "diverged" if bool(out.diverged) else f"{float(dj.rmse_cartesian(out)):.6g} mm"


def main(argv=None) -> int:
    return output.run(PROG, _main, argv)


def _main(argv) -> int:
    output.parser(PROG, __doc__, json=False).parse_args(argv)  # --help, and no stray argument
    cli.use_float64()  # the programs' precision (DCALJAX_X64=0: float32), before any JAX array
    robot = dj.T3KR()
    s1 = dj.scenario("S1")
    task = dj.pick_and_throw(s1.a_max, robot, n_steps=default_horizon())
    perfect = dj.make_scenario(s1.a_max, payloads=0.0, I_arm_error=0.0, noise_std=0.0, m_hat0=robot.m_ip0)
    print("1. perfect model, K = 0, S1 (RMSE_Tc):")
    for law in dj.sim.controllers.PAPER:
        print(f"   {law:13s} {rmse(robot, law, {**dj.paper_gains(law), 'K': 0.0}, perfect, task)}")
    print("2. DCAL, Table 2, S1, key 1000:")
    for dt in (DT, DT / 4):
        n = int(round(default_horizon() * DT / dt))
        print(
            f"   dt = {dt * 1e3:.1f} ms  {rmse(robot, 'dcal', dj.paper_gains('dcal'), s1, dj.pick_and_throw(s1.a_max, robot, n_steps=n, dt=dt))}"
        )
    n2 = float(robot.gear_ratio) ** 2
    print(f"3. torque gains x N^2 = {n2:g}, S1:")
    for law in ("dcal", "rdcal_ag"):
        g = {k: v * n2 if k in TORQUE_GAINS else v for k, v in dj.paper_gains(law).items()}
        print(f"   {law:13s} {rmse(robot, law, g, s1, task)}")


if __name__ == "__main__":
    sys.exit(main())
