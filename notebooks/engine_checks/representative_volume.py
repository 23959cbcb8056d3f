"""Representative volume of the regular Cu powder: how the reduced time to a density varies with N.

    python notebooks/engine_checks/representative_volume.py [--n 100 200 400 800] [--seeds 1 2 3] [--append]

For each particle count N and packing seed: one free-sintering engine run (isothermal 1323 K, the
default StepOptions, neck moments on) of the regular powder of data_synthetic/regular.json (lognormal
in diameter, median 35 um, sigma 0.35, truncated 15-63 um, green density 0.64) to density 0.85, and
the reduced time ln Theta at which it reaches 0.70, 0.75, 0.80 and 0.85. A calibration of Delta_ref
on one master curve inherits its error in ln Theta one for one (the surrogate maps Theta = int
Delta_b dt, so a curve that needs 10 % more Theta to a density fits a Delta_ref 10 % higher). So
per N: the seed spread (sample standard deviation of ln Theta over seeds, at each density) is the
seed-to-seed scatter of a one-seed fit, the spread / sqrt(n_seeds) that of an n-seed fit, and the
mean shift against the largest N estimates the finite-size bias. Writes a JSON table next to this
script (``representative_volume.json``) with the wall times (on whatever machine runs it).

Measured (representative_volume.json; 2-core x86_64 shared with other jobs, so wall times are
loaded; seeds 1-3; spreads are sample standard deviations of ln Theta at 0.70 / 0.75 / 0.80 / 0.85):

    N     steps to 0.85     seed spread                   shift of the mean vs N = 400
    100   2037-2352         0.098 0.086 0.109 0.120       -0.085 -0.065 -0.058 -0.048
    200   2703-2831         0.091 0.068 0.053 0.045       +0.048 +0.021 +0.017 +0.021
    400   3585-3912         0.056 0.043 0.041 0.038        0

So a one-seed fit scatters by 9-12 % in Delta_ref at N = 100, 5-9 % at 200, 4-6 % at 400 (about
N^-1/2); the mean of the fitter's three seeds by 2.2-3.3 % at N = 400. The shifts of the means are
within 1.3 of their standard errors (sqrt(se_N^2 + se_400^2), 0.04-0.07): the finite-size bias is
not resolved from the seed spread with three seeds, and is below ~10 % at N = 100 and ~5 % at 200.
The step count grows with N (the step is set by the most restrictive of more necks): cost per run
grows faster than N. The N = 800 run of seed 1 stopped on its first chunk with SolverError (CG at
cg_maxiter = 2000, relative residual 3.1e-5 > 1e-6) at the default options.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)
import numpy as np  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

from fitting.production import packing_for_sample  # noqa: E402
from jaxsinter.core.params import make_params  # noqa: E402
from jaxsinter.core.schedule import isothermal  # noqa: E402
from jaxsinter.run.control import CellControl, StopCondition  # noqa: E402
from jaxsinter.run.simulate import simulate  # noqa: E402

DENSITIES = (0.70, 0.75, 0.80, 0.85)
PARAMS = make_params(gamma_s=1.72, log_delta_ref=np.log(1e-27), Q_b=105e3, psi_rad=np.deg2rad(146.0), eta=0.01,
                     T_ref_K=1323.0)


def one_run(meta, n, seed):
    t0 = time.time()
    pk = packing_for_sample(meta, seed, n)
    t_pack = time.time() - t0
    r = simulate(pk, PARAMS, isothermal(1323.0, 1e12), CellControl.free(), StopCondition(density=DENSITIES[-1] + 1e-3))
    o = r.observables
    lnth = [float(np.log(np.interp(d, o["relative_density"], o["theta"]))) for d in DENSITIES]
    return dict(n=n, seed=seed, rho0=float(pk.relative_density), n_steps=int(r.n_steps), ln_theta=lnth,
                wall_pack_s=t_pack, wall_run_s=time.time() - t0 - t_pack)


def summarise(rows):
    out = {}
    ns = sorted({r["n"] for r in rows})
    ref = np.mean([r["ln_theta"] for r in rows if r["n"] == ns[-1]], axis=0)
    for n in ns:
        x = np.array([r["ln_theta"] for r in rows if r["n"] == n])
        out[str(n)] = dict(n_seeds=len(x), mean_ln_theta=x.mean(0).tolist(),
                           seed_spread=(x.std(0, ddof=1) if len(x) > 1 else np.full(x.shape[1], np.nan)).tolist(),
                           shift_vs_largest_n=(x.mean(0) - ref).tolist())
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, nargs="+", default=[100, 200, 400, 800])
    ap.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3])
    ap.add_argument("--out", default=str(pathlib.Path(__file__).with_suffix(".json")))
    ap.add_argument("--append", action="store_true", help="keep the rows of --out for the (N, seed) not run now")
    a = ap.parse_args(argv)
    meta = json.loads((ROOT / "data_synthetic" / "regular.json").read_text())
    rows = []
    if a.append and pathlib.Path(a.out).exists():
        rows = [r for r in json.loads(pathlib.Path(a.out).read_text())["rows"] if not (r["n"] in a.n and r["seed"] in a.seeds)]
    for n in a.n:
        for s in a.seeds:
            rows.append(one_run(meta, n, s))
            r = rows[-1]
            print(f"N {n} seed {s}: rho0 {r['rho0']:.4f}, {r['n_steps']} steps, ln Theta at {DENSITIES} = "
                  f"{np.round(r['ln_theta'], 4).tolist()}, {r['wall_run_s']:.0f} s", flush=True)
            pathlib.Path(a.out).write_text(json.dumps(dict(densities=DENSITIES, rows=rows, summary=summarise(rows)),
                                                      indent=1))
    for n, v in summarise(rows).items():
        print(f"N {n}: seed spread of ln Theta {np.round(v['seed_spread'], 4).tolist()}, shift vs largest N "
              f"{np.round(v['shift_vs_largest_n'], 4).tolist()}")


if __name__ == "__main__":
    main()
