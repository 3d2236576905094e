"""The tuner's command line (`python -m tune.optimize`): the output-folder policy (never deletes
what it did not write), interruptions (Ctrl-C / SIGTERM checkpoint and exit 130, `--resume`
finishes), `--resume` checks of checkpoint.json and config.json before any step, file
permissions, the typed configuration. Runs on the short task of tests/test_tune.py."""

import ast
import json
import os
import shutil
import signal
import stat
import subprocess
import sys

import pytest

from dcaljax import cli
from dcaljax.files.gains_file import load_gains
from tune import optimize as opt

N_SHORT = 400
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SHORT = ("--plant", "rigid", "--n-steps", str(N_SHORT), "--eval-seeds", "1", "--no-plots")  # the ideal-plant study


def _main(*args):
    return opt.main([*args, *SHORT])


def _files(folder):
    return sorted(os.path.relpath(os.path.join(r, f), folder) for r, _, fs in os.walk(folder) for f in fs)


def _cmd(*args):
    return [sys.executable, "-m", "tune.optimize", *args]


# ----------------------------------------------------------------------- output folder


def test_overwrite_never_deletes_a_foreign_folder(tmp_path, capsys):
    """`--overwrite` of a folder the tuner did not write is refused and nothing is deleted."""
    precious = tmp_path / "precious"
    (precious / "sub").mkdir(parents=True)
    (precious / "thesis.txt").write_text("x")
    before = _files(precious)
    assert _main("--steps", "1", "--out", str(precious), "--overwrite") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not written by" in err[0], err
    assert _files(precious) == before and (precious / "sub").is_dir()
    assert not os.path.exists(str(precious) + ".partial")


def test_overwrite_refuses_the_current_folder(tmp_path, monkeypatch, capsys):
    (tmp_path / "keep.txt").write_text("x")
    monkeypatch.chdir(tmp_path)
    assert _main("--steps", "1", "--out", ".", "--overwrite") == 2
    assert (tmp_path / "keep.txt").read_text() == "x"
    assert "current folder" in capsys.readouterr().err


@pytest.mark.parametrize(
    "args",
    [
        ("--out", ""),
        ("--out", " "),
        ("--tune", ","),
        ("--tune", "K,,Lambda_pm"),
        ("--tune", "K,K"),
        ("--eval", "1"),
        ("--ste", "1"),
        ("--scenarios", "S1,"),
        ("--devices", "0"),
    ],
)
def test_silently_reinterpreted_input_is_refused(tmp_path, capsys, args):
    """`--out ""` (was: out/tuned), `--tune ,` (was: every gain), prefix abbreviations (were
    the long option), an empty scenario, zero devices: one line, exit 2, nothing written."""
    out = tmp_path / "o"
    extra = () if args[0] == "--out" else ("--out", str(out))
    assert _main("--steps", "1", *args, *extra) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "error" in err[0], err
    assert not out.exists() and not os.path.exists(str(out) + ".partial")
    assert not os.path.exists(os.path.join(ROOT, "out", "tuned.partial"))


@pytest.mark.slow
def test_empty_out_accepted_files_readable_and_own_folder_replaced(tmp_path):
    """An existing empty --out is accepted; every file the run writes has the permissions of a
    plain open (0666 less the umask), is listed in the manifest, and config.json reads back as
    the typed configuration; --overwrite then replaces this folder (the tuner's own)."""
    out = tmp_path / "run"
    out.mkdir()
    old = os.umask(0o022)
    try:
        assert _main("--steps", "1", "--out", str(out)) == 0
    finally:
        os.umask(old)
    files = _files(out)
    assert {
        "gains.json",
        "history.csv",
        "report.md",
        "results.json",
        "config.json",
        opt.CHECKPOINT,
        cli.MANIFEST,
    } <= set(files)
    for f in files:
        assert stat.S_IMODE(os.stat(out / f).st_mode) == 0o644, f
    with open(out / cli.MANIFEST) as f:
        man = json.load(f)
    assert man["program"] == opt.NAME and set(man["files"]) == set(files) - {cli.MANIFEST}
    with open(out / "config.json") as f:
        cfg = cli.config_from_json(opt.Config, json.load(f), "config.json")
    assert cfg.controller == "rdcal_ag" and cfg.steps == 1 and cfg.scenarios == ("S1", "S2")
    (out / "report.md").write_text("old")
    assert _main("--steps", "1", "--out", str(out), "--overwrite") == 0
    assert (out / "report.md").read_text() != "old"
    assert not os.path.exists(str(out) + ".partial")


