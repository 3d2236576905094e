"""benchmarks.heldout_failures: the failed held-out draws counted by delay, against a hand count."""

import json

import numpy as np

from benchmarks import heldout_failures as hf
from dcaljax.tuning import families as plant


def test_failures_by_delay_match_a_hand_count(tmp_path, capsys):
    hf_n = 40
    scs, _ = plant.validation_draws(0, hf_n)
    d = np.asarray(scs.delay_steps)
    div = d == 2  # planted: every delay-2 draw diverges, one delay-1 draw exceeds the limit
    peak = np.where(div, np.nan, 10.0)
    over = int(np.flatnonzero(d == 1)[0])
    peak[over] = 40.0
    runs = {"diverged": div.astype(float).tolist(), "peak_motor": [None if np.isnan(p) else p for p in peak]}
    path = tmp_path / "results.json"
    path.write_text(json.dumps({"tau_max": 28.9, "validation": {"n": hf_n, "seed": 0, "runs": {"tuned": runs}}}))
    assert hf.main(["--results", str(path)]) == 0
    out = capsys.readouterr().out
    assert f"{int(div.sum()) + 1}/{hf_n} failed ({int(div.sum())} diverged)" in out
    for k in (0, 1, 2):
        n_k, bad_k = int((d == k).sum()), int(div[d == k].sum()) + (k == 1)
        assert f"delay {k}: {bad_k}/{n_k} failed" in out
    assert hf.main(["--results", str(path), "--set", "start"]) == 2  # no such set: one line
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no held-out validation" in err[0]
