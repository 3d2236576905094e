"""The command-line layer (dcaljax.cli) and the programs on it: bad input is one line and exit 2
before any work, an output folder is never destroyed, Ctrl-C leaves a usable folder and exit
130, a resumed Monte Carlo study equals an uninterrupted one; the library refuses bad values
with a ValueError naming the field.
"""

import json
import math
import os
import shutil
import signal
import stat
import subprocess
import sys

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax import cli
from dcaljax.studies import montecarlo as mc
from dcaljax.files.gains_file import load_gains, write_json

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
MC = ["-m", "dcaljax.cli.montecarlo"]
PAPER = ["-m", "dcaljax.cli.paper"]
SMALL = ["--controllers", "rdcal_ag", "--n-steps", "600", "--no-plots"]


def _run(args, cwd=ROOT, timeout=900):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=cwd, timeout=timeout)


def _one_line_error(p, code=2):
    assert p.returncode == code, (p.returncode, p.stderr[-2000:])
    assert "Traceback" not in p.stderr, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1, p.stderr
    return p.stderr


def _errors(prog, cases, capsys):
    """Each (argv, message) case: exit 2 with one line naming `message`; the first case through
    the program itself, the others through its main() in this process (a start pays JAX's import)."""
    import importlib

    main = importlib.import_module(f"dcaljax.cli.{prog[1].split('.')[-1]}").main
    for i, (args, msg) in enumerate(cases):
        if i == 0:
            err = _one_line_error(_run(prog + args))
        else:
            capsys.readouterr()
            rc, err = main(args), capsys.readouterr().err
            assert rc == 2 and "Traceback" not in err and len(err.strip().splitlines()) == 1, (args, rc, err)
        assert msg in err, (args, err)


def _interrupt_after_progress(args, tag, timeout=600):
    """Start the program, send SIGINT once it printed a progress line starting with `tag`,
    and return (exit code, its whole stderr)."""
    p = subprocess.Popen([sys.executable, *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=ROOT)
    err = []
    try:
        for line in p.stderr:
            err.append(line)
            if line.startswith(tag):
                p.send_signal(signal.SIGINT)
                break
        rest = p.communicate(timeout=timeout)[1]
    finally:
        if p.poll() is None:
            p.kill()
    return p.returncode, "".join(err) + rest


def _precious(tmp_path):
    d = tmp_path / "precious"
    (d / "sub").mkdir(parents=True)
    (d / "thesis.txt").write_text("x")
    return d


# ------------------------------------------------------------------- the output folder


def test_overwrite_refuses_a_folder_it_did_not_write(tmp_path):
    d = _precious(tmp_path)
    for overwrite in (False, True):
        with pytest.raises(cli.UsageError, match="not empty" if not overwrite else "not written by"):
            cli.OutputFolder(d, "prog", overwrite=overwrite)
    assert (d / "thesis.txt").read_text() == "x" and (d / "sub").is_dir()


def test_overwrite_never_takes_the_current_folder_or_a_parent(tmp_path, monkeypatch):
    (tmp_path / "a" / "b").mkdir(parents=True)
    monkeypatch.chdir(tmp_path / "a" / "b")
    for path in (".", "..", str(tmp_path), ""):
        with pytest.raises(cli.UsageError):
            cli.OutputFolder(path, "prog", overwrite=True)


def test_overwrite_replaces_only_its_own_files(tmp_path):
    d = tmp_path / "run"
    out = cli.OutputFolder(d, "prog")
    out.begin()
    out.write_json("r.json", {"a": 1})
    with out.open("sub/t.csv") as f:
        f.write("x\n")
    out.commit()
    assert sorted(os.listdir(d)) == sorted([cli.MANIFEST, "r.json", "sub"])
    again = cli.OutputFolder(d, "prog", overwrite=True)  # its own folder: replaced at commit
    again.begin()
    again.write_json("r.json", {"a": 2})
    again.commit()
    assert json.loads((d / "r.json").read_text()) == {"a": 2} and not (d / "sub").exists()
    (d / "notes.txt").write_text("mine")  # a file the program did not write: never replaced
    with pytest.raises(cli.UsageError, match="notes.txt"):
        cli.OutputFolder(d, "prog", overwrite=True)
    with pytest.raises(cli.UsageError, match="not written by"):
        cli.OutputFolder(d, "other prog", overwrite=True)
    assert (d / "notes.txt").read_text() == "mine"


def test_existing_empty_folder_is_accepted_and_partial_is_protected(tmp_path):
    d = tmp_path / "empty"
    d.mkdir()
    out = cli.OutputFolder(d, "prog")
    out.begin()
    with pytest.raises(cli.UsageError, match="interrupted run left"):
        cli.OutputFolder(d, "prog")  # a second run while OUT.partial exists
    out.write_json("r.json", [1])
    out.commit()
    assert (d / "r.json").exists() and not os.path.exists(str(d) + ".partial")


def test_output_file_checked_up_front(tmp_path):
    with pytest.raises(cli.UsageError, match="does not exist"):
        cli.check_output_file(str(tmp_path / "no" / "such" / "t.json"))
    with pytest.raises(cli.UsageError, match="is a folder"):
        cli.check_output_file(str(tmp_path))
    (tmp_path / "t.json").write_text("{}")
    with pytest.raises(cli.UsageError, match="--overwrite"):
        cli.check_output_file(str(tmp_path / "t.json"))
    assert cli.check_output_file(str(tmp_path / "t.json"), overwrite=True) == str(tmp_path / "t.json")


def test_written_files_are_readable_by_others(tmp_path):
    old = os.umask(0o022)
    try:
        write_json(tmp_path / "r.json", {"a": 1})
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(tmp_path / "r.json").st_mode) == 0o644  # mkstemp alone gives 0600


