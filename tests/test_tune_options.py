"""Two options of `python -m tune.optimize`: `--scenario-file` (tune around the plant of a
scenario file, e.g. an identified one) and `--deflection` (the deflection-compensated law,
k_hat tuned with the gains). Short in-process runs on the first samples of the task."""

import json

import numpy as np
import pytest

import dcaljax as dj
from dcaljax.sim.controllers.deflection import K_HAT0
from tune import optimize as opt
from dcaljax.tuning import families as plant

N_SHORT = 200
SHORT = (
    "--n-steps",
    str(N_SHORT),
    "--eval-seeds",
    "1",
    "--no-plots",
    "--steps",
    "1",
    "--validate",
    "0",
    "--popsize",
    "2",
    "--warmup",
    "0",
)


def _main(*args):
    return opt.main([*args, *SHORT])


def _identified(tmp_path):
    """A hardware scenario unlike S1-hw (softer joints, two samples of delay), saved as a file."""
    sc = dj.scenario("S1-hw")._replace(joint_stiffness=4.0e4, delay_steps=2)
    path = tmp_path / "identified.json"
    dj.save_scenario(path, sc)
    return path, sc


@pytest.mark.slow
def test_scenario_file_tunes_around_its_plant_and_names_it(tmp_path, capsys):
    path, sc = _identified(tmp_path)
    out = tmp_path / "run"
    assert _main("--scenario-file", str(path), "--draws", "1", "--out", str(out)) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["scenario_file"] == str(path) and cfg["scenarios"] == [] and cfg["plant"] == "hw"
    assert cfg["constrain_torque"] and cfg["risk"] != "mean"
    res = json.loads((out / "results.json").read_text())
    assert list(res["after"]) == ["identified.json"]  # the held-out report runs on the file's scenario
    report = (out / "report.md").read_text()
    assert (
        "RMSE_Tc reduced by >= 30 % in identified.json:" in report
        and "torque within 28.9 N m in identified.json" in report
    )
    law, g = dj.load_gains(out / "gains.json")
    assert law == "rdcal_ag" and "k_hat" not in g
    capsys.readouterr()
    assert opt.main(["--resume", str(out)]) == 0  # config.json reads back, the file's run is finished
    assert "already finished" in capsys.readouterr().out
    # the training draws are centred on the file's plant, not on S1-hw
    scs, names = plant.training_around(dj.load_scenario(path), 0, 4, "x")
    k = np.array([float(s.joint_stiffness) for s in scs[1:]])
    assert names[0] == "x" and np.all((0.7 * 4e4 <= k) & (k <= 1.3 * 4e4)) and float(scs[0].joint_stiffness) == 4e4
    assert {int(s.delay_steps) for s in scs[1:]} <= {1, 2, 3}


def test_bad_scenario_file_and_conflicts_are_refused_in_one_line(tmp_path, capsys):
    path, _ = _identified(tmp_path)
    bad = tmp_path / "bad.json"
    bad.write_text('{"format": "something else"}')
    rigid = tmp_path / "rigid.json"
    dj.save_scenario(rigid, dj.scenario("S1"))
    for args in (
        ("--scenario-file", str(rigid), "--corners"),  # no hardware: no corner to train on
        ("--scenario-file", str(tmp_path / "missing.json")),
        ("--scenario-file", str(bad)),
        ("--scenario-file", str(path), "--scenarios", "S1"),
        ("--scenario-file", str(path), "--monte-carlo", "4"),
        ("--scenario-file", str(path), "--plant", "rigid"),
        ("--deflection", "--controller", "rdcal_ag_defl"),
        ("--delay", "1"),  # a delay replaces a scenario file's
        ("--scenario-file", str(rigid), "--delay", "1"),  # which needs one
        ("--scenario-file", str(path), "--delay", "9"),  # beyond the delay buffer
    ):
        assert _main(*args, "--out", str(tmp_path / "o")) == 2, args
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "error" in err[0], (args, err)
        assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()


@pytest.mark.slow
def test_deflection_tunes_the_compensated_law_with_k_hat(tmp_path):
    out = tmp_path / "defl"
    assert _main("--deflection", "--draws", "0", "--out", str(out)) == 0
    law, g = dj.load_gains(out / "gains.json")
    assert law == "rdcal_ag_defl" and "k_hat" in g and float(np.asarray(g["k_hat"])) > 0
    res = json.loads((out / "results.json").read_text())
    assert res["controller"] == "rdcal_ag_defl" and "k_hat" in res["tuned"]
    assert res["start_gains"]["k_hat"] == K_HAT0
    from dcaljax.cli import montecarlo as mc  # the Monte Carlo study takes the file for the compensated law

    a = mc._parser().parse_args(["--controllers", "rdcal_ag_defl", "--gains", str(out / "gains.json")])
    assert mc.config_from_args(a).gains["rdcal_ag_defl"]["k_hat"] == float(np.asarray(g["k_hat"]))
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["deflection"] is True and cfg["controller"] == "rdcal_ag_defl"
    assert opt.config_from_args(
        opt.parser().parse_args(["--deflection", "--controller", "all"]), 1
    ).controllers == tuple(f"{n}_defl" for n in opt.ALL_LAWS)


