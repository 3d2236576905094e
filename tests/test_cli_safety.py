"""What a new user breaks (issue 23), per class: data loss, invalid JSON, late refusals, a NaN
chunk on resume, provenance, friction (signals, hangs and tracebacks: test_cli_signals.py)."""

import json
import os

import numpy as np
import pytest

import dcaljax as dj
from dcaljax import cli
from dcaljax.files.json_file import strict, write_json

MC, PAPER = "python -m dcaljax.cli.montecarlo", "python -m dcaljax.cli.paper"


def _strict_load(path):
    """JSON that a strict reader accepts (no NaN / Infinity)."""

    def refuse(c):
        raise ValueError(f"non-standard JSON constant {c}")

    with open(path) as f:
        return json.load(f, parse_constant=refuse)


def _own_folder(d, prog, files=("r.json",)):
    d.mkdir()
    for f in files:
        (d / f).write_text("{}")
    (d / cli.MANIFEST).write_text(json.dumps({"program": prog, "files": list(files)}))


# ------------------------------------------------------------------------- data loss


def test_overwrite_refuses_the_users_empty_folder_in_its_own(tmp_path):
    d = tmp_path / "out"
    _own_folder(d, "prog")
    (d / "mine").mkdir()  # the user's, empty
    with pytest.raises(cli.UsageError, match="mine"):
        cli.OutputFolder(d, "prog", overwrite=True)
    assert (d / "mine").is_dir()


def test_commit_removes_only_the_files_of_the_old_run(tmp_path):
    d = tmp_path / "out"
    _own_folder(d, "prog")
    out = cli.OutputFolder(d, "prog", overwrite=True)
    out.begin()
    out.write_json("new.json", {"a": 1})
    (d / "late.txt").write_text("the user's, written during the run")
    with pytest.raises(cli.UsageError, match="did not write"):
        out.commit()  # checked again at the end: refused, nothing moved
    assert (d / "late.txt").read_text().startswith("the user's") and (d / "r.json").exists()
    os.unlink(d / "late.txt")
    out.commit()
    assert sorted(os.listdir(d)) == sorted([cli.MANIFEST, "new.json"])
    assert not [p for p in os.listdir(tmp_path) if ".old-" in p]


def test_forget_keeps_a_users_file(tmp_path):
    out = cli.OutputFolder(tmp_path / "out", "prog")
    out.begin()
    out.write_json("state/a.json", {})
    (tmp_path / "out.partial" / "state" / "note.txt").write_text("x")
    out.forget("state")
    assert (tmp_path / "out.partial" / "state" / "note.txt").read_text() == "x"


def test_resumed_overwrite_run_may_replace_its_old_folder(tmp_path):
    d = tmp_path / "out"
    _own_folder(d, "prog")
    first = cli.OutputFolder(d, "prog", overwrite=True)
    first.begin()
    first.write_json("part.json", {})  # then interrupted
    (tmp_path / "out.partial" / ".dcaljax-tmp-x").write_text("")  # a write the interrupt cut short
    again = cli.OutputFolder(d, "prog", resume=True)
    assert again.overwrite  # as the run was started
    again.commit()
    assert sorted(os.listdir(d)) == sorted([cli.MANIFEST, "part.json"])


def test_refusal_names_the_other_program(tmp_path):
    d = tmp_path / "out"
    _own_folder(d, "python -m tune.optimize")
    with pytest.raises(cli.UsageError, match="written by python -m tune.optimize"):
        cli.OutputFolder(d, MC, overwrite=True)


def test_output_file_overwrite_only_of_the_programs_own(tmp_path):
    f = tmp_path / "t.json"
    for text, ok in (
        ('{"a": 1}', False),
        ("not json", False),
        (json.dumps({"program": "other"}), False),
        (json.dumps({"program": PAPER}), True),
    ):
        f.write_text(text)
        if ok:
            assert cli.check_output_file(f, True, "--json", prog=PAPER) == str(f)
        else:
            with pytest.raises(cli.UsageError, match="not written by"):
                cli.check_output_file(f, True, "--json", prog=PAPER)


@pytest.mark.parametrize(
    "prog, args",
    [
        ("montecarlo", ["--n", "2", "--out", "{d}", "--overwrite"]),
        ("paper", ["--out", "{d}", "--overwrite"]),
        ("paper", ["--out", "{o}", "--json", "{d}/thesis.txt", "--overwrite"]),
        ("paper", ["--out", "{d}", "--json", "{d}/.dcaljax-output.json"]),
    ],
)
def test_a_foreign_file_under_every_write_path_is_kept(tmp_path, capsys, prog, args):
    import importlib

    d = tmp_path / "precious"
    d.mkdir()
    (d / "thesis.txt").write_text("x")
    (tmp_path / "precious.partial").mkdir()  # an OUT.partial the program did not write
    (tmp_path / "precious.partial" / "x").write_text("x")
    argv = [a.format(d=d, o=tmp_path / "o") for a in args]
    assert importlib.import_module(f"dcaljax.cli.{prog}").main(argv) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert (d / "thesis.txt").read_text() == "x" and (tmp_path / "precious.partial" / "x").exists()
    assert not (tmp_path / "o").exists()


