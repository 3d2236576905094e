"""simulate_batch: per-run results independent of the batch and of the device count; bad input."""

import json
import os
import subprocess
import sys

import jax
import numpy as np
import pytest

import dcaljax as dj
from dcaljax.studies.montecarlo import sample_scenarios

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
N = 400
PROBE = """
import json, sys
import dcaljax as dj
dj.use_cpu_devices(int(sys.argv[1]))
import jax, numpy as np
from dcaljax.studies.montecarlo import sample_scenarios
r, g = dj.T3KR(), dj.paper_gains("rdcal_ag")
sc = sample_scenarios(jax.random.key(1), 7)  # 7 runs: padded on 2 and 4 devices
s = dj.simulate_batch(r, "rdcal_ag", g, sc, jax.random.key(2), n_steps=400)
k = dj.simulate_batch(r, "dcal", dj.paper_gains("dcal"), dj.scenario("S2"), jax.random.split(jax.random.key(3), 5),
                      n_steps=400)
print(json.dumps(dict(devices=len(jax.devices()), shards=len(s.summary.se_cart.sharding.device_set),
                      rc=np.asarray(dj.rmse_cartesian(s)).tolist(), pk=np.asarray(dj.peak_torque(s)).tolist(),
                      keys=np.asarray(dj.rmse_cartesian(k)).tolist())))
"""


def _probe(n):
    r = subprocess.run([sys.executable, "-c", PROBE, str(n)], cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


@pytest.mark.slow
def test_batch_equals_single_runs():
    r, g = dj.T3KR(), dj.paper_gains("rdcal_ag")
    sc = sample_scenarios(jax.random.key(1), 3)
    key = jax.random.key(2)
    s = dj.simulate_batch(r, "rdcal_ag", g, sc, key, n_steps=N)
    assert s.summary.se_cart.shape == (3,)
    for i in range(3):
        one = jax.tree_util.tree_map(lambda a: a[i], sc)
        out = dj.simulate(
            r, "rdcal_ag", g, one, jax.random.fold_in(key, i), dj.pick_and_throw(one.a_max, r, n_steps=N), record=False
        )
        np.testing.assert_allclose(dj.rmse_cartesian(s)[i], dj.rmse_cartesian(out), rtol=1e-9)
        np.testing.assert_allclose(dj.peak_torque(s)[i], dj.peak_torque(out), rtol=1e-9)
    # one shared scenario, B keys; legacy uint32 keys give the same runs
    keys = jax.random.split(jax.random.key(5), 2)
    a = dj.simulate_batch(r, "rdcal_ag", g, dj.scenario("S1"), keys, n_steps=N)
    b = dj.simulate_batch(r, "rdcal_ag", g, dj.scenario("S1"), jax.random.key_data(keys), n_steps=N)
    np.testing.assert_array_equal(a.summary.se_cart, b.summary.se_cart)
    assert a.summary.se_cart[0] != a.summary.se_cart[1]  # the keys reach the noise


@pytest.mark.slow
def test_same_numbers_on_1_2_and_4_devices():
    """The batch sharded over 2 and 4 host devices (7 runs: padded) gives one device's numbers:
    DCAL to 1e-12; RDCAL-AG at Table 2's gains to 1e-10, because a run's lane in the vectorised
    batch changes the last bit of a transcendental and its adaptation loop amplifies a 1e-15
    change to ~1e-12 in 400 steps (benchmarks/RESULTS.md, round-off; measured 1.4e-12 here)."""
    ref = _probe(1)
    for n in (2, 4):
        got = _probe(n)
        assert got["devices"] == got["shards"] == n
        np.testing.assert_allclose(got["keys"], ref["keys"], rtol=1e-12, atol=0, err_msg=f"{n} devices dcal")
        for f in ("rc", "pk"):
            np.testing.assert_allclose(got[f], ref[f], rtol=1e-10, atol=0, err_msg=f"{n} devices rdcal_ag {f}")


def test_bad_input():
    r, g = dj.T3KR(), dj.paper_gains("dcal")
    sc = sample_scenarios(jax.random.key(1), 3)
    with pytest.raises(ValueError, match="3 scenarios but 2 keys"):
        dj.simulate_batch(r, "dcal", g, sc, jax.random.split(jax.random.key(0), 2), n_steps=N)
    with pytest.raises(ValueError, match="batched Scenario"):
        dj.simulate_batch(r, "dcal", g, dj.scenario("S1"), jax.random.key(0), n_steps=N)
    with pytest.raises(ValueError, match="n_steps"):
        dj.simulate_batch(r, "dcal", g, sc, jax.random.key(0), n_steps=0)
    with pytest.raises(ValueError, match="keys must be"):
        dj.simulate_batch(r, "dcal", g, sc, np.zeros((3, 3)), n_steps=N)
    with pytest.raises(ValueError, match="unknown controller"):
        dj.simulate_batch(r, "pid", g, sc, jax.random.key(0), n_steps=N)
    with pytest.raises(ValueError, match="noise_std"):
        dj.simulate_batch(
            r, "dcal", g, sc._replace(noise_std=sc.noise_std.at[1].set(np.nan)), jax.random.key(0), n_steps=N
        )
