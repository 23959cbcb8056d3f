"""Sweep plumbing, and batched / sharded sweeps equal to sequential runs (float64)."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from jaxsinter import sweep
from jaxsinter.errors import InputError

# a short run (40 steps from 1000 degC) of the default film; a fixed number of CG iterations
# makes batched and sequential runs take identical iterations, so they must agree to round-off
EQ_CFG = {"schedule": {"T_start_C": 1000.0, "T_end_C": 1150.0},
          "numerics": {"chunk_steps": 20, "cg_fixed_iterations": 60, "max_steps": 40}}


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
