"""dp3D Cu400 free sintering to a density: steps, time to density, largest cell-stress component
(gamma_s / mean R), power balance and CG iterations per step, for named step options.

    python notebooks/engine_checks/dp3d_defaults.py defaults,off [0.70]

defaults = StepOptions(); off = neck moments off; on = on; off9/on9 = the same at cg_tol 1e-9;
norot = no rotations. Figures quoted in the closing notes come from this script.
"""
import sys
import time
from pathlib import Path

import numpy as np

from jaxsinter.core import params as P
from jaxsinter.core.engine import StepOptions
from jaxsinter.io.dp3d import read_coordinates
from jaxsinter.core.rate_problem import VOIGT
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate

OPTIONS = dict(defaults=StepOptions(), off=StepOptions(neck_bending=False), on=StepOptions(neck_bending=True),
               off9=StepOptions(neck_bending=False, cg_tol=1e-9), on9=StepOptions(neck_bending=True, cg_tol=1e-9),
               norot=StepOptions(rotations=False))
ROOT = Path(__file__).resolve().parents[2]
pk = read_coordinates(ROOT / "data_reference" / "dp3d_cu400" / "p400p6365R6p75")
pr = P.params_from_materials([P.COPPER], T_ref_K=1373.15, eta=0.01)
rho = float(sys.argv[2]) if len(sys.argv) > 2 else 0.70
for name in sys.argv[1].split(","):
    opts = OPTIONS[name]
    t0 = time.time()
    res = simulate(pk, pr, isothermal(1373.15, 1e5), CellControl.free(), StopCondition(density=rho), opts)
    o = res.observables
    scale = 1.72 / pk.radii_m.mean()  # gamma_s / mean R, Pa
    smax = max(np.abs(o[f"stress_{k}_Pa"][:-1]).max() for k in VOIGT) / scale
    p, d = o["sintering_power_W"][:-1], o["dissipation_W"][:-1]
    t_rho = np.interp(rho, o["relative_density"], o["time_s"])
    print(f"{name}: neck_bending={opts.neck_bending} steps={res.n_steps} t({rho})={t_rho:.2f} s "
          f"stress_max={smax:.2e} gamma_s/R power_err={np.max(np.abs(d - p) / np.abs(p)):.1e} "
          f"cg/step={o['cg_iterations'][:-1].mean():.1f} wall={time.time() - t0:.1f} s", flush=True)
