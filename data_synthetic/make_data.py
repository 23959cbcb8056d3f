"""Regenerate the synthetic "measured" dilatometry data of data_synthetic/ (seeded, rerunnable).

    python data_synthetic/make_data.py [--n 1000] [--out FOLDER] [--jobs 2]

What it does (docs/physics.md sections 1, 2 and 6):

* regular Cu sample: a 0-63 µm-like powder (lognormal by number in diameter, median 35 µm,
  sigma 0.35, truncated to 15-63 µm; the fines below 15 µm are left out so that the particles
  span the cell), N = 1 000, green density 0.64, packing seed 1001;
* two more data sets of the regular sample (replicas/regular_1002.json, regular_1003.json):
  the same powder, schedules and noise level on other packings (seeds 1002, 1003), so that a
  calibration can be checked on data sets that differ by their packing realisation;
* porous Cu sample: the same powder (1 000 particles, packing seed 2001) compacted with
  10 vol % NaCl-like formers (uniform 40-63 µm diameter) to a green density of 0.64, the
  formers then removed (metal density ~0.58);
* each data set is sintered with the engine (one ``simulate_batch`` over its schedules, in its
  own worker process), and the relative density (plus axial/radial log strains) is sampled at
  80 equally spaced times with Gaussian noise (sigma 0.002 in density, 0.0007 in strain; drawn
  in the parent process in a fixed order, so the data do not depend on ``--jobs``);
* step settings: ``GENERATION_OPTIONS`` below: an eighth of the fitter's step (max_delta_fraction
  0.025 against the 0.2 of data_synthetic/calibrate.toml; the data were made when the fitter's step
  was 0.05, twice theirs), the other fields the engine defaults (neck
  moments on, cg_tol 1e-6, the packing-radius step floor), so the data carry neither the fitter's
  discretisation nor its packing realisations or N;
* why N = 1 000: the reduced time to a density varies from packing to packing by about
  1/sqrt(N) in ln Theta (0.09-0.12 at N = 100, 0.04-0.06 at 400:
  notebooks/engine_checks/representative_volume.json), which a calibration inherits one for one
  in ln Delta_ref; at 1 000 a data set's own realisation is ~3 % of Delta_ref;
* the sample descriptions (regular.json, porous.json, replicas/*.json) state the powder, the
  green density and the noise, as a measured sample would; the data's N and seeds are in
  ground_truth.json only, with the noise-free curves at the sampled times.

Ground truth: Cu handbook values (gamma_s 1.72 J/m^2, psi 146 deg, Q_b 105 kJ/mol, eta 0.01)
except Delta_ref: with grain-boundary diffusion alone the handbook Delta_b(1323 K) = 2.37e-28
m^6/J/s needs ~40 h to reach 0.85 for this powder (time scales as R^4), so the ground truth
uses Delta_ref = 25 x handbook = 5.9e-27 m^6/J/s at T_ref = 1323 K, which takes the regular
sample to ~0.8-0.85 by the end of the 1 h hold. The truth is written to ground_truth.json,
which the fitter never reads.
"""
from __future__ import annotations

import argparse
import csv
import json
import multiprocessing
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

from jaxsinter.core.engine import StepOptions  # noqa: E402
from jaxsinter.packing.generate import generate_packing, generate_porous_packing  # noqa: E402
from jaxsinter.core.params import COPPER, delta_b, make_params  # noqa: E402
from jaxsinter.core.schedule import from_segments, isothermal  # noqa: E402
from jaxsinter.run.control import StopCondition  # noqa: E402
from jaxsinter.run.simulate import simulate_batch  # noqa: E402
from jaxsinter.core.size_distribution import distribution_from_description as dist_from_dict  # noqa: E402

T_REF_K = 1323.0
DELTA_FACTOR = 25.0
NOISE_DENSITY = 0.002
NOISE_STRAIN = 0.0007
N_TIMES = 80
NOISE_SEED = 7
N_PARTICLES = 1000
SEEDS = {"regular": 1001, "porous": 2001}
REPLICA_SEEDS = (1002, 1003)  # more regular data sets, other packings of the same powder (replicas/)
GENERATION_OPTIONS = StepOptions(max_delta_fraction=0.025)

