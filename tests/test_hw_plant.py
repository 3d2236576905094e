"""Hardware plant: delay, current-loop lag, encoder counts, two-mass joints (docs/MODEL.md).

Physics by physics: energy of the free two-mass plant, its power balance, the stiff limit,
the exact shift of a pure delay, the exact lag response; absent fields vs off values; vmap
over mixed values; gradients; bad input.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import dcaljax as dj
from conftest import short_task
from dcaljax.model.dynamics import platform_mass, friction, two_mass_acceleration, two_mass_energy
from dcaljax.model.kinematics import chain_constants, chain_rates, chain_state
from dcaljax.sim.scenarios import DELAY_MAX, HW_FIELDS, HW_OFF, hardware, stack
from dcaljax.sim.plant import rk4_t as _rk4_t
from dcaljax.sim.plant import substeps_for


@pytest.fixture(scope="module")
def robot():
    return dj.T3KR()


@pytest.fixture(scope="module")
def task():
    return short_task(600)  # 0.24 s: rest, then the move P0 -> P1 at 4.2 G


K01 = {**dj.paper_gains("dcal"), "K": 0.1 * dj.paper_gains("dcal")["K"]}


def run(robot, sc, task, key=0, **kw):
    return dj.simulate(robot, "dcal", K01, sc, jax.random.key(key), task, **kw)


def hw_sc(name="S1", **on):
    """Scenario `name` with every hardware field present at its off value, then `on`: one graph
    structure for most tests (values are leaves, so they share one compilation)."""
    return dj.scenario(name, **{**HW_OFF, **on})


# ------------------------------------------------------------------ the free two-mass plant


def _free_plant(robot, k, c, viscous=0.0, u=None, m_tp=7.28):
    """Xddot = f(t, P, V) of the open-loop two-mass plant, P = [X, theta], drive torque u(t)."""
    ch = chain_constants(robot)
    one = jnp.ones(4)
    J_m = robot.gear_ratio**2 * robot.I_act * one
    I_l = (robot.I_arm - robot.I_act) * one
    grav = jnp.zeros(4).at[2].set(robot.g)
    M_ip = platform_mass(robot, m_tp, jnp.float64)
    u = (lambda t: jnp.zeros(4)) if u is None else u

    def f(t, P, V):
        Xdd, thdd = two_mass_acceleration(
            ch,
            chain_state(ch, P[:4]),
            V[:4],
            P[4:],
            V[4:],
            u(t),
            I_l,
            J_m,
            jnp.asarray(k),
            jnp.asarray(c),
            robot.g * robot.m_req * one,
            M_ip,
            grav,
            viscous * one,
            0.0 * one,
        )
        return jnp.concatenate([Xdd, thdd])

    return f, J_m, I_l, ch


def _integrate(f, P0, V0, h, n):
    def step(pv, j):
        P, V = _rk4_t(f, j * h, h, *pv)
        return (P, V), (P, V)

    _, (P, V) = jax.lax.scan(step, (P0, V0), jnp.arange(n))
    return jnp.concatenate([P0[None], P]), jnp.concatenate([V0[None], V])


def _start(robot):
    X0 = jnp.array([0.02, -0.01, -0.75, 0.0])
    Xd0 = jnp.array([0.3, -0.2, 0.1, 0.0])
    q0 = dj.inverse_kinematics(robot, X0)
    th0 = q0 + jnp.array([2e-3, -1e-3, 1.5e-3, -2e-3])  # sprung joints
    return jnp.concatenate([X0, th0]), jnp.concatenate([Xd0, jnp.array([1.0, -0.5, 0.3, 0.8])])


@pytest.mark.slow
def test_free_two_mass_plant_conserves_energy(robot):
    """No torque, no damping, no friction: kinetic (arms, rotors, platform) + gravity + springs
    is constant; the RK4 drift shrinks at least 16x when the step halves (4th order)."""
    k = 5e4
    f, J_m, I_l, _ = _free_plant(robot, k, 0.0)
    P0, V0 = _start(robot)
    E = jax.vmap(lambda P, V: two_mass_energy(robot, P[:4], V[:4], P[4:], V[4:], 7.28, k, J_m, I_l))
    drift = []
    for h, n in ((4e-4, 250), (2e-4, 500)):  # 0.1 s
        P, V = _integrate(f, P0, V0, h, n)
        e = np.asarray(E(P, V))
        drift.append(np.max(np.abs(e - e[0])))
        # the springs really work: their energy swings by a third of a joule
        spring = (
            0.5
            * k
            * np.sum(
                (np.asarray(P[:, 4:]) - np.asarray(jax.vmap(lambda X: dj.inverse_kinematics(robot, X))(P[:, :4]))) ** 2,
                1,
            )
        )
        assert np.ptp(spring) > 0.1
    assert drift[0] < 1e-4  # J (measured 2.8e-5), against 58 J in all and 0.35 J through the springs
    assert drift[1] < drift[0] / 16


@pytest.mark.slow
def test_power_balance_with_damping_friction_and_torque(robot):
    """E(T) - E(0) = int [thetad . u - thetad . Gamma_d(thetad) - c |thetad - qd|^2] dt."""
    k, c, fv = 5e4, 6.0, 1.5
    u = lambda t: jnp.array([20.0, 25.0, 18.0, 22.0]) + 10.0 * jnp.sin(40.0 * t) * jnp.array([1.0, -1.0, 0.5, 0.0])
    f, J_m, I_l, ch = _free_plant(robot, k, c, viscous=fv, u=u)
    P0, V0 = _start(robot)
    h, n = 1e-4, 1000  # 0.1 s
    P, V = _integrate(f, P0, V0, h, n)
    E = np.asarray(jax.vmap(lambda P, V: two_mass_energy(robot, P[:4], V[:4], P[4:], V[4:], 7.28, k, J_m, I_l))(P, V))
    t = np.arange(n + 1) * h

    def power(t, P, V):
        qd, _ = chain_rates(ch, chain_state(ch, P[:4]), V[:4])
        thd = V[4:]
        return thd @ u(t) - thd @ friction(thd, fv, 0.0) - c * jnp.sum((thd - qd) ** 2)

    pw = np.asarray(jax.vmap(power)(jnp.asarray(t), P, V))
    work = h / 3 * (pw[0] + pw[-1] + 4 * pw[1:-1:2].sum() + 2 * pw[2:-1:2].sum())  # Simpson
    dissipated = h * np.sum(np.abs(pw))
    assert abs(work) > 0.1 and dissipated > 0.1
    assert abs((E[-1] - E[0]) - work) < 1e-6 * dissipated


# ------------------------------------------------------------------ closed loop


@pytest.mark.slow
def test_stiff_limit_approaches_the_rigid_plant(robot, task):
    """At a fixed damping ratio, the gap to the rigid plant (same rotor reading) falls about
    tenfold per decade of stiffness (the deflection tau/k); inf is the rigid plant."""
    rigid = run(robot, dj.scenario("S1", I_act_motor_side=1.0, noise_std=0.0), task)
    n_sub = substeps_for(robot, hw_sc(joint_stiffness=1e7, I_act_motor_side=1.0))
    gaps = []
    for k in (1e5, 1e6, 1e7, np.inf):
        sc = hw_sc(
            I_act_motor_side=1.0, noise_std=0.0, joint_stiffness=k, joint_damping=2 * 0.05 * np.sqrt(min(k, 1e30) * 0.2)
        )  # 5 % of critical at J_eq = 0.2 kg m^2
        out = run(robot, sc, task, substeps=n_sub)
        assert not bool(out.diverged)
        gaps.append(float(jnp.max(jnp.abs(out.X - rigid.X)[:, :3])))
    assert gaps[0] > 1e-6  # the plant is really elastic at 1e5 N m/rad
    assert gaps[1] < gaps[0] / 5 and gaps[2] < gaps[1] / 5
    assert gaps[3] < 1e-12


@pytest.mark.slow
def test_off_values_give_the_ideal_plant(robot, task):
    """Every hardware field at its off value (as a number, so in the graph) = the field absent."""
    base = dj.scenario("S1")
    on = base._replace(**{f: jnp.asarray(HW_OFF[f]) for f in HW_FIELDS})
    a, b = run(robot, base, task), run(robot, on, task)
    np.testing.assert_allclose(np.asarray(b.X), np.asarray(a.X), rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.asarray(b.tau), np.asarray(a.tau), rtol=1e-10, atol=1e-9)
    assert a.tau_applied is None and b.tau_applied is not None


@pytest.mark.slow
@pytest.mark.parametrize("d", [1, 3])
def test_pure_delay_shifts_the_applied_torque(robot, task, d):
    """The joints receive the command of d periods before, exactly; before t_d, the holding
    torque the drive gave at rest (no jump at the start)."""
    out = run(robot, hw_sc(delay_steps=d), task)
    tau, app = np.asarray(out.tau), np.asarray(out.tau_applied)
    np.testing.assert_array_equal(app[d:], tau[:-d])
    hold = np.asarray(
        dj.cartesian_regressor(robot, task.X[0], jnp.zeros(4))
    ) * robot.m_ip0 + robot.g * robot.m_req * np.cos(np.asarray(task.q[0]))
    np.testing.assert_allclose(app[:d], np.broadcast_to(hold, (d, 4)), rtol=1e-12)
    assert not bool(out.diverged)


@pytest.mark.slow
def test_current_loop_is_an_exact_first_order_lag(robot, task):
    """tau_a(t_k+1) = c_k + (tau_a(t_k) - c_k) exp(-2 pi f dt) with c_k the held command, and a
    faster loop brings the rollout to the ideal one."""
    f = 1000.0
    out = run(robot, hw_sc(torque_bw_hz=f), task)
    tau, app = np.asarray(out.tau), np.asarray(out.tau_applied)
    a = np.exp(-2 * np.pi * f * float(task.dt))
    np.testing.assert_allclose(app[1:], tau[:-1] + (app[:-1] - tau[:-1]) * a, rtol=1e-12, atol=1e-10)
    ideal = run(robot, hw_sc(), task)
    gap = [float(jnp.max(jnp.abs(run(robot, hw_sc(torque_bw_hz=bw), task).X - ideal.X))) for bw in (300.0, 3000.0)]
    assert gap[1] < gap[0] / 5


@pytest.mark.slow
def test_coarse_encoder_costs_accuracy(robot, task):
    """Perfect model, no noise: a 10-bit motor encoder (quantum 3e-4 rad joint side) dominates
    the tracking error (measured 72x); a 24-bit one (2e-8 rad) leaves it as it is."""
    kw = dict(noise_std=0.0, I_arm_error=0.0, m_hat0=robot.m_ip0, payloads=np.zeros(8))
    err = lambda c: float(dj.rmse_joint(run(robot, hw_sc(encoder_counts=c, **kw), task)))
    base, coarse, fine = err(0.0), err(2.0**10), err(2.0**24)
    assert coarse > 10 * base
    assert fine == pytest.approx(base, rel=1e-2)


@pytest.mark.slow
def test_vmap_over_mixed_hardware_values(robot, task):
    """One batch mixing rigid/elastic joints and delays 0-2 = the separate runs."""
    hw = hardware()
    scs = [
        dj.scenario("S1-hw"),
        dj.scenario("S1-hw", joint_stiffness=np.inf, delay_steps=0),
        dj.scenario("S1-hw", joint_stiffness=3.5e4, delay_steps=2),
    ]
    f = lambda sc: run(robot, sc, task, record=False, substeps=1).summary.se_cart  # S1-hw: 1 substep
    batched = jax.vmap(f)(stack(scs))
    for i, sc in enumerate(scs):
        assert float(batched[i]) == pytest.approx(float(f(sc)), rel=1e-10)
    # scenarios without hardware fields stack with hardware ones (their off values filled in)
    st = stack([dj.scenario("S1"), dj.scenario("S1-hw")])
    assert float(st.joint_stiffness[0]) == np.inf and int(st.delay_steps[0]) == 0
    assert float(st.joint_stiffness[1]) == hw["joint_stiffness"]


@pytest.mark.slow
def test_gradients_through_the_hw_plant(robot, task):
    """jacfwd of RMSE_Tc w.r.t. the gains through S1-hw is finite; without the encoder counts
    (the one non-smooth effect: off) the jvp matches central differences."""
    names = ("Lambda_p", "Lambda_v", "lam", "sigma", "K")

    def loss(u, sc):
        g = {n: K01[n] * jnp.exp(u[i]) for i, n in enumerate(names)}
        out = dj.simulate(robot, "dcal", g, sc, jax.random.key(3), task, record=False)
        return out.summary.se_cart / out.summary.n * 1e6

    u0 = jnp.zeros(len(names))
    J = jax.jacfwd(loss)(u0, dj.scenario("S1-hw"))
    assert np.all(np.isfinite(np.asarray(J))) and np.any(np.asarray(J) != 0)
    sc = dj.scenario("S1-hw", noise_std=0.0, encoder_counts=0.0)
    v = jnp.array([1.0, -0.5, 0.3, 0.2, 0.7])
    _, jvp = jax.jvp(lambda u: loss(u, sc), (u0,), (v,))
    h = 1e-5
    fd = (loss(u0 + h * v, sc) - loss(u0 - h * v, sc)) / (2 * h)
    assert float(jvp) == pytest.approx(float(fd), rel=1e-4)


def test_named_hw_scenarios(robot):
    for name, a in (("S1-hw", 4.2), ("S2-hw", 9.0)):
        sc = dj.scenario(name)
        assert float(sc.a_max) == pytest.approx(a * 9.81)
        assert all(getattr(sc, f) is not None for f in HW_FIELDS)
    assert all(getattr(dj.scenario("S1"), f) is None for f in HW_FIELDS)
    assert substeps_for(robot, dj.scenario("S1-hw")) == 1  # the ~75 Hz mode: omega dt < 0.5


@pytest.mark.slow
def test_substeps_follow_the_mode(robot, task):
    """I_act read joint side (rotor 0.000969 kg m^2) puts the mode near 1.1 kHz: substeps_for
    asks for >= 6 RK4 substeps, which keep the free plant's energy where one step of 0.4 ms
    loses it; the simulator flags such a run rather than return an inaccurate number."""
    k = 5e4
    sc = dj.scenario("S1", joint_stiffness=k)
    n = substeps_for(robot, sc)
    assert n >= 6
    f, _, I_l, _ = _free_plant(robot, k, 0.0)
    J_m = robot.I_act * jnp.ones(4)
    ch = chain_constants(robot)
    one, grav = jnp.ones(4), jnp.zeros(4).at[2].set(robot.g)
    M_ip = platform_mass(robot, 7.28, jnp.float64)
    g = lambda t, P, V: jnp.concatenate(
        two_mass_acceleration(
            ch,
            chain_state(ch, P[:4]),
            V[:4],
            P[4:],
            V[4:],
            jnp.zeros(4),
            I_l,
            J_m,
            jnp.asarray(k),
            jnp.asarray(0.0),
            robot.g * robot.m_req * one,
            M_ip,
            grav,
        )
    )
    P0, V0 = _start(robot)
    P0 = P0.at[4:].set(dj.inverse_kinematics(robot, P0[:4]) + 1e-4)
    E = jax.vmap(lambda P, V: two_mass_energy(robot, P[:4], V[:4], P[4:], V[4:], 7.28, k, J_m, I_l))
    drift = []
    for h, m in ((4e-4, 50), (4e-4 / n, 50 * n)):  # 20 ms
        P, V = _integrate(g, P0, V0, h, m)
        e = np.asarray(E(P, V))
        drift.append(np.max(np.abs(e - e[0])) if np.all(np.isfinite(e)) else np.inf)
    assert drift[1] < 1e-3 * max(drift[0], 1.0)
    assert bool(run(robot, sc, task, record=False, substeps=1).diverged)


@pytest.mark.parametrize(
    "field, value",
    [
        ("delay_steps", -1),
        ("delay_steps", 1.5),
        ("delay_steps", DELAY_MAX + 1),
        ("delay_steps", np.nan),
        ("torque_bw_hz", -100.0),
        ("torque_bw_hz", 0.0),
        ("torque_bw_hz", np.nan),
        ("encoder_counts", -1.0),
        ("encoder_counts", np.nan),
        ("encoder_counts", 100.5),
        ("joint_stiffness", -1.0),
        ("joint_stiffness", 0.0),
        ("joint_stiffness", np.nan),
        ("joint_damping", -1.0),
        ("joint_damping", np.nan),
        ("joint_damping", np.inf),
        ("I_act_motor_side", 0.5),
    ],
)
def test_bad_hardware_input_names_the_field(robot, task, field, value):
    sc = dj.scenario("S1-hw")._replace(**{field: value})
    with pytest.raises(ValueError, match=field):
        run(robot, sc, task)
    with pytest.raises(ValueError, match=field):
        dj.sim.scenarios.validate(dj.scenario("S1-hw", **{field: value}))


def test_damping_needs_stiffness(robot, task):
    with pytest.raises(ValueError, match="joint_damping"):
        run(robot, dj.scenario("S1", joint_damping=1.0), task)
