"""Monte Carlo studies: sampling, device/chunk invariance, divergence handling, CLI errors.

Runs use a truncated task (N_STEPS samples) and few scenarios to stay short.
"""

import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.studies import montecarlo as mc

N_STEPS = 1000
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _run(args, env=None, timeout=900):
    return subprocess.run(
        [sys.executable, *args],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=timeout,
        env={**os.environ, **(env or {})},
    )


@pytest.mark.slow
def test_sample_scenarios_ranges_and_prefix():
    key = jax.random.key(3)
    sc = mc.sample_scenarios(
        key, 16, payload=(0.1, 0.3), a_max_g=(5.0, 6.0), I_arm_error=(-0.2, -0.1), tau_dist=2.0, saturate=True
    )
    assert sc.payloads.shape == (16, 8) and sc.viscous.shape == (16, 4) and sc.a_max.shape == (16,)
    a = np.asarray(sc.a_max) / 9.81
    assert a.min() >= 5.0 and a.max() <= 6.0 and np.ptp(a) > 0.3
    assert np.all((np.asarray(sc.payloads) >= 0.1) & (np.asarray(sc.payloads) <= 0.3))
    assert np.all(np.asarray(sc.I_arm_error) < -0.1)
    assert np.all(np.asarray(sc.tau_dist) == 2.0) and np.all(np.asarray(sc.saturate) == 1.0)
    lo, hi = mc.RANGES["coulomb"]  # defaults where not overridden
    assert np.all((np.asarray(sc.coulomb) >= lo) & (np.asarray(sc.coulomb) <= hi))
    d = mc.sample_scenarios(jax.random.key(0), 64)  # default I_arm error takes both signs
    assert np.asarray(d.I_arm_error).min() < 0 < np.asarray(d.I_arm_error).max()
    assert np.asarray(d.tau_dist).min() < 0 < np.asarray(d.tau_dist).max()
    # scenario i depends on fold_in(key, i) only: the first 8 of 16 are the 8 of n = 8
    sc8 = mc.sample_scenarios(
        key, 8, payload=(0.1, 0.3), a_max_g=(5.0, 6.0), I_arm_error=(-0.2, -0.1), tau_dist=2.0, saturate=True
    )
    for x, y in zip(sc8, sc):
        if y is not None:  # the hardware fields are absent (None) from sampled scenarios
            np.testing.assert_array_equal(x, np.asarray(y)[:8])
    assert mc.min_a_max_g() == pytest.approx(4.2 * 0.999)


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(payload=(0.3, 0.1)), "inverted"),
        (dict(a_max_g=(4.0, 9.0)), "minimum"),
        (dict(noise_std=(-1e-5, 1e-5)), "non-negative"),
        (dict(mass=(0, 1)), "unknown"),
        (dict(I_arm_error=(-1.0, 0.0)), "> -1"),
        (dict(viscous=(0, np.inf)), "finite"),
    ],
)
def test_sample_scenarios_bad_ranges(kw, msg):
    with pytest.raises(ValueError, match=msg):
        mc.sample_scenarios(jax.random.key(0), 4, **kw)
    with pytest.raises(ValueError, match="positive"):
        mc.sample_scenarios(jax.random.key(0), 0)


def test_below_min_a_max_is_infeasible():
    # why the lower bound: the task itself refuses a_max under 4.1958 G
    with pytest.raises(ValueError, match="cannot reach"):
        dj.pick_and_throw(4.19 * 9.81, n_steps=10)


