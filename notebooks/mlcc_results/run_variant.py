"""One MLCC film run (700 -> 1150 degC ramp), as used for the results in this folder.

    python run_variant.py SEED HEATING_RATE_K_PER_MIN {bt|free} BT_ADDITIVE [N_TARGET] [--out DIR]
                          [--additive-model {particles|neck}] [--lateral-um L] [--coarse-box-diameters D]

Writes DIR/s{seed}_r{rate}_{cell}_a{additive}.json (explicit additive particles, "particles",
the default here for the runs made before the sub-grid model) or ..._n{additive}.json (sub-grid
additive at the Ni-Ni necks, "neck": the film is the one without additive, Ni-Ni Delta_b times
jaxsinter.mlcc.model.neck_additive_factor) (green and final discontinuity, holes, film
slab densities, steps, wall time) and the final packing (.h5). Model: jaxsinter.mlcc.model defaults;
max_delta_fraction 0.1 (the 50 K/min seed-0 run gives 2.633 % at 0.1 and 2.63 % at 0.05).
N_TARGET trims the film to that many particles (outermost first), as `jaxsinter sweep` does to
equalise seeds (226 = seed 0's count at 5 um, 3 918 at 20 um). ``--lateral-um`` sets the film's
in-plane size (default 5 um; other sizes prefix the file names with L{size}_);
``--coarse-box-diameters D`` > 0 adds CG's coarse correction over in-plane boxes D mean diameters
wide (jaxsinter.mlcc.model.film_coarse_bins; the 20 um runs use 3).
"""
import argparse
import json
import os
import time

import jax
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxsinter.mlcc import model as mlcc  # noqa: E402
from jaxsinter.mlcc.discontinuity import DiscontinuityTracker, discontinuity  # noqa: E402
from jaxsinter.io.packing_file import save_packing  # noqa: E402
from jaxsinter.run.control import StopCondition  # noqa: E402
from jaxsinter.run.simulate import simulate_batch  # noqa: E402
from summarise import run_tag  # noqa: E402  (this folder)

ap = argparse.ArgumentParser()
ap.add_argument("seed", type=int)
ap.add_argument("rate", type=float, help="heating rate (K/min)")
ap.add_argument("cell", choices=["bt", "free"])
ap.add_argument("additive", type=float, help="BT additive volume fraction of the film")
ap.add_argument("n_target", type=int, nargs="?", default=None)
ap.add_argument("--out", default=".")
ap.add_argument("--additive-model", choices=mlcc.ADDITIVE_MODELS, default="particles")
ap.add_argument("--lateral-um", type=float, default=5.0)
ap.add_argument("--coarse-box-diameters", type=float, default=0.0)
a = ap.parse_args()

in_film, at_necks = mlcc.additive_fractions(a.additive, a.additive_model)
pk = mlcc.make_film(seed=a.seed, bt_additive=in_film, n_target=a.n_target, lateral_size_um=a.lateral_um)
m = mlcc.MLCCModel(neck_additive_volume_fraction=at_necks)
sc = mlcc.mlcc_schedule(a.rate)
pix = 0.125 * pk.radii_m[pk.materials == 0].min()
d0 = discontinuity(pk, "Ni", pixel_size_m=pix).discontinuity
t0 = time.time()


def progress(b, rows, st, ever):
    print(f"wall {time.time() - t0:6.1f} s  T {rows['temperature_K'][-1] - 273.15:7.1f} C  "
          f"discontinuity {100 * tracker.series[b]['discontinuity'][-1]:.2f} %", flush=True)


tracker = DiscontinuityTracker([pk], chain=progress, pixel_size_m=pix)
r = simulate_batch([pk], [m.params()], [sc], [mlcc.film_cell(a.cell, sc, m)], StopCondition(),
                   mlcc.study_step_options(coarse_bins=mlcc.film_coarse_bins(pk, a.coarse_box_diameters)
                                           if a.coarse_box_diameters > 0 else ()), on_chunk=tracker)[0]
d = discontinuity(r.final_packing, "Ni", pixel_size_m=pix)
tag = run_tag(dict(seed=a.seed, rate=a.rate, cell=a.cell, additive=a.additive, additive_model=a.additive_model))
tag = tag if a.lateral_um == 5.0 else f"L{a.lateral_um:g}_{tag}"
os.makedirs(a.out, exist_ok=True)
save_packing(os.path.join(a.out, f"{tag}.h5"), r.final_packing)
out = dict(lateral_um=a.lateral_um, seed=a.seed, rate=a.rate, cell=a.cell, additive=a.additive, additive_model=a.additive_model, n=pk.n, green=d0,
           discontinuity=d.discontinuity, n_holes=d.n_holes, hole_areas_um2=(d.hole_areas_m2 * 1e12).tolist(),
           film_density0=mlcc.film_density(pk), film_density=mlcc.film_density(r.final_packing),
           steps=r.n_steps, wall_s=time.time() - t0, cg_per_step=float(np.mean(r.observables["cg_iterations"])),
           tracked_time_s=[float(x) for x in tracker.series[0]["time_s"]],
           tracked_discontinuity=[float(x) for x in tracker.series[0]["discontinuity"]])
print("RESULT " + json.dumps(out), flush=True)
with open(os.path.join(a.out, f"{tag}.json"), "w") as f:
    json.dump(out, f, indent=1)
