"""The closed loop on the MuJoCo robot (dcaljax.mujoco.loop) against dcaljax's own plant: the same
law, reference, sensor, delay and current loop around an engine nobody here wrote must give the
same tracking errors where the two model the same robot (the `paper` mass model), and its result
must be a Rollout the metrics, logs and statistics read unchanged."""

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.sim.metrics import summary_rmse
from dcaljax.sim.scenarios import stack
from dcaljax.mujoco import loop, state

N_SHORT = 1500  # samples: the first moves of the task, payload picks included


def _k01(law):
    g = dj.paper_gains(law)
    return {**g, "K": 0.1 * g["K"]}


def _both(robot, law, gains, sc, n_steps=N_SHORT, **kw):
    key = jax.random.key(3)
    task = dj.pick_and_throw(sc.a_max, robot, n_steps=n_steps)
    ref = dj.simulate(robot, law, gains, sc, key, task, record=kw.get("record", False))
    out = loop.simulate_mujoco(robot, law, gains, sc, key, n_steps=n_steps, **kw)
    return ref, out


@pytest.mark.parametrize("law, gains, name", [("dcal", None, "S1"), ("rdcal_ag", "k01", "S2")])
def test_paper_masses_give_dcaljax_errors(robot, law, gains, name):
    """Rigid joints, the paper's masses: true and measured RMSE_Tc, RMSE_J, peak torque agree to
    1e-4 relative (MuJoCo's constraints hold to a few nm: the difference is integration only)."""
    g = dj.paper_gains(law) if gains is None else _k01(law)
    ref, out = _both(robot, law, g, dj.scenario(name))
    for f in (dj.rmse_cartesian, dj.rmse_cartesian_measured, dj.rmse_joint):
        np.testing.assert_allclose(float(f(out)), float(f(ref)), rtol=1e-4)
    np.testing.assert_allclose(np.asarray(dj.peak_torque(out)), np.asarray(dj.peak_torque(ref)), rtol=1e-4)
    assert not bool(out.diverged)


def test_hardware_effects_on_mujoco(robot):
    """S1-hw (delay, current loop, 17-bit encoder, elastic joints as rotor bodies on tendon springs,
    rotor inertia N^2 I_act): the library's sensor, delay and current loop (its exact response held
    as its mean over each step) around MuJoCo's elastic joints give dcaljax's hardware plant's
    errors to 0.2 %; the encoders' view (the rotor angle, the springs' deflection in it) differs
    from the true error, on both plants alike."""
    ref, out = _both(robot, "dcal", _k01("dcal"), dj.scenario("S1-hw"))
    np.testing.assert_allclose(float(dj.rmse_cartesian(out)), float(dj.rmse_cartesian(ref)), rtol=2e-3)
    np.testing.assert_allclose(
        float(dj.rmse_cartesian_measured(out)), float(dj.rmse_cartesian_measured(ref)), rtol=2e-3
    )
    assert abs(float(dj.rmse_cartesian_measured(out)) / float(dj.rmse_cartesian(out)) - 1) > 0.05


def test_the_rollout_reads_as_the_library_plant_s(robot, tmp_path):
    """Recorded: the platform follows dcaljax's to a micrometre (psi to 1e-5 rad), the metrics from the trajectories
    equal those from the Summary, and the Rollout is written as a log and read back."""
    ref, out = _both(robot, "dcal", dj.paper_gains("dcal"), dj.scenario("S1"), record=True)
    dX = np.abs(np.asarray(out.X) - np.asarray(ref.X))
    assert dX[:, :3].max() < 1e-6 and dX[:, 3].max() < 1e-5  # m; rad (psi: 1e-5 rad x 0.1 m = 1 um)
    assert np.max(np.abs(np.asarray(out.q_m) - np.asarray(ref.q_m))) < 1e-5
    np.testing.assert_allclose(
        float(dj.rmse_cartesian(out)), float(dj.rmse_cartesian(out._replace(X=None))), rtol=1e-12
    )
    dj.save_log(out, tmp_path / "log.csv", controller="dcal", gains=dj.paper_gains("dcal"), scenario=dj.scenario("S1"))
    assert np.array_equal(np.asarray(dj.load_log(tmp_path / "log.csv").q_m), np.asarray(out.q_m))


@pytest.mark.slow
def test_connect_residual_in_the_closed_loop_at_9g(robot):
    """The closures hold to <= 2 um at every step of the 9 G task's fastest part under the law."""
    worst = []
    inspect = lambda k, robots: worst.append(max(state.connect_residual(m, d) for m, d in zip(robots.m, robots.d)))
    sc = stack([dj.scenario("S2")])
    loop.run_mujoco(robot, "dcal", dj.paper_gains("dcal"), sc, jax.random.key(0), 1, n_steps=4000, inspect=inspect)
    assert max(worst) <= 2e-6


