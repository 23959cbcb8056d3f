"""Benchmark: CG's coarse correction (``StepOptions.coarse_bins``) on a wide MLCC film.

The film of the MLCC study (``mlcc.make_film``: 3 Ni diameters thick, constrained "bt" cell, neck
moments, ``max_delta_fraction`` 0.1, the 50 K/min ramp from 700 degC), ``lateral_um`` wide, runs
``steps`` steps with block-Jacobi alone and with the boxes of ``mlcc.film_coarse_bins``. Each
option is run twice from the same start in this process, the first call compiling, and the second
is timed; the two options alternate in ``repeats`` rounds and the best wall of each is kept.
Reported per option: CG iterations per step and wall per step (s); and the ratio of the walls,
with the largest difference of the final fractional positions (both runs stop at ``cg_tol``).
"""
from __future__ import annotations

import time

import numpy as np


def run(lateral_um: float = 20.0, steps: int = 20, repeats: int = 2, seed: int = 0) -> dict:
    from ..mlcc import model as mlcc
    from ..run.control import StopCondition
    from ..run.simulate import simulate_batch

    film = mlcc.make_film(seed=seed, lateral_size_um=lateral_um)
    model, schedule = mlcc.MLCCModel(), mlcc.mlcc_schedule(50.0)
    cell = mlcc.film_cell("bt", schedule, model)
    bins = mlcc.film_coarse_bins(film)
    options = {"block_jacobi": (), "coarse": bins}

    def once(b):
        t = time.perf_counter()
        r = simulate_batch([film], [model.params()], [schedule], [cell], StopCondition(max_steps=steps),
                           mlcc.study_step_options(chunk_steps=steps, coarse_bins=b),
                           progress=False)[0]
        return time.perf_counter() - t, r

    for b in options.values():
        once(b)  # compiles
    best, last = {}, {}
    for _ in range(repeats):
        for name, b in options.items():
            wall, r = once(b)
            best[name] = min(best.get(name, np.inf), wall)
            last[name] = r
    rows = {name: {"steps": int(r.n_steps), "cg_per_step": float(np.mean(r.observables["cg_iterations"])),
                   "wall_per_step_s": best[name] / r.n_steps} for name, r in last.items()}
    ds = np.abs(np.asarray(last["coarse"].final_state.s) - np.asarray(last["block_jacobi"].final_state.s)).max()
    return {"film": {"lateral_um": lateral_um, "seed": seed, "particles": film.n, "coarse_bins": list(bins)},
            **rows, "coarse_over_block_jacobi_wall": best["coarse"] / best["block_jacobi"],
            "max_abs_fractional_position_difference": float(ds)}