def test_summarize_excludes_diverged():
    nan = np.nan
    runs = dict(
        rmse_cartesian=np.array([1.0, 2.0, nan, 4.0]),
        rmse_cartesian_measured=np.array([1.5, 2.5, nan, 3.5]),
        rmse_joint=np.array([0.1, 0.2, nan, 0.4]),
        peak_torque=np.array([[1.0, 2, 3, 4], [5, 1, 1, 1], [nan] * 4, [1, 1, 9, 1]]),
        saturation_fraction=np.array([0.0, 0.5, nan, 1.0]),
        landing_error=np.array([[1.0] * 8, [2.0] * 7 + [nan], [nan] * 8, [3.0] * 8]),
        diverged=np.array([False, False, True, False]),
    )
    s = mc.summarize(runs)
    assert s["n_diverged"] == 1 and s["diverged_runs"] == [2] and s["n_runs"] == 4
    assert s["rmse_cartesian_mm"] == dict(mean=7 / 3, median=2.0, p95=pytest.approx(3.8), max=4.0)
    assert s["rmse_cartesian_measured_mm"] == dict(mean=2.5, median=2.5, p95=pytest.approx(3.4), max=3.5)
    assert s["peak_motor_torque_Nm"]["max"] == 9.0 and s["peak_motor_torque_Nm"]["median"] == 5.0
    assert s["landing_error_mm"]["mean"] == pytest.approx((8 + 14 + 24) / 23)
    assert s["landing_error_worst_mm"]["max"] == 3.0
    all_div = mc.summarize({**runs, "diverged": np.ones(4, bool)})
    assert all_div["n_diverged"] == 4 and all_div["rmse_joint_deg"]["mean"] is None


@pytest.mark.slow
def test_diverged_run_is_flagged_and_left_out():
    key = jax.random.key(7)
    sc = mc.sample_scenarios(jax.random.key(1), 8)
    # the last run: an absurd Gamma_d (17x the joint-side torque limit, which saturation enforces)
    bad = sc._replace(tau_dist=sc.tau_dist.at[7].set(1e4), saturate=sc.saturate.at[7].set(1.0))
    res = mc.monte_carlo(["rdcal_ag"], None, bad, key, chunk=4, n_steps=N_STEPS)
    runs, s = res.runs["rdcal_ag"], res.summary["rdcal_ag"]
    assert runs["diverged"].tolist() == [False] * 7 + [True]
    assert s["n_diverged"] == 1 and s["diverged_runs"] == [7] and np.isnan(runs["rmse_cartesian"][7])
    first7 = jax.tree_util.tree_map(lambda a: a[:7], sc)
    ref = mc.monte_carlo(["rdcal_ag"], None, first7, key, chunk=4, n_steps=N_STEPS).summary["rdcal_ag"]
    for k in s:
        if k not in ("n_runs", "n_diverged", "diverged_runs"):
            assert s[k] == ref[k], k
    # run 3 against a direct simulate on its own task and key (independent of the batching)
    one = jax.tree_util.tree_map(lambda a: a[3], sc)
    task = dj.pick_and_throw(one.a_max, n_steps=N_STEPS)
    out = dj.simulate(
        dj.T3KR(), "rdcal_ag", dj.paper_gains("rdcal_ag"), one, jax.random.fold_in(key, 3), task, record=False
    )
    np.testing.assert_allclose(runs["rmse_cartesian"][3], dj.rmse_cartesian(out), rtol=1e-9)
    np.testing.assert_allclose(runs["rmse_joint"][3], dj.rmse_joint(out), rtol=1e-9)
    np.testing.assert_allclose(runs["peak_torque"][3], dj.peak_torque(out), rtol=1e-9)