def test_deflection_from_init_gains_adds_k_hat(tmp_path):
    """--init with the plain law's gains: the compensated law starts from them plus k_hat = K_HAT0."""
    p = tmp_path / "g.json"
    dj.save_gains(p, "dcal", dj.paper_gains("dcal"))
    cfg = opt.config_from_args(opt.parser().parse_args(["--deflection", "--init", str(p)]), 1)
    assert cfg.controllers == ("dcal_defl",) and cfg.init_gains == {**dj.paper_gains("dcal"), "k_hat": K_HAT0}


def test_deflection_on_a_scenario_file_starts_k_hat_at_its_stiffness(tmp_path):
    """An identified plant supplies k_hat: the start is the file's joint stiffness (4e4), the
    other gains the hardware start (Table 2, K x 0.1); without the file, K_HAT0."""
    from tune.config import space_of

    path, _ = _identified(tmp_path)
    a = opt.parser().parse_args(["--deflection", "--scenario-file", str(path)])
    cfg = opt.config_from_args(a, 1)
    base = space_of(cfg, cfg.controller, a.training_file).base_gains()
    k01 = plant.start_gains("rdcal_ag_defl", "hw")
    assert float(base["k_hat"]) == 4.0e4 and float(base["K"]) == pytest.approx(float(k01["K"]))
    cfg0 = opt.config_from_args(opt.parser().parse_args(["--deflection"]), 1)
    assert float(space_of(cfg0, cfg0.controller).base_gains()["k_hat"]) == K_HAT0


def test_time_schedule_and_smooth_loss_options_build_their_space_and_loss():
    """--schedule time:K: K knots of every tuned gain (8 x K with --per-joint x 4); --risk
    softcvar / entropic and --torque-residual reach the Problem's loss; bad values exit 2."""
    from tune.config import space_of
    from tune.setup import problem

    parse = lambda *a: opt.config_from_args(opt.parser().parse_args(list(a)), 1)
    cfg = parse("--schedule", "time:8", "--per-joint", "--risk", "softcvar:0.25:0.02", "--torque-residual", "1e3")
    sp = space_of(cfg, cfg.controller)
    assert sp.schedule == "time:8" and sp.size == len(sp.names) * 8 * 4 and sp.timed
    assert cfg.risk == "softcvar:0.25:0.02" and cfg.torque_residual == 1e3
    L = problem(cfg, cfg.controller, None).loss
    assert L.risk == "softcvar:0.25:0.02" and L.torque_residual == 1e3
    assert space_of(parse("--schedule", "carry"), "rdcal_ag").schedule == "carry"
    assert space_of(parse(), "rdcal_ag").schedule is None and parse().torque_residual == 0.0
    for bad in (
        ("--schedule", "time:1"),
        ("--schedule", "time:x"),
        ("--risk", "softcvar:1:0.1"),
        ("--torque-residual", "-1"),
    ):
        with pytest.raises(opt.UsageError):
            parse(*bad)


def test_delay_replaces_the_scenario_file_s_in_training_and_validation(tmp_path):
    """A MuJoCo log's identified model chose delay 0 for the robot's 1 and gains tuned around it
    went over the torque limit in 15 of 256 draws at delay 2, which its family (0-1) never saw
    (docs/RESULTS.md section 11). --delay N puts a known delay in the file's place: the nominal
    scenario, its draws (N +- 1), its corner (N + 1) and the validation's draws, named in the label."""
    from tune.setup import problem

    path, sc = _identified(tmp_path)  # delay 2 in the file
    runs = {}
    for extra in ((), ("--delay", "0")):
        a = opt.parser().parse_args(["--scenario-file", str(path), "--draws", "6", "--validate", "4", *extra])
        cfg = opt.config_from_args(a, 1)
        runs[extra] = (cfg, problem(cfg, "rdcal_ag", a.training_file))
    cfg, pb = runs[("--delay", "0")]
    assert cfg.scenario_delay == 0 and runs[()][0].scenario_delay is None
    delays = [int(s.delay_steps) for s in pb.train]
    assert pb.train_names[0] == "identified.json (delay 0)" and delays[0] == 0
    assert set(delays[1:-1]) <= {0, 1} and delays[-1] == 1, delays  # draws around 0; the corner at 0 + 1
    assert float(pb.train[0].joint_stiffness) == 4e4  # the rest of the file kept
    assert {int(d) for d in pb.validation.scenarios.delay_steps} <= {0, 1}  # validated around delay 0 too
    assert [int(s.delay_steps) for s in runs[()][1].train][0] == 2 and runs[()][1].train_names[0] == "identified.json"