def test_report_does_not_import_optimize():
    """No import circle tune/optimize <-> tune/report: report needs nothing of optimize."""
    with open(os.path.join(ROOT, "tune", "report.py")) as f:
        tree = ast.parse(f.read())
    mods = [n.module or "" for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)]
    mods += [a.name for n in ast.walk(tree) if isinstance(n, ast.Import) for a in n.names]
    assert not [m for m in mods if m.endswith("optimize")], mods


# ------------------------------------------------------------------------- --resume checks


@pytest.fixture(scope="module")
def halted(tmp_path_factory):
    """A run halted after step 1 of 3 (as if killed): its .partial folder holds step 1."""
    tmp = tmp_path_factory.mktemp("halted")
    out = tmp / "run"
    assert _main("--steps", "3", "--halt-after", "1", "--out", str(out)) == 0
    assert (tmp / "run.partial" / opt.CHECKPOINT).exists()
    return tmp / "run.partial"


def _copy(halted, tmp_path):
    out = tmp_path / "run"
    shutil.copytree(halted, str(out) + ".partial")
    return out, tmp_path / "run.partial"


def _edit_config(partial, **kw):
    with open(partial / "config.json") as f:
        cfg = json.load(f)
    cfg.update(kw)
    (partial / "config.json").write_text(json.dumps(cfg))