@pytest.mark.slow
def test_same_numbers_on_4_devices_and_any_chunk(tmp_path):
    script = textwrap.dedent(f"""
        import jax, numpy as np
        from dcaljax.studies import montecarlo as mc
        assert len(jax.devices()) == 4, jax.devices()
        sc = mc.sample_scenarios(jax.random.key(0), 10)
        k = jax.random.key(1)
        run = lambda **kw: mc.monte_carlo("rdcal_ag", None, sc, k, n_steps={N_STEPS}, **kw)
        A = run(chunk=4)                                  # 4 devices, 3 chunks, last one padded
        B = run(chunk=None, devices=jax.devices()[:1])    # 1 device, unchunked
        C = run(chunk=3, devices=jax.devices()[:1])       # 1 device, 4 chunks, last one padded
        assert (A.devices, A.chunk, B.devices, B.chunk, C.chunk) == (4, 4, 1, 10, 3)
        np.savez("{tmp_path}/r.npz", **{{f"{{n}}_{{m}}": r.runs["rdcal_ag"][m] for n, r in zip("ABC", (A, B, C))
                                       for m in mc.METRICS}})
    """)
    p = _run(["-c", script], env={"XLA_FLAGS": "--xla_force_host_platform_device_count=4"})
    assert p.returncode == 0, p.stderr[-3000:]
    r = np.load(tmp_path / "r.npz")
    assert not r["B_diverged"].any()
    for m in mc.METRICS:
        for other in "AC":
            # the same runs up to float reassociation of XLA programs compiled for other shapes
            np.testing.assert_allclose(r[f"{other}_{m}"], r[f"B_{m}"], rtol=1e-9, atol=0, err_msg=f"{other} {m}")
    # and they are distinct runs (per-run keys and scenarios), not copies of one
    assert len(np.unique(r["B_rmse_cartesian"])) == 10


@pytest.mark.slow
def test_cli_writes_outputs(tmp_path):
    p = _run(
        [
            "-m",
            "dcaljax.cli.montecarlo",
            "--n",
            "3",
            "--controllers",
            "rdcal_ag",
            "--chunk",
            "2",
            "--n-steps",
            "600",
            "--out",
            str(tmp_path),
            "--a-max-g",
            "5",
            "6",
        ]
    )
    assert p.returncode == 0, p.stderr[-3000:]
    assert "3/3 runs" in p.stderr and "runs/s" in p.stderr
    res = json.load(open(tmp_path / "results.json"))
    s = res["summary"]["rdcal_ag"]
    rows = np.genfromtxt(tmp_path / "samples.csv", delimiter=",", names=True)
    assert len(rows) == 3 and np.all((rows["a_max_g"] >= 5) & (rows["a_max_g"] <= 6))
    assert s["rmse_cartesian_mm"]["max"] == pytest.approx(rows["rdcal_ag_rmse_cartesian_mm"].max(), rel=1e-9)
    assert res["config"]["gains"]["rdcal_ag"] == dj.paper_gains("rdcal_ag")
    for f in ("rmse_box.png", "rmse_vs_payload.png", "rmse_vs_amax.png"):
        assert (tmp_path / f).stat().st_size > 1000


@pytest.mark.slow
def test_cli_bad_input_exits_2(tmp_path, capsys):
    """Each bad input: exit 2, one line, nothing written. The program itself for the first case
    and the last, its main() in this process for the others (each start pays JAX's import)."""
    from dcaljax.cli.montecarlo import main

    other = tmp_path / "dcal.json"
    other.write_text(json.dumps({"controller": "dcal", "gains": dj.paper_gains("dcal")}))
    broken = tmp_path / "broken.json"
    broken.write_text(json.dumps({"controller": "rdcal_ag", "gains": {"K": -1.0}}))
    cases = [
        ["--n", "0"],
        ["--controllers", ""],
        ["--controllers", "dcal,pid"],
        ["--payload", "0.3", "0.1"],
        ["--a-max-g", "3", "9"],
        ["--controllers", "rdcal_ag", "--gains", str(other)],
        ["--controllers", "rdcal_ag", "--gains", str(broken)],
        ["--gains", str(tmp_path / "none.json")],
        ["--n", "ten"],
    ]
    p = _run(["-m", "dcaljax.cli.montecarlo", *cases[0], "--out", str(tmp_path / "o")])
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr
    for args in cases[1:]:
        capsys.readouterr()
        rc, err = main([*args, "--out", str(tmp_path / "o")]), capsys.readouterr().err
        assert rc == 2, (args, err)
        assert len(err.strip().splitlines()) == 1 and "Traceback" not in err, (args, err)
    assert not (tmp_path / "o").exists()
    (tmp_path / "file").write_text("x")  # an --out below a file: refused before any run
    p = _run(["-m", "dcaljax.cli.montecarlo", "--n", "2", "--out", str(tmp_path / "file" / "sub")])
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "not writable" in p.stderr


