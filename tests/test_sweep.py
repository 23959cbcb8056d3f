"""Sweep plumbing, and batched / sharded sweeps equal to sequential runs (float64)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxsinter import sweep
from jaxsinter.errors import InputError

# A short run (40 steps from 1000 degC) of the default film. XLA does not evaluate a vmapped
# program bitwise like the unbatched one (the matvec differs in the last bit), so the comparison
# needs solves converged far below 1e-10 (cg_tol 1e-12): an unconverged CG (fixed iterations)
# amplifies those last-bit differences to 1e-8 in the spins of loosely bonded particles after a
# single step (measured), which measures the solver, not the batching.
EQ_CFG = {"schedule": {"T_start_C": 1000.0, "T_end_C": 1150.0},
          "numerics": {"chunk_steps": 20, "cg_tol": 1e-12, "max_steps": 40}}
EQ_VARY = {"heating_rate": [20.0, 50.0]}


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
    assert cfg["model"]["cell"] == "bt"


def _assert_equal_runs(d):
    # sweep results and per-step observables (strain, time, contacts, density): relative 1e-10;
    # particle positions (fractional, absolute) are reported by max_difference as well and are
    # held to 1e-7 (round-off amplified by the near-singular modes of loosely bonded particles)
    assert d["observables"] < 1e-10 and d["cell"] < 1e-10 and d["discontinuity"] < 1e-10, d
    assert d["positions"] < 1e-7, d


@pytest.mark.slow
def test_batched_sweep_equals_sequential(tmp_path):
    import jax

    jax.config.update("jax_enable_x64", True)
    cfg = sweep.load_config(EQ_CFG)
    a = sweep.run_sweep(cfg, EQ_VARY, seeds=1, batch=True, shard=False)
    b = sweep.run_sweep(cfg, EQ_VARY, seeds=1, batch=False)
    assert a.n_batches == 1 and b.n_batches == 2
    assert list(a.n_steps) == list(b.n_steps) == [40, 40]
    _assert_equal_runs(sweep.max_difference(a, b))
    # the two variants differ (different heating rates), so the comparison is not vacuous
    sa = [r.observables["temperature_K"][-1] for r in a._results]
    assert abs(sa[0] - sa[1]) > 1e-3
    path = tmp_path / "s.h5"
    sweep.write_sweep_h5(path, a)
    back = sweep.read_sweep_h5(path)
    assert np.allclose(back["variants"]["heating_rate"], [20.0, 50.0])
    assert np.array_equal(back["results"]["discontinuity"], a.discontinuity)
    sweep.plot_sweep(back, tmp_path / "s.png")
    assert (tmp_path / "s.png").stat().st_size > 0


SHARD_SCRIPT = """
import json, sys, jax
jax.config.update("jax_enable_x64", True)
assert len(jax.devices()) == 2, jax.devices()
from jaxsinter import sweep
cfg = sweep.load_config(json.loads(sys.argv[1]))
vary = json.loads(sys.argv[2])
a = sweep.run_sweep(cfg, vary, seeds=1, batch=True, shard=True)
b = sweep.run_sweep(cfg, vary, seeds=1, batch=False)
print("JSON" + json.dumps(dict(sweep.max_difference(a, b), sharded=a.sharded)))
"""


@pytest.mark.slow
def test_sharded_sweep_equals_sequential():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2", JAX_PLATFORMS="cpu")
    root = os.path.join(os.path.dirname(__file__), "..")
    cp = subprocess.run([sys.executable, "-c", SHARD_SCRIPT, json.dumps(EQ_CFG), json.dumps(EQ_VARY)],
                        capture_output=True, text=True, cwd=root, env=env, timeout=1200)
    assert cp.returncode == 0, cp.stderr[-3000:]
    d = json.loads([ln for ln in cp.stdout.splitlines() if ln.startswith("JSON")][-1][4:])
    assert d.pop("sharded") is True
    _assert_equal_runs(d)


def test_merge_sweeps_fills_unvaried_names_from_the_base_config():
    cfg = sweep.load_config({"packing": {"bt_additive": 0.1}})

    def fake(vary, variants, disc, c):
        B = len(disc)
        res = {k: np.zeros(B) for k in ("final_density", "n_holes", "n_opened", "n_steps", "theta_ni")}
        res["discontinuity"] = np.asarray(disc)
        return dict(vary=vary, config=c, variants=variants, results=res, holes=[np.zeros(0)] * B, series={})

    a = fake({"heating_rate": [5.0, 50.0]}, {"heating_rate": np.array([5.0, 50.0]), "seed": np.array([0, 0])},
             [0.06, 0.01], sweep.load_config())
    b = fake({"heating_rate": [5.0]}, {"heating_rate": np.array([5.0]), "seed": np.array([1])}, [0.04], cfg)
    m = sweep.merge_sweeps([a, b])
    assert m["vary"] == {"heating_rate": [5.0, 50.0]}
    assert list(m["results"]["discontinuity"]) == [0.06, 0.01, 0.04] and list(m["variants"]["seed"]) == [0, 0, 1]
    m2 = sweep.merge_sweeps([b, fake({"bt_additive": [0.0]}, {"bt_additive": np.array([0.0]), "seed": np.array([2])},
                                     [0.05], sweep.load_config())])
    assert list(m2["variants"]["bt_additive"]) == [0.1, 0.0]  # b's base config gives its additive
    assert list(m2["variants"]["heating_rate"]) == [5.0, 10.0]  # the default config's rate
    with pytest.raises(InputError):
        sweep.merge_sweeps([])