def test_config_round_trip_and_damaged_files(tmp_path):
    from dcaljax.cli.montecarlo import Config

    cfg = Config(
        n=3,
        controllers=("dcal",),
        gains={"dcal": dj.paper_gains("dcal")},
        gains_files=(),
        seed=0,
        chunk=2,
        n_steps=None,
        saturate=False,
        ranges={k: tuple(v) for k, v in mc.RANGES.items()},
        plots=True,
        devices=1,
    )
    assert cli.config_from_json(Config, cli.config_to_json(cfg), "c") == cfg
    doc = cli.config_to_json(cfg)
    with pytest.raises(cli.UsageError, match="field n "):
        cli.config_from_json(Config, {**doc, "n": "3"}, "c")
    with pytest.raises(cli.UsageError, match="missing seed"):
        cli.config_from_json(Config, {k: v for k, v in doc.items() if k != "seed"}, "c")
    with pytest.raises(cli.UsageError, match="c: controllers"):
        cli.config_from_json(Config, {**doc, "controllers": ["dcal", "dcal"]}, "c")
    bad = tmp_path / "config.json"
    bad.write_text('{"n": 3,')
    with pytest.raises(cli.UsageError, match=r"config.json is not valid JSON.*delete it"):
        cli.read_json(bad, "delete it")


def test_parser_takes_no_abbreviation():
    p = cli.Parser(prog="p")
    p.add_argument("--seeds", type=int)
    with pytest.raises(cli.UsageError, match="--seed"):
        p.parse_args(["--seed", "3"])
    with pytest.raises(cli.UsageError, match="empty"):
        cli.names(",", ("a", "b"), "--x")
    with pytest.raises(cli.UsageError, match="repeats"):
        cli.names("a,a", ("a", "b"), "--x")


def test_stop_turns_signals_into_a_request():
    for sig in (signal.SIGINT, signal.SIGTERM):
        before = signal.getsignal(sig)
        with cli.Stop("p") as stop:
            stop.check("not yet")  # nothing requested: no exception
            os.kill(os.getpid(), sig)
            assert stop.requested
            with pytest.raises(cli.Interrupted, match="resume here"):
                stop.check("resume here")
        assert signal.getsignal(sig) is before  # the handlers are restored


def test_run_main_exit_codes(capsys):
    def fail(e):
        def fn(argv):
            raise e

        return fn

    cases = [
        (cli.UsageError("bad\nvalue"), 2),
        (ValueError("x"), 2),
        (cli.Interrupted("go on"), 130),
        (OSError(28, "No space left on device", "f.csv"), 1),
    ]
    for e, code in cases:
        assert cli.run_main("p", fail(e), []) == code  # argv given: an in-process caller
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1 and err.startswith("p: "), err


# ------------------------------------------------------------------ gains, robot, task