def test_rank_correlations_find_the_driving_factor():
    sc = mc.sample_scenarios(jax.random.key(3), 40)
    a = np.asarray(sc.a_max)
    runs = {
        "x": {"rmse_cartesian": a**2, "diverged": np.zeros(40, bool)},
        "y": {"rmse_cartesian": -np.asarray(sc.I_arm_error), "diverged": np.arange(40) == 0},
    }
    rho = mc.rank_correlations(sc, runs)
    assert rho["x"]["a_max"] == pytest.approx(1.0) and abs(rho["x"]["payload"]) < 0.5
    assert rho["y"]["I_arm_error"] == pytest.approx(-1.0)


# ----------------------------------------------------------------------- the hardware plant


def _k01(law="rdcal_ag"):
    g = dict(dj.paper_gains(law))
    return {**g, "K": 0.1 * g["K"]}  # Table 2 with K x 0.1: stable on S1-hw and S2-hw (docs/RESULTS.md 7)


@pytest.mark.slow
def test_hw_sampling_is_opt_in_and_pairs_the_rigid_draws():
    key = jax.random.key(11)
    rigid, off = mc.sample_scenarios(key, 64), mc.sample_scenarios(key, 64, hw=False)
    hw = mc.sample_scenarios(key, 64, hw=True)
    for name in dj.sim.scenarios.HW_FIELDS:  # default: the hardware fields are absent, the graph is today's
        assert getattr(rigid, name) is None and getattr(off, name) is None
    for name in dj.Scenario._fields[:10]:  # the same rigid draws with and without hw (paired studies)
        np.testing.assert_array_equal(getattr(rigid, name), getattr(off, name))
        np.testing.assert_array_equal(getattr(rigid, name), getattr(hw, name))
    k, d = np.asarray(hw.joint_stiffness), np.asarray(hw.delay_steps)
    lo, hi = mc.HW_RANGES["joint_stiffness"]
    assert k.shape == (64,) and np.all((k >= lo) & (k <= hi)) and np.ptp(k) > 0.5 * (hi - lo)
    assert d.dtype == np.int32 and set(d.tolist()) == {0, 1, 2}
    ref = dj.scenario("S1-hw")
    for name in ("torque_bw_hz", "encoder_counts", "joint_damping", "I_act_motor_side"):
        np.testing.assert_array_equal(getattr(hw, name), np.full(64, float(getattr(ref, name))))
    # fixed at S1-hw's own values, a sampled run is S1-hw's plant; inf inf keeps rigid joints
    one = mc.sample_scenarios(key, 3, hw=True, joint_stiffness=float(ref.joint_stiffness), delay_steps=1)
    for name in dj.sim.scenarios.HW_FIELDS:
        np.testing.assert_array_equal(getattr(one, name), np.full(3, getattr(ref, name)))
    stiff = mc.sample_scenarios(key, 3, hw=True, joint_stiffness=(np.inf, np.inf))
    assert np.all(np.isinf(np.asarray(stiff.joint_stiffness)))
    mc.check_scenarios(hw)


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(joint_stiffness=(4e4, 5e4)), "joint_stiffness belongs to the hardware plant"),
        (dict(hw=True, joint_stiffness=(0.0, 5e4)), "joint_stiffness must be positive"),
        (dict(hw=True, joint_stiffness=(4e4, np.nan)), "joint_stiffness must be finite"),
        (dict(hw=True, joint_stiffness=(4e4, np.inf)), "joint_stiffness must be finite"),
        (dict(hw=True, joint_stiffness=(6e4, 4e4)), "joint_stiffness is inverted"),
        (dict(hw=True, delay_steps=(0, 9)), "delay_steps must be whole numbers of control periods in 0..8"),
        (dict(hw=True, delay_steps=(-1, 1)), "delay_steps must be whole"),
        (dict(hw=True, delay_steps=(0.5, 1)), "delay_steps must be whole"),
        (dict(hw=True, delay_steps=(2, 1)), "delay_steps is inverted"),
        (dict(hw=True, delay_steps=(0, np.nan)), "delay_steps must be finite"),
    ],
)
def test_bad_hw_ranges_name_the_field(kw, msg):
    with pytest.raises(ValueError, match=msg):
        mc.sample_scenarios(jax.random.key(0), 4, **kw)


