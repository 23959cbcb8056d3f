"""Step limits of the MLCC study film at a loose and a tight CG tolerance (issue 12, item 8).

    python film_step_limits.py LATERAL_UM CG_TOL STEPS [MAX_DELTA_FRACTION]

The film of run_variant.py (seed 0, constrained "bt" cell, neck moments, 50 K/min) runs STEPS steps at
CG_TOL; printed as JSON: mean step (s of the ramp), CG iterations per step, what set the steps
(neck / gap counts), the median limit_excess, and where the limiting pairs sit in z. Measured at
20 um: the same steps at cg_tol 1e-6 and 1e-9 (README.md of this folder).
"""
import sys, time, json
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
from jaxsinter.core.engine import LIMIT_KINDS
from jaxsinter.mlcc import model as mlcc
from jaxsinter.run.control import StopCondition
from jaxsinter.run.simulate import simulate_batch

L = float(sys.argv[1]); tol = float(sys.argv[2]); nsteps = int(sys.argv[3]); mdf = float(sys.argv[4]) if len(sys.argv) > 4 else 0.1
film = mlcc.make_film(seed=0, lateral_size_um=L)
model, schedule = mlcc.MLCCModel(), mlcc.mlcc_schedule(50.0)
t0 = time.time()
res = simulate_batch([film], [model.params()], [schedule], [mlcc.film_cell("bt", schedule, model)],
               StopCondition(max_steps=nsteps),
               mlcc.study_step_options(max_delta_fraction=mdf, chunk_steps=nsteps, cg_tol=tol), progress=False)
r = res[0]
rows = r.observables
keys = list(rows.keys())
t = np.asarray(rows["time_s"]); kind = np.asarray(rows["limit_kind"]); ex = np.asarray(rows["limit_excess"])
dt = np.diff(np.concatenate([[0.0], t]))
z = film.fractional_positions()[:, 2] * film.cell_m[2, 2]
out = dict(L=L, tol=tol, N=film.n, steps=len(t), wall=time.time() - t0, mean_dt=float(t[-1] / len(t)),
           cg=float(np.mean(rows["cg_iterations"])),
           kinds={LIMIT_KINDS[k]: int(np.sum(kind == k)) for k in np.unique(kind)},
           median_excess=float(np.nanmedian(ex)), dt_last20=float(np.mean(dt[-20:])))
if "limit_i" in rows:
    li = np.asarray(rows["limit_i"]).astype(int); lj = np.asarray(rows["limit_j"]).astype(int)
    sel = li >= 0
    zz = 0.5 * (z[li[sel]] + z[lj[sel]])
    out["limit_z_quantiles_um"] = (np.quantile(zz, [0, .25, .5, .75, 1]) * 1e6).round(3).tolist()
    out["film_z_range_um"] = [float(z.min()*1e6), float(z.max()*1e6)]
    out["distinct_limit_particles"] = int(len(np.unique(np.concatenate([li[sel], lj[sel]]))))

print(json.dumps(out))
