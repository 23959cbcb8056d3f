"""Cost of one MLCC film run against the film's in-plane size (issue 12, item 8).

    python film_size_cost.py --lateral-um 5 20 [--rate 50] [--steps 150] [--seed 0] [--out film_size_cost.json]

For each size: the film of run_variant.py (3 number-mean Ni diameters thick, constrained "bt" cell,
neck moments, ``max_delta_fraction`` 0.1, chunks of 500 steps), packed with ``seed``, is run for
at least ``steps`` steps of the 700 -> 1150 degC ramp at ``rate`` K/min (a chunk ends early when
the neighbour list is rebuilt). Reported per size: particles, CG iterations per step, wall per step
(s; the first chunk, which compiles, is left out) and process time per step (s of the schedule), and from these the steps and wall a whole ramp would take if the
step stayed at the measured size (an estimate, written as such).
"""
import argparse
import json
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

from jaxsinter.mlcc import model as mlcc  # noqa: E402
from jaxsinter.run.control import StopCondition  # noqa: E402
from jaxsinter.run.simulate import simulate_batch  # noqa: E402

RAMP_K = 1150.0 - 700.0


def measure(lateral_um: float, rate: float, n_steps: int, seed: int) -> dict:
    t0 = time.time()
    film = mlcc.make_film(seed=seed, lateral_size_um=lateral_um)
    packing_s = time.time() - t0
    model, schedule = mlcc.MLCCModel(), mlcc.mlcc_schedule(rate)
    rows = []

    def on_chunk(b, new, state, ever):
        rows.append(dict(wall=time.time(), steps=len(new["time_s"]), t_s=float(new["time_s"][-1]),
                         cg=float(np.mean(new["cg_iterations"]))))
        print(f"{lateral_um:g} um: chunk {len(rows)}, {rows[-1]['steps']} steps, T {new['temperature_K'][-1] - 273.15:.1f} C, "
              f"CG {rows[-1]['cg']:.0f} per step", flush=True)

    t1 = time.time()
    simulate_batch([film], [model.params()], [schedule], [mlcc.film_cell("bt", schedule, model)],
                   StopCondition(max_steps=n_steps),
                   mlcc.study_step_options(), on_chunk=on_chunk)
    later = rows[1:] if len(rows) > 1 else rows
    steps = sum(r["steps"] for r in later)
    wall = (later[-1]["wall"] - (rows[0]["wall"] if len(rows) > 1 else t1))
    t_span = later[-1]["t_s"] - (rows[0]["t_s"] if len(rows) > 1 else 0.0)
    per_step_t = t_span / steps
    ramp_s = RAMP_K / (rate / 60.0)
    return dict(lateral_um=lateral_um, seed=seed, rate_K_per_min=rate, particles=film.n, packing_s=packing_s,
                steps_measured=steps, cg_per_step=float(np.average([r["cg"] for r in later],
                                                                   weights=[r["steps"] for r in later])),
                wall_per_step_s=wall / steps, process_time_per_step_s=per_step_t,
                estimate=dict(note="a whole 700->1150 C ramp if the step stayed at its measured size",
                              steps=ramp_s / per_step_t, wall_h=ramp_s / per_step_t * wall / steps / 3600.0))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--lateral-um", type=float, nargs="+", default=[5.0, 20.0])
    ap.add_argument("--rate", type=float, default=50.0)
    ap.add_argument("--steps", type=int, default=150)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="film_size_cost.json")
    a = ap.parse_args()
    out = [measure(L, a.rate, a.steps, a.seed) for L in a.lateral_um]
    print(json.dumps(out, indent=1))
    with open(a.out, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