def _per_run(sc, i, key, n_steps, substeps=None):
    """Run i of the batch sc alone (substeps: None, from its own stiffness)."""
    one = jax.tree_util.tree_map(lambda a: a[i], sc)
    return dj.simulate(
        dj.T3KR(),
        "rdcal_ag",
        _k01(),
        one,
        jax.random.fold_in(key, i),
        dj.pick_and_throw(one.a_max, n_steps=n_steps),
        record=False,
        substeps=substeps,
    )


@pytest.mark.slow
def test_hw_monte_carlo_vmapped_over_delay_and_stiffness_equals_per_run_simulate():
    key = jax.random.key(4)
    sc = mc.sample_scenarios(jax.random.key(2), 6, hw=True)
    assert len(set(np.asarray(sc.delay_steps).tolist())) == 3  # every delay in one vmapped batch
    res = mc.monte_carlo("rdcal_ag", _k01(), sc, key, chunk=4, n_steps=N_STEPS)
    r = res.runs["rdcal_ag"]
    assert not r["diverged"].any() and np.all(np.isfinite(r["rmse_cartesian"]))
    for i in range(6):
        out = _per_run(sc, i, key, N_STEPS)
        np.testing.assert_allclose(r["rmse_cartesian"][i], dj.rmse_cartesian(out), rtol=1e-9)
        np.testing.assert_allclose(r["peak_torque"][i], dj.peak_torque(out), rtol=1e-9)
    # the delay matters: the same runs without it differ (the batch does not ignore the field)
    res0 = mc.monte_carlo(
        "rdcal_ag", _k01(), sc._replace(delay_steps=0 * sc.delay_steps), key, chunk=4, n_steps=N_STEPS
    )
    d = np.asarray(sc.delay_steps) > 0
    assert np.all(res0.runs["rdcal_ag"]["rmse_cartesian"][d] != r["rmse_cartesian"][d])
    rho = mc.rank_correlations(sc, res.runs)["rdcal_ag"]
    assert rho["joint_stiffness"] is not None and rho["delay_steps"] is not None


@pytest.mark.slow
def test_hw_monte_carlo_resolves_a_stiffness_one_rk4_step_cannot():
    """A spring stiff enough that one RK4 step per period is flagged (omega_max dt > 1): the
    Monte Carlo integrates the batch with the substeps of its stiffest run, as simulate does."""
    k = 1.2e6
    sc = mc.sample_scenarios(jax.random.key(5), 2, hw=True, joint_stiffness=(0.6 * k, k))
    n_sub = dj.sim.plant.substeps_for(dj.T3KR(), sc)
    assert n_sub > 1
    key = jax.random.key(6)
    r = mc.monte_carlo("rdcal_ag", _k01(), sc, key, n_steps=300).runs["rdcal_ag"]
    assert not r["diverged"].any()
    for i in range(2):
        np.testing.assert_allclose(
            r["rmse_cartesian"][i], dj.rmse_cartesian(_per_run(sc, i, key, 300, n_sub)), rtol=1e-9
        )
        # and as accurate as the run's own substep count (the softer run needs fewer)
        np.testing.assert_allclose(r["rmse_cartesian"][i], dj.rmse_cartesian(_per_run(sc, i, key, 300)), rtol=1e-3)
    one = jax.tree_util.tree_map(lambda a: a[1], sc)  # the stiffer run with a single step: flagged
    flagged = dj.simulate(
        dj.T3KR(), "rdcal_ag", _k01(), one, key, dj.pick_and_throw(one.a_max, n_steps=300), record=False, substeps=1
    )
    assert bool(flagged.diverged)