POWDER = dict(kind="lognormal", quantity="diameter", median_um=35.0, sigma=0.35, truncate_um=[15.0, 63.0])
FORMER = dict(kind="uniform", quantity="diameter", low_um=40.0, high_um=63.0)

SCHEDULES = {
    "ramp5": dict(T_start_K=773.0, segments=[{"ramp_K_per_min": 5.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
    "ramp20": dict(T_start_K=773.0, segments=[{"ramp_K_per_min": 20.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
    "iso1323": dict(T_start_K=1323.0, segments=[{"hold_s": 3600.0}]),
}
RUNS = {"regular": ["ramp5", "ramp20", "iso1323"], "porous": ["ramp5", "iso1323"]}


def schedule_of(spec: dict):
    segs = spec["segments"]
    if len(segs) == 1 and "hold_s" in segs[0]:
        return isothermal(spec["T_start_K"], segs[0]["hold_s"])
    return from_segments(spec["T_start_K"], segs)


def truth_params():
    log_d = float(np.log(DELTA_FACTOR * float(delta_b(T_REF_K, COPPER.delta_D0b, COPPER.Q_b, COPPER.omega))))
    p = make_params(gamma_s=COPPER.gamma_s, log_delta_ref=log_d, Q_b=COPPER.Q_b,
                    psi_rad=np.deg2rad(COPPER.psi_deg), eta=0.01, T_ref_K=T_REF_K)
    return p, log_d


def simulate_set(task):
    """One data set (sample, packing seed, N): its packing sintered under every schedule of the
    sample; returns the noise-free curves (run in a worker process, so no noise is drawn here)."""
    sample, seed, n = task
    t0 = time.time()
    params, _ = truth_params()
    powder = dist_from_dict(POWDER)
    if sample == "regular":
        pk = generate_packing(powder, n=n, relative_density=0.64, seed=seed)
        formers = None
    else:
        pk, rep = generate_porous_packing(powder, dist_from_dict(FORMER), 0.10, n_powder=n,
                                          relative_density=0.64, seed=seed)
        formers = dict(size_distribution=FORMER, volume_fraction=0.10, green_density_with_formers=0.64,
                       achieved_volume_fraction=rep.former_volume_fraction, n_formers=int(rep.former_radii_m.size))
    names = RUNS[sample]
    scheds = [schedule_of(SCHEDULES[name]) for name in names]
    res = simulate_batch([pk] * len(names), [params] * len(names), scheds, stop=StopCondition(),
                         options=GENERATION_OPTIONS)
    curves = {}
    for name, sch, r in zip(names, scheds, res):
        o = r.observables
        t = np.linspace(0.0, sch.duration_s, N_TIMES)
        curves[name] = dict(t=t, T=np.asarray(sch.temperature(t)),
                            rho=np.interp(t, o["time_s"], o["relative_density"]),
                            ax=np.interp(t, o["time_s"], o["strain_zz"]),
                            rad=np.interp(t, o["time_s"], 0.5 * (o["strain_xx"] + o["strain_yy"])),
                            final=float(o["relative_density"][-1]), n_steps=int(r.n_steps), theta_end=float(o["theta"][-1]))
    wall = time.time() - t0
    print(f"{sample} seed {seed}: N={pk.n} rho0={pk.relative_density:.4f} steps={[r.n_steps for r in res]} {wall:.0f} s",
          flush=True)
    return dict(sample=sample, seed=seed, rho0=float(pk.relative_density), formers=formers, curves=curves, wall_s=wall)


def write_set(out: pathlib.Path, prefix: str, result: dict, rng) -> dict:
    """The sample description and CSVs of one data set, with the measurement noise drawn from
    ``rng``; returns its ground-truth record."""
    sample = result["sample"]
    runs, record = [], {}
    for name, c in result["curves"].items():
        rho = c["rho"] + rng.normal(0, NOISE_DENSITY, N_TIMES)
        ax = c["ax"] + rng.normal(0, NOISE_STRAIN, N_TIMES)
        rad = c["rad"] + rng.normal(0, NOISE_STRAIN, N_TIMES)
        fname = f"{prefix}_{name}.csv"
        with open(out / fname, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["time_s", "temperature_K", "relative_density", "strain_axial", "strain_radial"])
            for row in zip(c["t"], c["T"], rho, ax, rad):
                w.writerow([f"{row[0]:.3f}", f"{row[1]:.3f}", f"{row[2]:.6f}", f"{row[3]:.6f}", f"{row[4]:.6f}"])
        runs.append(dict(name=name, csv=fname, schedule=SCHEDULES[name]))
        record[name] = dict(final_density_noise_free=c["final"], n_steps=c["n_steps"], theta_end_m6_per_J=c["theta_end"],
                            relative_density_noise_free=[round(float(x), 7) for x in c["rho"]])
    formers = result["formers"]
    side = dict(sample=sample, material="Cu", description=(
        "regular Cu powder compact" if formers is None else
        "porous Cu: powder compacted with 10 vol % NaCl pore formers, formers dissolved"),
        size_distribution=POWDER, initial_relative_density=result["rho0"],
        formers=formers, density_uncertainty=NOISE_DENSITY, runs=runs,
        columns=dict(time_s="s", temperature_K="K (sample thermocouple)", relative_density="1",
                     strain_axial="1 (log strain)", strain_radial="1 (log strain)"))
    with open(out / f"{prefix}.json", "w") as f:
        json.dump(side, f, indent=2)
    return record


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=N_PARTICLES, help=f"powder particles per sample (default {N_PARTICLES})")
    ap.add_argument("--out", default=str(HERE), help="output folder (default: data_synthetic/)")
    ap.add_argument("--jobs", type=int, default=2, help="worker processes, one data set each (default 2)")
    args = ap.parse_args(argv)
    out = pathlib.Path(args.out)
    (out / "replicas").mkdir(parents=True, exist_ok=True)
    _, log_d = truth_params()
    tasks = [(sample, seed, args.n) for sample, seed in SEEDS.items()] + [("regular", s, args.n) for s in REPLICA_SEEDS]
    with multiprocessing.get_context("spawn").Pool(args.jobs) as pool:
        results = pool.map(simulate_set, tasks, chunksize=1)
    rng = np.random.default_rng(NOISE_SEED)  # noise drawn here, in task order: independent of --jobs
    truth = dict(log_delta_ref=log_d, delta_ref_m6_per_J_s=float(np.exp(log_d)), Q_b_J_per_mol=COPPER.Q_b,
                 T_ref_K=T_REF_K, gamma_s_J_m2=COPPER.gamma_s, psi_deg=COPPER.psi_deg, eta=0.01,
                 delta_factor_over_handbook=DELTA_FACTOR, packing_seeds=SEEDS, noise_seed=NOISE_SEED,
                 noise_sigma_density=NOISE_DENSITY, noise_sigma_strain=NOISE_STRAIN, n_particles=args.n,
                 step_options={k: v for k, v in GENERATION_OPTIONS._asdict().items() if k != "dt_max_s"},
                 samples={}, replicas={})
    for task, res in zip(tasks, results):
        sample, seed, _ = task
        if seed in REPLICA_SEEDS:
            rec = write_set(out / "replicas", f"regular_{seed}", res, rng)
            truth["replicas"][f"regular_{seed}"] = dict(packing_seed=seed, sample=f"replicas/regular_{seed}.json", runs=rec)
        else:
            truth["samples"][sample] = write_set(out, sample, res, rng)
        truth.setdefault("wall_s", {})[f"{sample}_{seed}"] = res["wall_s"]
    with open(out / "ground_truth.json", "w") as f:
        json.dump(truth, f, indent=2)


if __name__ == "__main__":
    main()