def test_load_gains_too_large_an_integer(tmp_path):
    f = tmp_path / "g.json"
    g = {**dj.paper_gains("dcal"), "K": 10**400}
    f.write_text(json.dumps({"controller": "dcal", "gains": g}))
    with pytest.raises(ValueError, match="g.json.*gain K"):
        load_gains(f)


def test_save_to_a_missing_folder_names_the_users_file(tmp_path):
    """Issue 31: the error named the atomic write's temporary file; it names the file given, as
    an OSError (FileNotFoundError) and as bad input (ValueError)."""
    from dcaljax.files.gains_file import save_gains

    target = tmp_path / "no" / "such" / "g.json"
    for kind in (FileNotFoundError, ValueError):
        with pytest.raises(kind) as e:
            save_gains(target, "dcal", dj.paper_gains("dcal"))
        assert str(target) in str(e.value) and "does not exist" in str(e.value) and ".dcaljax-tmp" not in str(e.value)
    assert e.value.filename == str(target) and not (tmp_path / "no").exists()


def test_gains_file_per_joint_round_trip(tmp_path):
    from dcaljax.files.gains_file import save_gains

    g = {**dj.paper_gains("dcal"), "K": np.array([100.0, 200.0, 300.0, 400.0])}
    save_gains(tmp_path / "g.json", "dcal", g)
    name, back = load_gains(tmp_path / "g.json")
    assert name == "dcal" and back["K"].tolist() == [100.0, 200.0, 300.0, 400.0] and back["lam"] == g["lam"]
    (tmp_path / "h.json").write_text(
        json.dumps({"controller": "dcal", "gains": {**dj.paper_gains("dcal"), "K": [1, 2]}})
    )
    with pytest.raises(ValueError, match="list of 4"):
        load_gains(tmp_path / "h.json")


@pytest.mark.parametrize(
    "v, msg",
    [
        (True, "real number"),
        ("1", "real number"),
        (np.ones(3), r"shape \(4,\)"),
        (np.ones((4, 4)), r"shape \(4,\)"),
        ([True] * 4, "real number"),
        (np.nan, "not finite"),
        (-1.0, "non-negative"),
    ],
)
def test_validate_gains_refuses(v, msg):
    with pytest.raises(ValueError, match="gain K of dcal.*" + msg):
        dj.validate_gains("dcal", {**dj.paper_gains("dcal"), "K": v})


def test_validate_gains_accepts_scalars_and_per_joint_arrays():
    for v in (200, 200.0, np.float32(200), np.full(4, 200.0), [1.0, 2.0, 3.0, 4.0]):
        dj.validate_gains("dcal", {**dj.paper_gains("dcal"), "K": v})
    jax.vmap(lambda k: dj.validate_gains("dcal", {**dj.paper_gains("dcal"), "K": k})["K"])(np.ones(3))


@pytest.mark.parametrize(
    "kw, field",
    [
        (dict(L="0.4"), "L"),
        (dict(alpha0=math.nan), "alpha0"),
        (dict(m_r=True), "m_r"),
        (dict(alpha0=math.inf), "alpha0"),
        (dict(r=-0.1), "r"),
    ],
)
def test_robot_refuses(kw, field):
    with pytest.raises(ValueError, match=f"T3KR.{field} "):
        dj.T3KR(**kw)


@pytest.mark.slow
def test_task_horizon_zero_is_an_error():
    with pytest.raises(ValueError, match="n_steps"):
        dj.pick_and_throw(4.2 * 9.81, n_steps=0)
    assert dj.pick_and_throw(4.2 * 9.81, n_steps=5).t.shape == (5,)


# -------------------------------------------------------------- library validation


@pytest.mark.parametrize(
    "field, value, msg",
    [
        ("payloads", -5.0, "payloads"),
        ("noise_std", -1e-5, "noise_std"),
        ("m_hat0", -5.0, "m_hat0"),
        ("a_max", np.nan, "a_max"),
        ("a_max", 3.0 * 9.81, "a_max"),
    ],
)
def test_monte_carlo_refuses_bad_scenarios(field, value, msg):
    sc = mc.sample_scenarios(jax.random.key(0), 4)
    bad = sc._replace(**{field: getattr(sc, field).at[2].set(value)})
    with pytest.raises(ValueError, match=f"run 2: .*{msg}"):
        mc.monte_carlo("dcal", None, bad, jax.random.key(1), n_steps=10)


