"""Host devices: use_cpu_devices before JAX starts, and the tuner's loss sharded over 2 devices."""

import json
import os
import subprocess
import sys

import pytest

import dcaljax as dj

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PROBE = """
import json, sys
import dcaljax as dj
n = dj.use_cpu_devices(int(sys.argv[1]))
import jax, numpy as np
from dcaljax.tuning import Objective, make_space, to_params
space = make_space("rdcal_ag")
obj = Objective(space, ("S1", "S2"), n_steps=300, tau_margin=0.7, w_tv=0.1)
u = to_params(space, space.base_gains())
loss, g, H, t = obj.gauss_newton(u)
print(json.dumps(dict(n=n, devices=len(jax.devices()), shards=len(obj.data[1].a_max.sharding.device_set),
                      loss=float(loss), batch=np.asarray(obj.batch_loss(np.stack([u, u + 0.1]))).tolist(),
                      g=np.asarray(g).tolist())))
"""


def _probes(*ns):
    """PROBE for each device count in ns, each in its own process (all started at once)."""
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", PROBE, str(n)], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for n in ns
    ]
    out = []
    try:
        for p in procs:
            stdout, stderr = p.communicate(timeout=300)
            assert p.returncode == 0, stderr
            out.append(json.loads(stdout.strip().splitlines()[-1]))
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.communicate()
    return out


@pytest.mark.slow
def test_sharded_loss_and_model_equal_one_device():
    """The scenarios sharded over 2 host devices give the loss, the batch and the LM model's
    gradient of one device (to 1e-10 relative: the partitioned program may sum in another order;
    a scenario dropped or duplicated by the sharding would change the loss at the 1e-1 level)."""
    one, two = _probes(1, 2)
    assert one["devices"] == 1 and two["devices"] == two["n"] == 2 and two["shards"] == 2
    assert two["loss"] == pytest.approx(one["loss"], rel=1e-10)
    assert two["batch"] == pytest.approx(one["batch"], rel=1e-10)
    assert two["g"] == pytest.approx(one["g"], rel=1e-8, abs=1e-10 * max(map(abs, one["g"])))


def test_use_cpu_devices_refuses_bad_counts_and_late_changes():
    for bad in (0, -1, 1.5, True, "2"):
        with pytest.raises(ValueError):
            dj.use_cpu_devices(bad)
    import jax

    jax.numpy.zeros(1).block_until_ready()  # the backend has started in this process
    have = len(jax.devices("cpu"))
    assert dj.use_cpu_devices(have) == have
    with pytest.raises(RuntimeError, match="already started"):
        dj.use_cpu_devices(have + 1)


# every program with --devices, and what else it needs to get that far
DEVICES_PROGRAMS = {
    "dcaljax.cli.montecarlo": ["--n", "2", "--out", "{o}"],
    "dcaljax.cli.paper": ["--out", "{o}"],
    "tune.optimize": ["--out", "{o}"],
    "benchmarks.throughput": [],
    "benchmarks.tangent_cost": [],
    "benchmarks.tuning": ["--fig", "{o}.png"],
    "benchmarks.sharding": [],
}


@pytest.mark.parametrize("module", list(DEVICES_PROGRAMS))
def test_a_device_count_the_machine_cannot_honour_is_refused(tmp_path, capsys, module):
    """Issue 31: --devices 100000 was accepted (a Monte Carlo ran over 10 minutes, grew to 8 GB and
    ignored SIGINT and SIGTERM). Every program with --devices refuses it in one line naming the
    limit, before any work."""
    import importlib

    from dcaljax.checks import max_cpu_devices

    argv = [a.format(o=tmp_path / "o") for a in DEVICES_PROGRAMS[module]] + ["--devices", "100000"]
    assert importlib.import_module(module).main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "100000" in err[0] and f"at most {max_cpu_devices()}" in err[0], err
    assert os.listdir(tmp_path) == []
    with pytest.raises(ValueError, match=f"at most {max_cpu_devices()}"):
        dj.use_cpu_devices(max_cpu_devices() + 1)
