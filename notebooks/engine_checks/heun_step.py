"""Heun (``StepOptions(integrator="heun")``) against explicit Euler, step by step, on two packings:

    python notebooks/engine_checks/heun_step.py

(1) the dp3D copper packing (400 particles, free sintering at 1373 K to density 0.90, no rotations,
the benchmark's case): steps, CG iterations, warm wall time (one core, compilation excluded: each
integrator's first run is thrown away) and the times to densities 0.85 and 0.90; (2) the fitter's
own packing of the bundled regular sample (seed 11, N = 400, isothermal at 1323 K to 0.89 as a
master curve of `fitting calibrate`, with the fitter's rotations and neck moments): the same,
with ln Theta at densities 0.70 / 0.80 / 0.85 / 0.88. Writes heun_step.json next to this script (about 6 minutes on one core).

Measured (heun_step.json; 2-core x86_64, one core used, float64):

    dp3D to 0.90     steps   CG     wall   t85 (s)    t90 (s)
    euler 0.2         640  15923   2.1 s  1035.95   1691.53
    euler 0.1        1277  25023   3.2 s  1037.34   1693.50
    euler 0.05       2548  34476   5.1 s  1038.03   1694.48   (the engine's default step)
    heun  0.2         641  21801   3.2 s  1038.71   1695.44
    heun  0.4         324  13216   2.0 s  1038.74   1695.44
    heun  0.8         163   7411   1.5 s  1038.72   1695.45

Euler's first-order limit of t85 is 1038.72 s (tests/test_engine_packing.py): Heun at 0.8 meets it
(to 0.01 s) in 163 steps, Euler at 0.05 lies 0.07 % from it in 2 548 steps, 3.3x the wall time.

    fitter's regular packing   steps   CG     wall    ln Theta at 0.85
    euler 0.2                   1135  32367   8.8 s   -51.79866
    euler 0.1                   2238  48795  13.3 s   -51.79644
    euler 0.05                  4489  67823  19.9 s   -51.79604
    heun  0.2                    962  41762  16.2 s   -51.79697
    heun  0.4                    479  34281  13.9 s   -51.79736
    heun  0.8                    220  17268  11.0 s   -51.79871

On this polydisperse packing Heun is not the cheaper way to the fitter's accuracy: at 0.8 it is as
far from Euler's first-order limit (-51.7956, from 0.1 and 0.05) as Euler at 0.2 (0.3 % in Theta)
and costs 1.25x its wall time, and at 0.4 and 0.2 it lies 0.17 % and 0.13 % from it: it does not
converge as a second-order scheme here (not traced; contacts that form or open within a step make
the rates jump along it, where the trapezoid's order needs them smooth). The fitter keeps Euler
at 0.2 (fitter_step.py), and the engine's default integrator stays Euler.
"""
from __future__ import annotations

import json
import pathlib
import time

import numpy as np

import jaxsinter  # noqa: F401  (x64)
from jaxsinter.core import params as P
from jaxsinter.core.engine import StepOptions
from jaxsinter.core.schedule import isothermal
from jaxsinter.io.dp3d import read_coordinates
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate, simulate_batch

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
DP3D = ROOT / "data_reference" / "dp3d_cu400" / "p400p6365R6p75"
CASES = [("euler", 0.2), ("euler", 0.1), ("euler", 0.05), ("heun", 0.2), ("heun", 0.4), ("heun", 0.8)]


def _timed(run, cases, base: StepOptions):
    """{(integrator, step): (result, warm wall s)}: each integrator's first case is run twice (the
    first run compiles)."""
    out, seen = {}, set()
    for integ, f in cases:
        opts = base._replace(integrator=integ, max_delta_fraction=f)
        if integ not in seen:
            run(opts)
            seen.add(integ)
        t = time.perf_counter()
        res = run(opts)
        out[(integ, f)] = (res, time.perf_counter() - t)
    return out


def _row(integ, f, res, wall):
    o = res.observables
    return dict(integrator=integ, max_delta_fraction=f, steps=int(res.n_steps), wall_s=round(wall, 2),
                cg_iterations=int(np.asarray(o["cg_iterations"][:-1]).sum()))


def dp3d_rows():
    pk = read_coordinates(DP3D)
    T = 1373.15
    pr = P.params_from_materials([P.COPPER], T_ref_K=T, eta=0.01)
    runs = _timed(lambda opts: simulate(pk, pr, isothermal(T, 1e5), CellControl.free(), StopCondition(density=0.90),
                                        opts), CASES, StepOptions(rotations=False))
    rows = []
    for (integ, f), (res, wall) in runs.items():
        o = res.observables
        row = _row(integ, f, res, wall)
        row.update({f"time_to_{d}_s": float(np.interp(d, o["relative_density"], o["time_s"])) for d in (0.85, 0.90)})
        rows.append(row)
    return rows


def fitter_rows(seed=11, n=400):
    from fitting.production import packing_for_sample

    meta = json.loads((ROOT / "data_synthetic" / "regular.json").read_text())
    meta.setdefault("sample", "regular")
    pk = packing_for_sample(meta, seed, n)
    T = 1323.0
    pr = P.make_params(gamma_s=1.72, log_delta_ref=np.log(1e-27), Q_b=1e5, psi_rad=np.deg2rad(146.0), eta=0.01,
                       T_ref_K=T)
    runs = _timed(lambda opts: simulate_batch([pk], [pr], [isothermal(T, 1e12)], stop=StopCondition(density=0.89),
                                              options=opts)[0], CASES, StepOptions())
    rows = []
    for (integ, f), (res, wall) in runs.items():
        o = res.observables
        row = _row(integ, f, res, wall)
        dens = (0.70, 0.80, 0.85, 0.88)
        row["log_theta_at"] = dict(zip(map(str, dens), np.log(np.interp(dens, o["relative_density"], o["theta"])).tolist()))
        rows.append(row)
    return rows


if __name__ == "__main__":
    out = {"dp3d_400_1373K_to_0.90": dp3d_rows(), "fitter_regular_seed11_n400_1323K_to_0.89": fitter_rows()}
    (HERE / "heun_step.json").write_text(json.dumps(out, indent=1) + "\n")
    print(json.dumps(out, indent=1))