def _refused(out, partial, capsys, *words, extra=()):
    ck = (partial / opt.CHECKPOINT).read_bytes()
    assert opt.main(["--resume", str(out), *extra]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "Traceback" not in err[0], err
    for w in words:
        assert w in err[0], (w, err)
    assert (partial / opt.CHECKPOINT).read_bytes() == ck  # no step ran
    assert not out.exists()


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_of_another_controller(halted, tmp_path, capsys):
    """A folder mixing two laws of the same number of gains (was: NaN steps, then IndexError)."""
    out, partial = _copy(halted, tmp_path)
    _edit_config(partial, controller="rdcal_ag_nrm", controllers=["rdcal_ag_nrm"])
    _refused(out, partial, capsys, opt.CHECKPOINT, "rdcal_ag", "delete")


@pytest.mark.slow
def test_resume_refuses_a_checkpoint_of_another_method(halted, tmp_path, capsys):
    out, partial = _copy(halted, tmp_path)
    _edit_config(partial, method="adam")
    _refused(out, partial, capsys, opt.CHECKPOINT, "adam")


@pytest.mark.slow
def test_resume_names_a_truncated_checkpoint_and_the_remedy(halted, tmp_path, capsys):
    """Was: 'tuning failed: Expecting ',' delimiter', naming neither the file nor the remedy."""
    out, partial = _copy(halted, tmp_path)
    text = (partial / opt.CHECKPOINT).read_text()
    (partial / opt.CHECKPOINT).write_text(text[: len(text) // 2])
    _refused(out, partial, capsys, str(partial / opt.CHECKPOINT), "not valid JSON", "delete")


@pytest.mark.slow
def test_resume_names_a_truncated_config(halted, tmp_path, capsys):
    out, partial = _copy(halted, tmp_path)
    text = (partial / "config.json").read_text()
    (partial / "config.json").write_text(text[:-20])
    _refused(out, partial, capsys, str(partial / "config.json"), "not valid JSON")


@pytest.mark.parametrize(
    "field,value",
    [
        ("tau_margin", 5.0),
        ("lr", -1.0),
        ("steps", 0),
        ("scenarios", ["S7"]),
        ("eval_seeds", "two"),
        ("box", 0.5),
        ("tune", ["nope"]),
    ],
)
@pytest.mark.slow
def test_resume_refuses_a_bad_value_in_config_before_any_step(halted, tmp_path, capsys, field, value):
    """Was: found only after every step had run."""
    out, partial = _copy(halted, tmp_path)
    _edit_config(partial, **{field: value})
    _refused(out, partial, capsys, "config.json")


@pytest.mark.slow
def test_resume_refuses_another_device_count(halted, tmp_path, capsys):
    out, partial = _copy(halted, tmp_path)
    with open(partial / "config.json") as f:
        nd = json.load(f)["devices"]
    _refused(out, partial, capsys, "device", extra=("--devices", str(nd + 1)))


# ------------------------------------------------------------------------- interruptions


def _interrupt_at(args, marker, sig, timeout=900):
    """Run the tuner in a subprocess, send `sig` once a stdout line starts with `marker`;
    (return code, stdout, stderr)."""
    p = subprocess.Popen(
        _cmd(*args, *SHORT), cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
    )
    lines = []
    try:
        for line in p.stdout:
            lines.append(line)
            if line.startswith(marker):
                p.send_signal(sig)
                break
        out, err = p.communicate(timeout=timeout)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    return p.returncode, "".join(lines) + out, err


def _check_interrupted(rc, out, err, partial, target):
    assert rc in (130, 143), (rc, out[-2000:], err[-3000:])  # SIGINT 130, SIGTERM 143
    assert "Traceback" not in err, err
    last = [ln for ln in err.splitlines() if "interrupted" in ln]
    assert len(last) == 1 and f"--resume {target}" in last[0], err
    with open(partial / opt.CHECKPOINT) as f:
        return json.load(f)


@pytest.mark.slow
def test_ctrl_c_during_the_steps_checkpoints_and_resume_finishes(tmp_path):
    """SIGINT after the first step line: exit 130, one line saying how to continue, every
    logged step in the checkpoint (none lost); `--resume` then finishes the run."""
    out = tmp_path / "run"
    rc, so, err = _interrupt_at(("--steps", "4", "--out", str(out)), "step 1/", signal.SIGINT)
    state = _check_interrupted(rc, so, err, tmp_path / "run.partial", out)
    logged = max(int(ln.split()[1].split("/")[0]) for ln in so.splitlines() if ln.startswith("step "))
    assert state["step"] == logged >= 1
    p = subprocess.run(_cmd("--resume", str(out)), cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    name, g = load_gains(out / "gains.json")
    assert name == "rdcal_ag" and not (tmp_path / "run.partial").exists()


@pytest.mark.slow
def test_sigterm_during_the_held_out_evaluation_exits_130_and_resumes(tmp_path):
    """SIGTERM once the held-out evaluation starts (was: killed, or a segfault on Ctrl-C):
    exit 130 with the checkpoint of the last step; `--resume` evaluates and finishes."""
    out = tmp_path / "run"
    rc, so, err = _interrupt_at(("--steps", "1", "--out", str(out)), "evaluating on", signal.SIGTERM)
    state = _check_interrupted(rc, so, err, tmp_path / "run.partial", out)
    assert state["step"] == 1
    assert not (tmp_path / "run.partial" / "results.json").exists()
    p = subprocess.run(_cmd("--resume", str(out)), cwd=ROOT, capture_output=True, text=True, timeout=900)
    assert p.returncode == 0, p.stderr[-3000:]
    assert (out / "results.json").exists() and (out / "gains.json").exists()


# ------------------------------------------------------------------------- held-out scenarios


def test_held_out_scenarios_are_the_training_family():
    from types import SimpleNamespace as NS
    from tune.setup import eval_names

    assert eval_names(NS(monte_carlo=None, scenarios=("S1", "S2")), None) == ("S1", "S2")  # today's default
    assert eval_names(NS(monte_carlo=None, scenarios=("S2",)), None) == ("S1", "S2")
    assert eval_names(NS(monte_carlo=None, scenarios=("S1-hw", "S2-hw")), None) == ("S1-hw", "S2-hw")
    assert eval_names(NS(monte_carlo=None, scenarios=("S1", "S2-hw")), None) == ("S1", "S2", "S1-hw", "S2-hw")
    assert eval_names(NS(monte_carlo=16, scenarios=("S1-hw",)), None) == ("S1", "S2")  # sampled: the rigid plant


@pytest.mark.slow
def test_tuned_on_the_hw_plant_is_evaluated_on_it(tmp_path):
    """--scenarios S1-hw,S2-hw: the held-out report is on S1-hw and S2-hw (was: S1 and S2), the
    numbers those of a direct simulate of the hardware plant on the held-out keys."""
    import numpy as np
    import dcaljax as dj
    from dcaljax.tuning.objective import eval_keys, truncate_task

    g = dict(dj.paper_gains("rdcal_ag"))
    dj.save_gains(tmp_path / "k01.json", "rdcal_ag", {**g, "K": 0.1 * g["K"]})  # stable on S1-hw, S2-hw
    out = tmp_path / "hw"
    assert (
        _main(
            "--scenarios",
            "S1-hw,S2-hw",
            "--method",
            "adam",
            "--steps",
            "1",
            "--init",
            str(tmp_path / "k01.json"),
            "--out",
            str(out),
        )
        == 0
    )
    with open(out / "results.json") as f:
        res = json.load(f)
    assert list(res["before"]) == list(res["after"]) == ["S1-hw", "S2-hw"]
    report = (out / "report.md").read_text()
    assert "RMSE_Tc S1-hw (mm)" in report and "RMSE_Tc S1 (mm)" not in report and "in both S1-hw and S2-hw" in report
    keys = eval_keys(0, 1, 2)
    for lab, gains in (("before", load_gains(tmp_path / "k01.json")[1]), ("after", load_gains(out / "gains.json")[1])):
        for i, s in enumerate(("S1-hw", "S2-hw")):
            sc = dj.scenario(s)
            task = truncate_task(dj.pick_and_throw(sc.a_max, n_steps=dj.model.trajectory.default_horizon()), N_SHORT)
            run = lambda sc: float(
                dj.rmse_cartesian(dj.simulate(dj.T3KR(), "rdcal_ag", gains, sc, keys[0, i], task, record=False))
            )
            hw = run(sc)
            np.testing.assert_allclose(res[lab][s]["rmse_tc"], hw, rtol=1e-9)
            assert abs(run(dj.scenario(s[:2])) - hw) > 1e-3 * hw  # and not the rigid plant's number


@pytest.mark.slow
def test_schedule_run_writes_a_schedule_file_and_refuses_monte_carlo(tmp_path, capsys):
    """--schedule carry: 16 parameters, a gains file with a value per phase that load_gains refuses
    and load_schedule reads, the report's figures drawn with the schedule; --monte-carlo refused."""
    import numpy as np
    import dcaljax as dj

    out = tmp_path / "sched"
    assert (
        opt.main(
            [
                "--plant",
                "rigid",
                "--schedule",
                "carry",
                "--method",
                "adam",
                "--steps",
                "1",
                "--n-steps",
                str(N_SHORT),
                "--eval-seeds",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    name, g, schedule = dj.load_schedule(out / "gains.json")
    assert name == "rdcal_ag" and schedule == "carry" and np.shape(g["Lambda_pm"]) == (2,)
    assert not np.allclose(g["Lambda_pm"][0], g["Lambda_pm"][1])  # the two phases were tuned apart
    with pytest.raises(ValueError, match="load_schedule"):
        load_gains(out / "gains.json")
    assert "two phases" in (out / "report.md").read_text() and (out / "errors.png").exists()
    assert _main("--schedule", "carry", "--monte-carlo", "2", "--out", str(tmp_path / "x")) == 2
    assert "--schedule cannot be combined with --monte-carlo" in capsys.readouterr().err
