"""Sharded batches equal unsharded ones (two host CPU devices in a subprocess, float64)."""
import json
import os
import subprocess
import sys

import pytest

from helpers import DP3D_CU400

SCRIPT = f"""
import json, jax, numpy as np
jax.config.update("jax_enable_x64", True)
assert len(jax.devices()) == 2, jax.devices()
from jaxsinter.core import params as P
from jaxsinter.core.engine import StepOptions
from jaxsinter.io.dp3d import read_coordinates
from jaxsinter.core.schedule import isothermal, from_segments
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate_batch
pk = read_coordinates({str(DP3D_CU400 / 'p400p6365R6p75')!r})
pr = P.params_from_materials([P.COPPER], T_ref_K=1373.15, eta=0.01)
pr2 = pr._replace(pair=pr.pair._replace(eta=pr.pair.eta * 3))
scheds = [isothermal(1373.15, 100.0), from_segments(1323.15, [{{"ramp_K_per_min": 100.0, "to_K": 1373.15}}])]
opts = StepOptions(rotations=False, cg_fixed_iterations=60)
args = ([pk, pk], [pr, pr2], scheds, CellControl.free(), StopCondition(time_s=10.0), opts)
a = simulate_batch(*args, shard=True)
b = simulate_batch(*args, shard=False)
out = {{}}
for k in ("time_s", "relative_density", "strain_zz"):
    out[k] = max(float(np.max(np.abs(x.observables[k] - y.observables[k])) / np.max(np.abs(y.observables[k])))
                 for x, y in zip(a, b))
out["steps"] = [x.n_steps for x in a] + [y.n_steps for y in b]
print("JSON" + json.dumps(out))
"""


@pytest.mark.slow
def test_sharded_batch_equals_unsharded():
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2")
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=900, env=env,
                       cwd=os.path.dirname(__file__))
    assert r.returncode == 0, r.stderr[-3000:]
    out = json.loads(r.stdout.split("JSON", 1)[1])
    assert out["steps"][:2] == out["steps"][2:]
    for k in ("time_s", "relative_density", "strain_zz"):
        assert out[k] < 1e-10, out
