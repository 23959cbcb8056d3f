"""Steps to rho = 0.70 for Cu powders of one median diameter (30 um) and N, lognormal sigma 0.35
truncated at size ratios 1 (monodisperse), 2, 4, 8; 1323 K isothermal; what sets the steps.

    python notebooks/engine_checks/size_ratio_steps.py N 1,2,4,8 [option=value ...]
"""
import sys
import time

import numpy as np

from jaxsinter.core import params as P
from jaxsinter.core.engine import LIMIT_KINDS, StepOptions
from jaxsinter.packing.generate import generate_packing
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate
from jaxsinter.core.size_distribution import SizeDistribution

N = int(sys.argv[1])
RATIOS = [int(x) for x in sys.argv[2].split(',')]
kw = {k: type(getattr(StepOptions(), k))(v) if not isinstance(getattr(StepOptions(), k), bool) else v == "1"
      for k, v in (a.split("=") for a in sys.argv[3:])}
opts = StepOptions(**kw)
SIGMA = float(__import__("os").environ.get("SIGMA", "0.35"))
T = 1323.15
pr = P.params_from_materials([P.COPPER], T_ref_K=T, eta=0.01)
for ratio in RATIOS:
    if ratio == 1:
        dist = SizeDistribution.uniform(30.0, 30.0)
    else:
        dist = SizeDistribution.lognormal(30.0, SIGMA, truncate_um=(30 / ratio**0.5, 30 * ratio**0.5))
    t0 = time.time()
    pk = generate_packing(dist, n=N, relative_density=0.62, seed=ratio)
    tp = time.time() - t0
    t0 = time.time()
    res = simulate(pk, pr, isothermal(T, 1e9), CellControl.free(), StopCondition(density=0.70), opts, stall=None)
    o = res.observables
    kinds = o["limit_kind"][:-1].astype(int)
    counts = {LIMIT_KINDS[q]: int((kinds == q).sum()) for q in np.unique(kinds)}
    ex = o["limit_excess"][:-1]
    q = np.nanpercentile(ex, [10, 50, 90]) if np.isfinite(ex).any() else None
    r = pk.radii_m
    li, lj = o["limit_i"][:-1].astype(int), o["limit_j"][:-1].astype(int)
    pair = (li >= 0) & (lj >= 0)
    rs = r[li[pair]] * r[lj[pair]] / (r[li[pair]] + r[lj[pair]])
    rel = rs / np.median(r / 2)
    print(f"  limiting R*/median(R/2): q10/50/90 = {np.percentile(rel, [10, 50, 90])}")
    print(f"ratio {ratio}: Rmax/Rmin={r.max()/r.min():.2f} pack {tp:.0f}s steps={res.n_steps} "
          f"cg/step={o['cg_iterations'][:-1].mean():.1f} wall={time.time()-t0:.1f}s t(0.70)={o['time_s'][-1]:.4g}s "
          f"limits={counts} excess q10/50/90={q}", flush=True)
