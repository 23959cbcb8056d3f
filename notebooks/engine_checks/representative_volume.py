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

Measured (representative_volume.json; 2-core x86_64, N 100-400 shared with other jobs, so wall
times are loaded; N 800 run after the pair-list cut of run/neighbours.py, 77-90 s per run; seeds
1-3; spreads are sample standard deviations of ln Theta at 0.70 / 0.75 / 0.80 / 0.85):

    N     steps to 0.85     seed spread                   shift of the mean vs N = 800
    100   2037-2352         0.098 0.086 0.109 0.120       -0.082 -0.060 -0.054 -0.047
    200   2703-2831         0.091 0.068 0.053 0.045       +0.051 +0.025 +0.021 +0.021
    400   3585-3912         0.056 0.043 0.041 0.038       +0.003 +0.004 +0.004 +0.000
    800   4507-5141         0.090 0.083 0.083 0.080        0

So a one-seed fit scatters by 4-12 % in Delta_ref at N = 100-800; with three seeds a sample
standard deviation is itself uncertain by a factor ~2, so the N = 800 spread (0.08-0.09, one seed
0.15 slower than the others) does not contradict the ~1/sqrt(N) trend of 100-400. The mean of
three seeds at N = 400 and at N = 800 agree within 0.004 in ln Theta (standard error of the
difference ~0.06): no finite-size bias between them is resolved, and none above ~10 % between
N = 100 and 800. The step count grows with N (the step is set by the most restrictive of more
necks). With the default options every run finished; the N = 800 run that stopped on SolverError
(CG at cg_maxiter = 2000) with the former 3x3 block preconditioner finished with the coupled 6x6 one
(4 777 steps). What the fitter's default N = 400 gives on data of N = 1 000:
tests/test_fitting_representative.py (Delta_ref within 5 %, Q_b within 3 % on three data sets).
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
