"""The tuner's robust default on its command line: the hardware family by default, `--plant rigid`
as today's ideal-plant study, and the held-out validation in the run's own report."""

import json

import numpy as np
import pytest

import dcaljax as dj
from dcaljax import cli
from dcaljax.tuning import Objective, from_params, make_space, to_params
from dcaljax.tuning import loop
from tune import optimize as opt
from dcaljax.tuning import families as plant
from tune.config import DEFAULTS, default_tuned
from dcaljax.tuning.methods import get

N_SHORT = 400
SHORT = ("--n-steps", str(N_SHORT), "--eval-seeds", "1", "--no-plots")


def _main(*args):
    return opt.main([*args, *SHORT])


def _config(*args):
    a = opt.parser().parse_args(list(args))
    return opt.config_from_args(a, 1)


def test_the_default_is_the_hardware_family_with_its_risk_constraint_and_validation():
    c = _config()
    assert c.plant == "hw" and c.scenarios == ("S1-hw", "S2-hw") and c.draws == plant.N_DRAWS
    assert c.risk != "mean" and c.constrain_torque and c.validation_draws >= 256 and c.corners
    r = _config("--plant", "rigid")
    assert r.scenarios == ("S1", "S2") and r.draws == 0 and r.risk == "mean" and not r.constrain_torque
    assert r.validation_draws == 0 and not r.corners
    assert not _config("--no-corners").corners
    e = _config("--scenarios", "S1,S2")
    assert (e.scenarios, e.draws, e.risk, e.constrain_torque, e.validation_draws) == (
        r.scenarios,
        r.draws,
        r.risk,
        r.constrain_torque,
        r.validation_draws,
    )
    assert _config("--risk", "max").risk == "max"


@pytest.mark.parametrize(
    "args, words",
    [
        (("--risk", "cvar:2"), "risk"),
        (("--validate", "-1"), "validate"),
        (("--plant", "soft"), "plant"),
        (("--draws", "2", "--monte-carlo", "4"), "monte-carlo"),
    ],
)
def test_bad_robust_options_exit_2_in_one_line(tmp_path, capsys, args, words):
    assert opt.main([*args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err and not (tmp_path / "o").exists()


@pytest.mark.slow
def test_plant_rigid_reproduces_the_rigid_study(tmp_path):
    """--plant rigid and --scenarios S1,S2 write the same gains.json, byte for byte, and those are
    the gains of the mean-loss objective on S1 + S2 run through the loop directly."""
    a, b = tmp_path / "a", tmp_path / "b"
    assert _main("--plant", "rigid", "--steps", "2", "--out", str(a)) == 0
    assert _main("--scenarios", "S1,S2", "--steps", "2", "--out", str(b)) == 0
    assert (a / "gains.json").read_bytes() == (b / "gains.json").read_bytes()
    space = make_space("rdcal_ag", tune=default_tuned("rdcal_ag"))
    D = DEFAULTS
    obj = Objective(
        space, ("S1", "S2"), n_steps=N_SHORT, seed=0, w_tau=D["w_tau"], w_tv=D["w_tv"], tau_margin=D["tau_margin"]
    )
    m = get("lm")
    opts = dict(m.defaults)
    st = loop.start("lm", m, obj, to_params(space, space.base_gains()), opts, log=lambda s: None)
    st = loop.run(m, obj, st, 2, opts=opts, log=lambda s: None)
    law, g = dj.load_gains(a / "gains.json")
    want = from_params(space, np.asarray(st["best_u"]))
    for k in want:
        assert float(np.asarray(g[k])) == float(np.asarray(want[k])), k
    res = json.loads((a / "results.json").read_text())
    assert res.get("validation") is None


@pytest.mark.slow
def test_a_short_hw_run_reports_its_validation_and_margins(tmp_path):
    out = tmp_path / "hw"
    assert _main("--draws", "1", "--steps", "1", "--validate", "4", "--out", str(out)) == 0
    res = json.loads((out / "results.json").read_text())
    v = res["validation"]
    assert v["n"] == 4 and set(v["sets"]) >= {"tuned", "table2_k01"}
    for s in v["sets"].values():
        assert 0 <= s["within_limit"] <= 1 and s["n_diverged"] + np.isfinite(s["rmse_tc_mean"] or np.nan) >= 1
    assert set(v["margins"]["tuned"]) >= {"delay", "stiffness", "alpha_lo", "alpha_hi"}
    md = (out / "report.md").read_text()
    assert "Held-out hardware Monte Carlo" in md and "Margins" in md


def test_the_default_trains_on_the_nominal_draws_and_corners():
    """Names and order of the default training family: S1-hw, S2-hw, the draws, the two corners
    (each the unfavourable end of the ranges about its scenario); --no-corners drops them."""
    from tune.setup import problem

    train = lambda cfg: (lambda pb: (pb.train, pb.train_names))(problem(cfg, cfg.controller, None))
    scs, names = train(_config())
    assert names == ("S1-hw", "S2-hw", *(f"hw{i}" for i in range(plant.N_DRAWS)), "S1-hw-corner", "S2-hw-corner")
    for sc, n in zip(scs[-2:], ("S1-hw", "S2-hw")):
        want = plant.corner(dj.scenario(n))
        for f in ("delay_steps", "joint_stiffness", "torque_bw_hz", "I_arm_error", "a_max"):
            assert float(getattr(sc, f)) == float(getattr(want, f)), (n, f)
    assert train(_config("--no-corners"))[1] == names[:-2]
    with pytest.raises(cli.UsageError, match="corners"):
        _config("--corners", "--plant", "rigid")