def test_runs_are_independent_of_their_batch(robot):
    """A run's numbers in a batch of three (threads, vmapped step) are those of the run alone, to
    round-off (XLA vectorises the step differently for 3 runs and for 1: 4e-14 relative measured)."""
    scs = stack([dj.scenario("S1"), dj.scenario("S2"), dj.scenario("S1", I_arm_error=-0.1)])
    key = jax.random.key(5)
    end, _, _ = loop.run_mujoco(robot, "dcal", dj.paper_gains("dcal"), scs, key, 3, n_steps=600, threads=2)
    one = jax.tree_util.tree_map(lambda a: a[1:2], scs)
    alone, _, _ = loop.run_mujoco(
        robot, "dcal", dj.paper_gains("dcal"), one, jax.random.fold_in(key, 1)[None], 1, n_steps=600
    )
    np.testing.assert_allclose(np.asarray(end.summary.se_cart[1]), np.asarray(alone.summary.se_cart[0]), rtol=1e-12)


def test_bad_input(robot):
    with pytest.raises(ValueError, match="mass model"):
        loop.simulate_mujoco(
            robot, "dcal", dj.paper_gains("dcal"), dj.scenario("S1"), jax.random.key(0), masses="heavy"
        )
    with pytest.raises(ValueError, match="gain K"):
        loop.simulate_mujoco(robot, "dcal", {**dj.paper_gains("dcal"), "K": -1.0}, dj.scenario("S1"), jax.random.key(0))


LAWS = ("dcal", "arise", "rdcal_ag", "dcal_sliding")


@pytest.mark.slow
@pytest.mark.parametrize("law", LAWS)
def test_every_law_on_the_whole_task_gives_dcaljax_s_rmse(robot, law):
    """The four laws with Table 2 and with K x 0.1 on S1 and S2, the whole task, the paper's
    masses, two MuJoCo steps per period: RMSE_Tc within 0.5 % of dcaljax's (the issue's target),
    and a run diverges on one robot exactly when it does on the other (Table 2's ARISE diverges on
    S1). One step per period misses it for Table 2's RDCAL-AG on S1 (next test)."""
    scs = stack([dj.scenario("S1"), dj.scenario("S2")])
    for g in (dj.paper_gains(law), _k01(law)):
        keys = jax.random.split(jax.random.key(0), 2)
        end, _, _ = loop.run_mujoco(robot, law, g, scs, keys, 2, substeps=2)
        for i, name in enumerate(("S1", "S2")):
            ref = dj.simulate(robot, law, g, dj.scenario(name), keys[i], record=False)
            theirs = float(summary_rmse(jax.tree_util.tree_map(lambda a: a[i], end.summary))[0])
            assert bool(end.summary.diverged[i]) == bool(ref.diverged), (law, name)
            if not bool(ref.diverged):
                np.testing.assert_allclose(theirs, float(dj.rmse_cartesian(ref)), rtol=5e-3, err_msg=f"{law} {name}")


@pytest.mark.slow
def test_mujoco_converges_to_dcaljax_with_its_substeps(robot):
    """Table 2's RDCAL-AG on S1 (its loop rings, docs/RESULTS.md section 2) grows MuJoCo's RK4 error
    at one step per 0.4 ms period (17 coordinates, constraints at a time constant of two steps) to
    1.5 % of RMSE_Tc; with 2 and 4 steps per period the distance to dcaljax's falls (0.25 %, 0.004 %
    measured): an integration error of the step, not a difference of the models."""
    g, sc, key = dj.paper_gains("rdcal_ag"), dj.scenario("S1"), jax.random.split(jax.random.key(0), 2)[0]
    ref = float(dj.rmse_cartesian(dj.simulate(robot, "rdcal_ag", g, sc, key, record=False)))
    run = lambda k: float(
        dj.rmse_cartesian(loop.simulate_mujoco(robot, "rdcal_ag", g, sc, key, record=False, substeps=k))
    )
    err = [abs(run(k) / ref - 1) for k in (1, 2, 4)]
    assert err[0] > 5e-3 and err[1] < 5e-3 and err[2] < 5e-4 and err[2] < err[1] < err[0], err
    with pytest.raises(ValueError, match="substeps"):
        loop.simulate_mujoco(robot, "rdcal_ag", g, sc, key, n_steps=10, substeps=0)


def test_a_diverged_robot_is_left_where_it_is_and_stays_flagged(robot, capfd):
    """Table 2's ARISE diverges on S1 within 0.5 s. MuJoCo warned, reset the robot and warned again
    at every later step (thousands of lines on the terminal of a Monte Carlo); the diverged robot
    is no longer stepped, a warning or two is all it prints, and the run stays diverged."""
    r = loop.simulate_mujoco(
        robot, "arise", dj.paper_gains("arise"), dj.scenario("S1"), jax.random.key(0), n_steps=2000, record=False
    )
    assert bool(r.diverged) and not np.isfinite(float(dj.rmse_cartesian(r)))
    out = capfd.readouterr()
    assert (out.out + out.err).count("WARNING") <= 4, (out.out + out.err)[:2000]
