"""Sweep plumbing, and batched / sharded sweeps equal to sequential runs (float64)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxsinter import sweep
from jaxsinter.errors import InputError

# a short window (1100 -> 1101 degC) on the ~260-particle CI layer; cg_tol tight so that
# the comparison measures the batching, not the CG stopping test (see report)
EQ_CFG = {"schedule": {"T_start_C": 1100.0, "T_end_C": 1101.0}, "model": {"bt_ratio_at_1150C": 0.3},
          "numerics": {"chunk_steps": 20, "cg_tol": 1e-13}, "packing": {"lateral_size_um": 3.6}}


def test_parse_and_build_variants():
    vary = sweep.parse_vary(["heating_rate=5,10,20,50", "bt_additive_volume_fraction=0,0.1"])
    assert vary == {"heating_rate": [5.0, 10.0, 20.0, 50.0], "bt_additive": [0.0, 0.1]}
    cfg = sweep.load_config()
    v = sweep.build_variants(cfg, vary, seeds=3)
    assert len(v) == 24
    assert {x.seed for x in v} == {0, 1, 2}
    assert v[0].config["schedule"]["heating_rate"] == 5.0 and v[-1].config["packing"]["bt_additive"] == 0.1
    with pytest.raises(InputError):
        sweep.parse_vary(["heating_rate"])
    with pytest.raises(InputError):
        sweep.build_variants(cfg, {"no_such_param": [1.0]})
    with pytest.raises(InputError):
        sweep.load_config({"schedule": {"heating_rat": 5}})


def test_default_config_file_loads():
    cfg = sweep.load_config(os.path.join(os.path.dirname(__file__), "..", "data_synthetic", "mlcc_sweep.toml"))
    assert cfg["model"]["constrained"] is True


def _compare(shard):
    import jax

    jax.config.update("jax_enable_x64", True)
    cfg = sweep.load_config(EQ_CFG)
    vary = {"heating_rate": [20.0, 50.0]}
    a = sweep.run_sweep(cfg, vary, seeds=1, batch=True, shard=shard, track=False)
    b = sweep.run_sweep(cfg, vary, seeds=1, batch=False, track=False)
    return a, b, sweep.max_difference(a, b)


@pytest.mark.slow
def test_batched_sweep_equals_sequential(tmp_path):
    a, b, d = _compare(shard=False)
    assert a.n_batches == 1 and b.n_batches == 2
    assert list(a.n_steps) == list(b.n_steps)
    assert d["positions"] < 1e-10 and d["cell"] < 1e-10 and d["observables"] < 1e-10, d
    # the two variants do differ (different heating rates), so the comparison is not vacuous
    assert a.n_steps[0] != a.n_steps[1] or abs(a.final_density[0] - a.final_density[1]) > 1e-9
    path = tmp_path / "s.h5"
    sweep.write_sweep_h5(path, a)
    back = sweep.read_sweep_h5(path)
    assert np.allclose(back["variants"]["heating_rate"], [20.0, 50.0])
    assert np.allclose(back["results"]["discontinuity"], a.discontinuity)
    sweep.plot_sweep(back, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 0


SHARD_SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
assert len(jax.devices()) == 2, jax.devices()
from jaxsinter import sweep
cfg = sweep.load_config(json.loads(sys.argv[1]))
vary = {"heating_rate": [20.0, 50.0]}
a = sweep.run_sweep(cfg, vary, seeds=1, batch=True, shard=True, track=False)
b = sweep.run_sweep(cfg, vary, seeds=1, batch=False, track=False)
print("JSON" + json.dumps(sweep.max_difference(a, b)))
"""


@pytest.mark.slow
def test_sharded_sweep_equals_sequential():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    root = os.path.join(os.path.dirname(__file__), "..")
    cp = subprocess.run([sys.executable, "-c", SHARD_SCRIPT, json.dumps(EQ_CFG)], capture_output=True, text=True, cwd=root, env=env,
                        timeout=1200)
    assert cp.returncode == 0, cp.stderr[-3000:]
    d = json.loads([ln for ln in cp.stdout.splitlines() if ln.startswith("JSON")][-1][4:])
    assert d["positions"] < 1e-10 and d["cell"] < 1e-10 and d["observables"] < 1e-10, d
