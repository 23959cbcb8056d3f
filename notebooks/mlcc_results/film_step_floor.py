"""What holds the steps of the MLCC study film: per-pair step limits of its first steps (issue 12, item 8).

    python film_step_floor.py LATERAL_UM STEPS [RATE]

The film of run_variant.py (seed 0, constrained "bt" cell, the study's step options, 50 K/min) runs
STEPS steps; at every step the pair limits of jaxsinter.core.engine.geometric_limits are copied to
the host (a debug callback; a chunk whose neighbour list is rebuilt is replayed, so some steps
count more than once) and evaluated as the engine's rule (floor 0.01 R_f, gaps held like
indentations) would set them. Printed as JSON: the share of steps whose limiting pair sits at the
floor (floor_held) and is a contact (active), its median delta / R_f, and how much longer the
mean step would be with other floors (phi*_gain), with gaps free to close (gaprule_*), or if the
k fastest pairs were let through (rank*_gain; not used). Measured at 20 um, 150 steps: floor_held
0.94, active 0.59, gaps free with the floor 0.05: 7.9x (README.md of this folder).
"""
import json
import sys
import time
from types import SimpleNamespace

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np

import jaxsinter.core.engine as eng
from jaxsinter.mlcc import model as mlcc
from jaxsinter.run.control import StopCondition
from jaxsinter.run.simulate import simulate_batch

L = float(sys.argv[1]); nsteps = int(sys.argv[2]); rate = float(sys.argv[3]) if len(sys.argv) > 3 else 50.0
recs = []
engine_limits = eng.geometric_limits
F = 0.1  # the study's max_delta_fraction


def host(ddelta, delta, valid, active, R):
    """Record one step's limits as the engine's geometric_limits gives them under other floors and rules."""
    c = SimpleNamespace(delta=np.asarray(delta), valid=np.asarray(valid), active=np.asarray(active))
    lim = lambda phi, gaps_free: np.sort(np.asarray(engine_limits(np.asarray(ddelta), c, np.asarray(R), F, phi,
                                                                  gaps_free)))[:20]
    out = {phi: lim(phi, False) for phi in (0.01, 0.02, 0.05, 0.1)}
    out.update({("gap", phi): lim(phi, True) for phi in (0.01, 0.02, 0.05)})
    k = int(np.argmin(np.asarray(engine_limits(np.asarray(ddelta), c, np.asarray(R), F, 0.01, False))))
    out["floor_held"] = bool(abs(c.delta[k]) < 0.01 * R[k])
    out["active"] = bool(c.active[k])
    out["delta_over_R"] = float(c.delta[k] / R[k])
    recs.append(out)


def recording_limits(ddelta, c, floor_radius, f, phi, *rule):
    R = jax.numpy.broadcast_to(floor_radius, c.delta.shape)
    jax.debug.callback(host, ddelta, c.delta, c.valid, c.active, R)
    return engine_limits(ddelta, c, floor_radius, f, phi, *rule)


eng.geometric_limits = recording_limits
film = mlcc.make_film(seed=0, lateral_size_um=L)
model, schedule = mlcc.MLCCModel(), mlcc.mlcc_schedule(rate)
t0 = time.time()
simulate_batch([film], [model.params()], [schedule], [mlcc.film_cell("bt", schedule, model)],
               StopCondition(max_steps=nsteps),
               mlcc.study_step_options(chunk_steps=nsteps, delta_floor_fraction=0.01, gaps_close_freely=False),
               progress=False)
base = np.array([r[0.01][0] for r in recs])
res = dict(L=L, N=film.n, steps=len(recs), wall=time.time() - t0,
           floor_held=float(np.mean([r["floor_held"] for r in recs])),
           active=float(np.mean([r["active"] for r in recs])),
           delta_over_R_median=float(np.median([r["delta_over_R"] for r in recs])))
for phi in (0.01, 0.02, 0.05, 0.1):
    m = np.array([r[phi][0] for r in recs])
    res[f"phi{phi}_gain"] = float(np.mean(m) / np.mean(base))
for phi in (0.01, 0.02, 0.05):
    m = np.array([r[("gap", phi)][0] for r in recs])
    res[f"gaprule_phi{phi}_gain"] = float(np.mean(m) / np.mean(base))
for k in (1, 4, 9, 19):
    m = np.array([r[0.01][min(k, len(r[0.01]) - 1)] for r in recs])
    res[f"rank{k+1}_gain"] = float(np.mean(m) / np.mean(base))
print(json.dumps(res))