def test_a_link_is_never_written_through_or_replaced(tmp_path):
    """Issue 31: a symbolic link given as the output was replaced (a file) or written through (a
    folder: OUT's results went to the link's target). Refused, with --overwrite too."""
    target = tmp_path / "target.json"
    target.write_text(json.dumps({"program": PAPER}))  # even a file the program wrote, behind a link
    os.symlink(target, tmp_path / "link.json")
    (tmp_path / "dir").mkdir()
    os.symlink(tmp_path / "dir", tmp_path / "dirlink")
    for overwrite in (False, True):
        with pytest.raises(cli.UsageError, match="is a symbolic link"):
            cli.check_output_file(tmp_path / "link.json", overwrite, "--json", prog=PAPER)
        with pytest.raises(cli.UsageError, match="is a symbolic link"):
            cli.check_output_file(tmp_path / "link.json", overwrite, "--out")
        with pytest.raises(cli.UsageError, match="is a symbolic link"):
            cli.OutputFolder(tmp_path / "dirlink", MC, overwrite=overwrite)
    os.symlink(tmp_path / "dir", tmp_path / "out.partial")  # an OUT.partial that is a link
    with pytest.raises(cli.UsageError, match="is a symbolic link"):
        cli.OutputFolder(tmp_path / "out", MC, overwrite=True)
    assert os.listdir(tmp_path / "dir") == [] and json.loads(target.read_text()) == {"program": PAPER}


WRITERS = {  # every benchmark that writes a file, and how its file is named
    "identify_plant": ["--out", "{f}"],
    "model_report": ["--out", "{f}"],
    "tuning": ["--fig", "{f}", "--time", "1", "--sizes", "8"],
    "deflection": ["--json", "{f}", "--n", "1"],
    "throughput": ["--json", "{f}"],
    "compile_time": ["--json", "{f}"],
    "mujoco_gap": ["--json", "{f}"],
    "mujoco_loop": ["--json", "{f}"],
    "mujoco_equivalence": ["--json", "{f}"],
    "lm_stall": ["--json", "{f}"],
}


@pytest.mark.parametrize("bench", list(WRITERS))
@pytest.mark.parametrize("case", ["exists", "link"])
def test_every_benchmark_follows_the_output_policy(tmp_path, monkeypatch, capsys, bench, case):
    """Issue 31: benchmarks.identify_plant --out FILE replaced an existing file and a link. Every
    benchmark that writes refuses an existing file without --overwrite (a JSON file also with
    it, unless the benchmark wrote it) and a link always: one line, exit 2, before any work."""
    import importlib

    monkeypatch.chdir(tmp_path)
    f = tmp_path / "users.file"
    f.write_text('{"mine": true}')
    if case == "link":
        os.symlink(f, tmp_path / "link")
        f = tmp_path / "link"
    argv = [a.format(f=f) for a in WRITERS[bench]] + (["--overwrite"] if case == "link" else [])
    rc = importlib.import_module(f"benchmarks.{bench}").main(argv)
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1, (rc, err)
    assert ("symbolic link" if case == "link" else "exists") in err[0], err
    assert (tmp_path / "users.file").read_text() == '{"mine": true}' and os.path.islink(f) == (case == "link")