@pytest.mark.slow
def test_rank_correlations_of_the_hw_factors():
    sc = mc.sample_scenarios(jax.random.key(3), 40, hw=True)
    runs = {"x": {"rmse_cartesian": -np.asarray(sc.joint_stiffness), "diverged": np.zeros(40, bool)}}
    rho = mc.rank_correlations(sc, runs)["x"]
    assert rho["joint_stiffness"] == pytest.approx(-1.0) and abs(rho["delay_steps"]) < 0.5
    rigid = mc.rank_correlations(mc.sample_scenarios(jax.random.key(3), 40), runs)["x"]
    assert "joint_stiffness" not in rigid and "delay_steps" not in rigid


@pytest.mark.slow
def test_cli_hw_flag_and_bad_hw_ranges(tmp_path):
    from dcaljax import cli
    from dcaljax.cli.montecarlo import Config

    gains = tmp_path / "k01.json"
    dj.save_gains(gains, "rdcal_ag", _k01())
    out = tmp_path / "hw"
    p = _run(
        [
            "-m",
            "dcaljax.cli.montecarlo",
            "--n",
            "3",
            "--controllers",
            "rdcal_ag",
            "--gains",
            str(gains),
            "--n-steps",
            "400",
            "--no-plots",
            "--hw",
            "--joint-stiffness",
            "4e4",
            "6e4",
            "--delay-steps",
            "1",
            "2",
            "--out",
            str(out),
        ]
    )
    assert p.returncode == 0, p.stderr[-3000:]
    res = json.load(open(out / "results.json"))
    c = res["config"]
    assert c["hw"] is True and c["ranges"]["joint_stiffness"] == [4e4, 6e4] and c["ranges"]["delay_steps"] == [1, 2]
    assert c["hw_fixed"] == mc.hw_fixed()
    rows = np.genfromtxt(out / "samples.csv", delimiter=",", names=True)
    assert np.all((rows["joint_stiffness_Nm_per_rad"] >= 4e4) & (rows["joint_stiffness_Nm_per_rad"] <= 6e4))
    assert set(rows["delay_steps"].tolist()) <= {1.0, 2.0}
    assert res["summary"]["rdcal_ag"]["n_diverged"] == 0 == rows["rdcal_ag_diverged"].sum()
    assert set(res["rank_correlation_rmse_tc"]["rdcal_ag"]) >= {"joint_stiffness", "delay_steps"}
    # the study's configuration reads back as written (what --resume relies on)
    doc = json.load(open(out / "results.json"))["config"]
    cfg = Config(
        n=3,
        controllers=("rdcal_ag",),
        gains=doc["gains"],
        gains_files=(str(gains),),
        seed=0,
        chunk=128,
        n_steps=400,
        saturate=False,
        ranges={k: tuple(v) for k, v in doc["ranges"].items()},
        plots=False,
        devices=1,
        hw=True,
    )
    assert cli.config_from_json(Config, cli.config_to_json(cfg), "c") == cfg
    for args in (
        ["--joint-stiffness", "4e4", "6e4"],
        ["--hw", "--delay-steps", "0", "1.5"],
        ["--hw", "--joint-stiffness", "-1", "6e4"],
        ["--hw", "--joint-stiffness", "nan", "6e4"],
    ):
        p = _run(["-m", "dcaljax.cli.montecarlo", "--n", "2", *args, "--out", str(tmp_path / "o")])
        assert p.returncode == 2, (args, p.stderr)
        err = p.stderr.strip().splitlines()
        named = err[0].replace("-", "_") if err else ""  # the range, or the option (NaN: refused by its type)
        assert len(err) == 1 and ("joint_stiffness" in named or "delay_steps" in named), (args, err)
    assert not (tmp_path / "o").exists()