@pytest.mark.parametrize("kw", [dict(vel_tau=-0.01), dict(m_hat0=-5.0), dict(vel_tau=math.nan)])
def test_sample_scenarios_refuses_bad_fixed_values(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        mc.sample_scenarios(jax.random.key(0), 4, **kw)


# ------------------------------------------------------------------- the programs


@pytest.mark.slow
def test_montecarlo_bad_input_before_any_work(tmp_path, capsys):
    big = tmp_path / "big.json"
    big.write_text(json.dumps({"controller": "dcal", "gains": {**dj.paper_gains("dcal"), "K": 10**400}}))
    taken = tmp_path / "taken"
    (taken / "samples.csv").mkdir(parents=True)  # samples.csv could not be written
    precious = _precious(tmp_path)
    cases = [
        (["--controllers", "dcal,dcal"], "repeats"),
        (["--controllers", "dcal", "--gains", str(big)], "big.json"),
        (["--out", str(taken)], "not empty"),
        (["--out", ""], "empty"),
        (["--out", str(precious), "--overwrite"], "not written by"),
        (["--out", "."], "current folder"),
        (["--resume", str(tmp_path / "none")], "no unfinished run"),
        (["--n", "0"], "positive"),
        (["--resume", str(precious), "--n", "3"], "do not pass --n"),
        (["--devices", "0"], "--devices"),
    ]
    _errors(
        MC,
        [
            (["--out", str(tmp_path / "o")] + args if "--out" not in args and "--resume" not in args else args, msg)
            for args, msg in cases
        ],
        capsys,
    )
    assert not (tmp_path / "o").exists() and not (tmp_path / "o.partial").exists()
    assert (precious / "thesis.txt").read_text() == "x" and (precious / "sub").is_dir()


@pytest.mark.slow
def test_montecarlo_interrupt_then_resume_equals_one_run(tmp_path):
    args = MC + SMALL + ["--n", "60", "--chunk", "1", "--seed", "5"]
    out = tmp_path / "mc"
    code, err = _interrupt_after_progress(args + ["--out", str(out)], "[rdcal_ag] ")  # chunks of one run per device
    assert code == 130 and "Traceback" not in err, err
    hint = err.strip().splitlines()[-1]
    assert f"--resume {out}" in hint and "chunks kept" in hint, err
    part = tmp_path / "mc.partial"
    kept = [f for f in os.listdir(part / "resume") if f.endswith(".npz")]
    assert 1 <= len(kept) < 60 and not out.exists()
    for damage, msg in (("resume/config.json", "config.json is not valid JSON"), (f"resume/{kept[0]}", kept[0])):
        broken = tmp_path / "broken.partial"  # a damaged copy is named, with what to do
        shutil.copytree(part, broken)
        (broken / damage).write_bytes((broken / damage).read_bytes()[:40])
        err = _one_line_error(_run(MC + ["--resume", str(tmp_path / "broken")]))
        assert msg in err and "delete" in err, err
        shutil.rmtree(broken)
    p = _run(MC + ["--resume", str(out)])
    assert p.returncode == 0, p.stderr[-2000:]
    assert "resuming" in p.stderr and not part.exists()
    ref = tmp_path / "ref"
    ref.mkdir()  # an existing empty --out is accepted
    p = _run(args + ["--out", str(ref)])
    assert p.returncode == 0, p.stderr[-2000:]
    assert (out / "samples.csv").read_bytes() == (ref / "samples.csv").read_bytes()
    a, b = (json.loads((d / "results.json").read_text()) for d in (out, ref))
    assert a["summary"] == b["summary"] and a["config"] == b["config"]
    assert a["rank_correlation_rmse_tc"] == b["rank_correlation_rmse_tc"]
    assert sorted(os.listdir(out)) == sorted(os.listdir(ref)) == sorted([cli.MANIFEST, "results.json", "samples.csv"])
    assert stat.S_IMODE(os.stat(out / "results.json").st_mode) & 0o044 == 0o044  # readable by others
    assert _run(MC + ["--resume", str(out)]).stdout.strip().endswith("nothing to do")


@pytest.mark.slow
def test_montecarlo_resume_keeps_its_device_count(tmp_path):
    """A study's chunks are sized for its device count: --resume on another count is refused
    (one line, nothing run), and without --devices it asks for the study's own count."""
    from dcaljax.cli.montecarlo import PROG, STATE, Config

    cfg = Config(
        n=6,
        controllers=("dcal",),
        gains={"dcal": dj.paper_gains("dcal")},
        gains_files=(),
        seed=0,
        chunk=3,
        n_steps=300,
        saturate=False,
        ranges={k: tuple(v) for k, v in mc.RANGES.items()},
        plots=False,
        devices=3,
    )
    part = tmp_path / "mc.partial"
    (part / STATE).mkdir(parents=True)
    write_json(part / STATE / "config.json", cli.config_to_json(cfg))
    write_json(part / cli.MANIFEST, {"program": PROG, "files": [f"{STATE}/config.json"]})
    err = _one_line_error(_run(MC + ["--resume", str(tmp_path / "mc"), "--devices", "2"]))
    assert "ran on 3 device(s), this run has 2" in err, err
    p = _run(MC + ["--resume", str(tmp_path / "mc")])
    assert p.returncode == 0, p.stderr[-2000:]
    assert json.loads((tmp_path / "mc" / "results.json").read_text())["config"]["devices"] == 3


@pytest.mark.slow
def test_paper_bad_input_before_any_work(tmp_path, capsys):
    dcal = tmp_path / "dcal.json"
    dcal.write_text(json.dumps({"controller": "dcal", "gains": dj.paper_gains("dcal")}))
    cases = [
        (["--json", str(tmp_path / "no" / "such" / "t3.json")], "does not exist"),
        (["--json", str(tmp_path)], "is a folder"),
        (["--seed", "3"], "--seed"),
        (["--controllers", "arise", "--gains", str(dcal)], "not in --controllers"),
        (["--controllers", "dcal", "--gains", str(dcal), "--gains", str(dcal)], "two gains files"),
        (["--out", ""], "empty"),
        (["--devices", "0"], "--devices"),
    ]
    _errors(
        PAPER,
        [((["--out", str(tmp_path / "o")] if "--out" not in args else []) + args, msg) for args, msg in cases],
        capsys,
    )
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_paper_interrupt_leaves_usable_partial(tmp_path):
    out = tmp_path / "paper"
    code, err = _interrupt_after_progress(
        PAPER
        + [
            "--scenarios",
            "S1",
            "--controllers",
            "dcal,arise,rdcal_ag",
            "--seeds",
            "1",
            "--no-figures",
            "--out",
            str(out),
        ],
        "[paper] 1/",
    )
    assert code == 130 and "Traceback" not in err, err
    assert "--overwrite" in err.strip().splitlines()[-1]
    doc = json.loads((tmp_path / "paper.partial" / "table3.json").read_text())
    assert doc["interrupted"] and 1 <= len(doc["results"]) < 3 and doc["results"]["dcal"]["S1"]["rmse_tc_mm"]
    assert doc["program"] == "python -m dcaljax.cli.paper" and doc["provenance"]["dcaljax"] == dj.__version__
    assert doc["provenance"]["jax"] and doc["provenance"]["config"]["seeds"] == 1
    assert not out.exists()
    assert "interrupted run left" in _one_line_error(_run(PAPER + ["--out", str(out)]))


def test_compile_cache_folder_from_the_environment(monkeypatch, tmp_path):
    """The programs' persistent compilation cache: a caller's JAX_COMPILATION_CACHE_DIR wins,
    DCALJAX_CACHE_DIR picks the folder or turns it off, else XDG_CACHE_HOME/dcaljax/jax."""
    import jax
    from dcaljax import cli

    before = jax.config.jax_compilation_cache_dir
    try:
        monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "caller"))
        assert cli.compile_cache() == str(tmp_path / "caller")
        monkeypatch.delenv("JAX_COMPILATION_CACHE_DIR")
        monkeypatch.setenv("DCALJAX_CACHE_DIR", "off")
        assert cli.compile_cache() is None
        monkeypatch.setenv("DCALJAX_CACHE_DIR", str(tmp_path / "mine"))
        assert cli.compile_cache() == str(tmp_path / "mine") == jax.config.jax_compilation_cache_dir
        monkeypatch.delenv("DCALJAX_CACHE_DIR")
        monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
        assert cli.compile_cache() == os.path.join(str(tmp_path / "xdg"), "dcaljax", "jax")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