@pytest.mark.slow
def test_identify_plant_makes_its_folder_and_replaces_only_its_own_file(tmp_path, capsys, monkeypatch):
    """Issue 31: the README workflow's first command failed in a fresh clone (no out/) with a
    traceback naming a temporary file. The folder is made; a read-only one is one line; --overwrite
    replaces only a file it wrote."""
    from benchmarks.identify_plant import main

    f = tmp_path / "out" / "deeper" / "plant.json"
    assert main(["--seed", "7", "--out", str(f)]) == 0
    first = f.read_text()
    assert dj.load_scenario(str(f)).delay_steps is not None and json.loads(first)["provenance"]["config"]["seed"] == 7
    assert main(["--seed", "8", "--out", str(f)]) == 2 and "--overwrite" in capsys.readouterr().err
    assert main(["--seed", "8", "--out", str(f), "--overwrite"]) == 0 and f.read_text() != first
    (tmp_path / "a_file").write_text("x")
    ro = tmp_path / "ro"
    ro.mkdir()
    access = os.access
    monkeypatch.setattr(os, "access", lambda p, m: access(p, m) and not str(p).startswith(str(ro)))  # read-only (root)
    for out, msg in (
        (ro / "p.json", "not writable"),
        (ro / "new" / "p.json", "not writable"),
        (tmp_path / "a_file" / "p.json", "not a folder"),
    ):
        assert main(["--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and msg in err[0] and "Traceback" not in err[0], err
    assert os.listdir(ro) == []


# ---------------------------------------------------------------------- strict JSON


def test_strict_json_has_no_nan_or_infinity(tmp_path):
    write_json(
        tmp_path / "r.json", {"a": float("nan"), "b": [float("inf"), -np.inf], "c": np.float32(1.5), "d": np.arange(2)}
    )
    assert _strict_load(tmp_path / "r.json") == {"a": None, "b": ["inf", "-inf"], "c": 1.5, "d": [0, 1]}
    assert strict((1.0, {"x": float("-inf")})) == [1.0, {"x": "-inf"}]


def test_config_with_infinite_range_round_trips():
    from dcaljax.cli.montecarlo import Config

    cfg = Config(
        n=2,
        controllers=("dcal",),
        gains={"dcal": dict(dj.paper_gains("dcal"))},
        gains_files=(),
        seed=0,
        chunk=2,
        n_steps=None,
        saturate=False,
        ranges={"joint_stiffness": (float("inf"), float("inf"))},
        plots=False,
        devices=1,
        hw=True,
    )
    doc = json.loads(json.dumps(cli.config_to_json(cfg), allow_nan=False))
    assert doc["ranges"]["joint_stiffness"] == ["inf", "inf"]
    back = cli.config_from_json(Config, doc, "config.json")
    assert back.ranges["joint_stiffness"] == (float("inf"), float("inf")) and back.n == cfg.n


# -------------------------------------------------------------------- a NaN on resume


def test_chunk_with_a_nan_metric_counts_as_diverged(tmp_path):
    from dcaljax.cli import montecarlo_files as files
    from dcaljax.cli.montecarlo import Config
    from dcaljax.studies.montecarlo import summarize

    cfg = Config(
        n=3,
        controllers=("dcal",),
        gains={},
        gains_files=(),
        seed=0,
        chunk=3,
        n_steps=None,
        saturate=False,
        ranges={},
        plots=False,
        devices=1,
    )
    m = {
        "rmse_cartesian": np.array([1.0, np.nan, 3.0]),
        "rmse_cartesian_measured": np.array([0.9, np.nan, 2.9]),
        "rmse_joint": np.array([0.1, 0.2, 0.3]),
        "peak_torque": np.ones((3, 4)),
        "saturation_fraction": np.zeros(3),
        "landing_error": np.ones((3, 8)),
        "diverged": np.zeros(3, bool),
    }
    (tmp_path / files.STATE).mkdir()
    np.savez(tmp_path / files.chunk_file("dcal", 0), **m)
    done = files.load_done(str(tmp_path), cfg)
    s = summarize(done["dcal"][0])
    assert s["n_diverged"] == 1 and s["diverged_runs"] == [1]
    assert s["rmse_cartesian_mm"]["mean"] == pytest.approx(2.0)  # (1 + 3) / 2, not over n - 1 with a NaN


# ------------------------------------------------------------------------ provenance


def test_provenance_and_benchmark_results(tmp_path):
    from benchmarks import output
    from benchmarks.timing import machine

    p = cli.provenance({"x": 1})
    for k in ("dcaljax", "jax", "jaxlib", "numpy", "python", "commit", "devices", "platform", "config"):
        assert k in p
    assert p["config"] == {"x": 1} and p["dcaljax"] == dj.__version__
    assert p["commit"] is None or len(p["commit"].split("-")[0]) == 40  # this checkout's commit, when one
    assert cli.git_commit(str(tmp_path)) is None  # a folder that is not a checkout's top: no commit
    m = machine()
    assert m["dcaljax"] == dj.__version__ and m["jaxlib"]
    output.write_json(str(tmp_path / "b.json"), {"machine": m}, "python -m benchmarks.x")
    assert cli.written_by(tmp_path / "b.json") == "python -m benchmarks.x"


# -------------------------------------------------------------------------- friction


def test_scheduled_gains_file(tmp_path, capsys):
    from dcaljax.cli import paper as cli_paper
    from dcaljax.cli.montecarlo import main

    g = {k: [v, v] for k, v in dj.paper_gains("dcal").items()}
    f = tmp_path / "g.json"
    dj.save_gains(f, "dcal", g, schedule="carry")
    assert main(["--gains", str(f), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "scheduled" in err and "dcaljax.cli.paper --gains" in err and len(err.strip().splitlines()) == 1
    cfg, gains = cli_paper.config_from_args(cli_paper._parser().parse_args(["--gains", str(f)]))
    assert cfg.schedules == {"dcal": "carry"} and np.shape(gains["dcal"]["K"]) == (2,)
