"""The issue-16 alumina realisation (lognormal d50 0.3 um, sigma 0.3, 0.12-0.75 um, N 120, seed 11,
stored in tests/data/) at 1773 K: per chunk the density, median Theta per step, CG iterations, which
kind of limit set the steps and the excess of the step-setting pair over a free pair.

    python notebooks/engine_checks/alumina_step_limits.py 1 1000    # neck moments on, 1000 steps
    python notebooks/engine_checks/alumina_step_limits.py 0 600     # off: the stall
"""
import sys
import time
from pathlib import Path

import numpy as np

from jaxsinter.core import params as P
from jaxsinter.core.engine import LIMIT_KINDS, StepOptions
from jaxsinter.io.packing_file import load_packing
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate

bending, max_steps = sys.argv[1] == "1", int(sys.argv[2])
pk = load_packing(Path(__file__).resolve().parents[2] / "tests" / "data" / "alumina_lognormal_n120.h5")
T = 1773.0
pr = P.params_from_materials([P.ALUMINA], T_ref_K=T, eta=0.01)
t0 = time.time()


def report(b, rec, state, ever):
    kinds = rec["limit_kind"].astype(int)
    counts = {LIMIT_KINDS[q]: int((kinds == q).sum()) for q in np.unique(kinds)}
    ex = rec["limit_excess"]
    dth = np.median(np.diff(rec["theta"])) if len(rec["theta"]) > 1 else 0.0
    q = np.nanpercentile(ex, [10, 50, 90]) if np.isfinite(ex).any() else None
    print(f"{time.time() - t0:6.1f} s rho={rec['relative_density'][-1]:.4f} dtheta={dth:.2e} "
          f"cg={rec['cg_iterations'].mean():.0f} limits={counts} excess q10/50/90={q}", flush=True)


res = simulate(pk, pr, isothermal(T, 1e12), CellControl.free(), StopCondition(density=0.95, max_steps=max_steps),
               StepOptions(neck_bending=bending), on_chunk=report, stall=None)
print("done", res.n_steps, f"{time.time() - t0:.0f} s")
