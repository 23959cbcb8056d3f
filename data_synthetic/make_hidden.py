"""Hidden-effect "measured" data for the discrepancy workflow (``fitting discover``), rerunnable.

    python data_synthetic/make_hidden.py            # data from the cached engine curves
    python data_synthetic/make_hidden.py --engine   # (re)run the engine first (minutes)
    python data_synthetic/make_hidden.py --engine-growth --cases grain_growth lag_and_grain_growth
                                                    # the DEM runs that carry grain growth (~30 min)

How the data are made (docs/physics.md, "Effects the base model leaves out"):

* ENGINE master curve of the DATA: engine runs (``jaxsinter.simulate``) of two packings of a
  narrow Cu powder (lognormal by number in diameter, median 35 um, sigma 0.12, truncated to
  25-50 um; green density 0.64) with the data's own packing seeds 5001 and 5002, N = 120
  particles each, isothermal at 1323 K to relative density 0.94, neck bending on, step control
  ``max_delta_fraction = 0.03`` (finer than the fitter's default 0.05); the data follow the mean
  of the two (a 240-particle sample in two periodic cells). Stored in ``hidden_engine_master.json`` with the settings it was
  made with (checked on reading: a file made with other settings than these constants is an
  error, never silently used); this is the data's "measurement", not a cache of the fitter. The
  fitter never sees these seeds, N or step: its master curves are its own (seeds 11-16,
  N = 80, the engine's default step 0.05), simulated by ``fitting.production`` for the
  ``[simulation]`` table of ``discover.toml`` and served only by its keyed cache.
* Base physics: Cu, Delta_ref = 3.0e-27 m^6/J/s at T_ref = 1323 K (half the value of
  make_data.py: this narrower powder sinters faster), Q_b = 105 kJ/mol. Schedules (kelvin, from 773 K): 5 K/min to 1323 K + 1 h hold; 20 K/min to
  1323 K + 1 h hold; 10 K/min to 1273 K + 2 h hold. 80 samples per run, Gaussian noise
  sigma = 0.002 in density (0.0007 in strain where strain columns are written).
* Hidden effects. Every library effect used here is exact in Theta (its time map does not
  change the configuration path of one Arrhenius mechanism), so mapping the engine master curve
  through the effect's exact time map is the engine's answer, not an approximation:
    - temperature_lag: Theta = int Delta_b(T - tau dT/dt) dt on the analytic schedule;
    - thermal_expansion: the dilatometer reads rho / (1 + alpha (T - T0))^3;
    - second_mechanism: Theta = int (Delta_b + Delta_2) dt;
    - grain_growth (and lag_and_grain_growth): CARRIED BY THE ENGINE. One DEM run per schedule
      and data seed (``run_engine_growth``; jaxsinter.core.grain_growth: G^3 - G0^3 = k_g(T) t G0^3,
      every drag x (G/G0)^4, so the packing sinters on dTheta/dt = Delta_b (G0/G)^4) at the data's
      Delta_ref and Q_b on the real schedule (for the lag: on the sample's own schedule
      T - tau dT/dt, a jump of tau dT/dt at each end of a ramp), the same seeds, N and step as the
      master; the data are the mean density of the two runs at each time. Stored in
      ``hidden_engine_growth.json`` with the settings it was made with (checked on reading);
    - trapped_gas: carried by the ENGINE (it changes the configuration path, so no time map of
      the gas-free curve is exact). Its own engine runs, ``hidden_engine_master_gas.json``: the
      same packings, N, step and neck bending as the master above, isothermal at 1323 K with
      ``CellControl(gas_closure_density=GAS_CLOSURE_DENSITY, gas_closure_pressure_Pa=
      GAS_CLOSURE_PRESSURE_PA)`` (Boyle's law in the closed pores, docs/physics.md 7.1), stopped
      by time (GAS_STOP_TIME_S: Theta 4e-23 m^6/J, beyond every schedule's 1.7e-23). p_gas
      depends on the configuration only, so the path in Theta is schedule-independent and the
      mean curve is mapped through the schedules like the gas-free one (``true_curve`` with no
      effect). p_c = 0.9 Sigma_s(rho_c): Sigma_s, the gas-free sintering stress, measured on the
      data's own runs at closure (3.51e5 and 3.77e5 Pa, mean 3.64e5; affine rate response,
      docs/physics.md 7.1; stored with the curves, as is Sigma_s along the gas path). Truth
      (:func:`gas_truth`): rho_closure = the engine's rho_c; rho_inf in the fitter's terms (its
      factor holds Sigma_s constant), where Boyle's p_gas reaches Sigma_eff, 1/Sigma_eff the
      Theta-mean of 1/Sigma_s on the gas path over the data's closed-pore range. The engine
      curve itself stops densifying at its maximum (Sigma_s on the gas path falls behind) and
      then swells back to closure beyond the data's Theta; truth.json records both ends;
    - anisotropy: axial and radial strains of the engine run redistributed at constant volume,
      eps_ax + 2 beta eps_v / 3, eps_rad - beta eps_v / 3 (strain columns written);
    - step (outside the library): an extra shrinkage of 0.012 in density switched on smoothly
      (width 8 K) at 1150 K, as a reaction or a phase change would.
  Every integral here is a fine trapezoid (20 000 points per run) on the analytic schedule,
  independent of the fitter's quadrature on the 80 measured temperatures.
* Ground truth of each data set: ``hidden_<case>/truth.json`` (the fitter never reads it).
"""
from __future__ import annotations

import argparse
import csv
import json
import pathlib
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))

R_GAS = 8.314462618
T_REF_K = 1323.0
LOG_DELTA_REF = float(np.log(3.0e-27))
Q_B = 105e3
NOISE_DENSITY = 0.002
NOISE_STRAIN = 0.0007
N_TIMES = 80
N_FINE = 20000
DATA_SEEDS, DATA_N, DATA_STEP = (5001, 5002), 120, 0.03
STOP_DENSITY = 0.94
ENGINE_FILE = HERE / "hidden_engine_master.json"
GROWTH_FILE = HERE / "hidden_engine_growth.json"

SCHEDULES = {
    "ramp5": dict(T_start_K=773.0, segments=[{"ramp_K_per_min": 5.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
    "ramp20": dict(T_start_K=773.0, segments=[{"ramp_K_per_min": 20.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
    "ramp10_hold1273": dict(T_start_K=773.0, segments=[{"ramp_K_per_min": 10.0, "to_K": 1273.0}, {"hold_s": 7200.0}]),
}

# hidden effects: name -> (library parameters, noise seed)
CASES = {
    "null": dict(effects={}, seeds=(101, 102, 103, 104, 105)),
    "temperature_lag": dict(effects={"temperature_lag": {"tau": 240.0}}, seeds=(111,)),
    "thermal_expansion": dict(effects={"thermal_expansion": {"alpha": 1.7e-5}}, seeds=(121,)),
    "second_mechanism": dict(effects={"second_mechanism": {"delta2_ratio": 0.5, "Q_2": 200e3}}, seeds=(131,)),
    "grain_growth": dict(effects={"grain_growth": {"k_g_ref": 4e-4, "Q_g": 200e3}}, seeds=(141,)),
    "trapped_gas": dict(effects={}, seeds=(151,), engine_gas=True),  # the engine carries it (gas_truth)
    "anisotropy": dict(effects={"anisotropy": {"beta": 0.12}}, seeds=(161,), strains=True),
    "lag_and_grain_growth": dict(effects={"temperature_lag": {"tau": 240.0},
                                          "grain_growth": {"k_g_ref": 4e-4, "Q_g": 200e3}}, seeds=(171,)),
    "step": dict(effects={}, step=dict(T_K=1150.0, width_K=8.0, height=0.012), seeds=(181,)),
}
GRAIN_GROWTH_EXPONENT = 3.0  # m of G^m - G0^m = k_g t
ENGINE_CASES = ("grain_growth", "lag_and_grain_growth")  # made by DEM runs carrying the effect (run_engine_growth)
N_STORED = 800  # time points stored per engine run (linear interpolation in between)


POWDER = dict(kind="lognormal", quantity="diameter", median_um=35.0, sigma=0.12, truncate_um=[25.0, 50.0])


def sample_meta() -> dict:
    """The sample description the fitter reads (no seed, no N: those are the fitter's choice)."""
    return dict(sample="hidden", material="Cu", size_distribution=POWDER, initial_relative_density=0.64,
                formers=None, density_uncertainty=NOISE_DENSITY)


def _run_engine(meta, seeds, n, step):
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.core.params import make_params
    from jaxsinter.core.schedule import isothermal
    from jaxsinter.run.control import StopCondition
    from jaxsinter.run.simulate import simulate_batch

    from fitting.model import MasterCurve
    from fitting.production import packing_for_sample

    packs = [packing_for_sample(meta, s, n) for s in seeds]
    params = make_params(gamma_s=1.72, log_delta_ref=np.log(1e-27), Q_b=1e5, psi_rad=np.deg2rad(146.0), eta=0.01,
                         T_ref_K=T_REF_K)
    t0 = time.time()
    res = simulate_batch(packs, [params] * len(packs), [isothermal(T_REF_K, 1e12)] * len(packs),
                         stop=StopCondition(density=STOP_DENSITY),
                         options=StepOptions(neck_bending=True, max_delta_fraction=step))
    wall = time.time() - t0
    out = []
    for s, pk, r in zip(seeds, packs, res):
        info = dict(sample="hidden", seed=int(s), n_particles=int(pk.n), rho0=float(pk.relative_density),
                    n_steps=int(r.n_steps), max_delta_fraction=step, neck_bending=True, wall_s_batch=wall)
        out.append(MasterCurve.from_observables(r.observables, info, n_grid=600).to_json())
        print(f"engine seed {s} N={pk.n}: {r.n_steps} steps, rho_end {float(r.observables['relative_density'][-1]):.4f}, "
              f"{wall:.0f} s", flush=True)
    return out


def run_engine():
    """Simulate and store the data's engine curves."""
    ENGINE_FILE.write_text(json.dumps(dict(masters=_run_engine(sample_meta(), list(DATA_SEEDS), DATA_N, DATA_STEP))))


def load_masters(path):
    """The data's engine curves; an error unless they were made with DATA_SEEDS, DATA_N, DATA_STEP
    and STOP_DENSITY (rerun with --engine after changing them)."""
    from fitting.model import MasterCurve

    curves = [MasterCurve.from_json(m) for m in json.loads(pathlib.Path(path).read_text())["masters"]]
    got = [(c.info.get("seed"), c.info.get("n_particles"), c.info.get("max_delta_fraction"),
            c.info.get("neck_bending")) for c in curves]
    want = [(s, DATA_N, DATA_STEP, True) for s in DATA_SEEDS]
    if got != want or any(abs(c.relative_density[-1] - STOP_DENSITY) > 0.005 for c in curves):
        raise RuntimeError(f"{path} holds engine curves made with (seed, N, step, neck bending) {got}, stop "
                           f"{[round(c.relative_density[-1], 3) for c in curves]}; make_hidden.py asks for {want}, "
                           f"stop {STOP_DENSITY}: rerun with --engine")
    return curves


def _sample_schedule(name, tau_s: float):
    """The schedule the sample itself follows, T - tau dT/dt (K): the thermocouple's breakpoints
    shifted by -tau times each segment's slope, a jump at each slope change (1 ms wide)."""
    from jaxsinter.core.schedule import Schedule

    sched = _schedule(name)
    t, T = sched.times_s, sched.temperatures_K
    slopes = np.diff(T) / np.diff(t)
    times, temps = [], []
    for k, sl in enumerate(slopes):
        start = t[k] + (1e-3 if k > 0 and slopes[k - 1] != sl else 0.0)
        times += [start, t[k + 1]]
        temps += [T[k] - tau_s * sl, T[k + 1] - tau_s * sl]
    keep = np.concatenate([[True], np.diff(times) > 0])
    return Schedule(np.array(times)[keep], np.array(temps)[keep])


def _growth_settings(case: str) -> dict:
    eff = CASES[case]["effects"]
    g = eff["grain_growth"]
    return dict(case=case, seeds=list(DATA_SEEDS), n_particles=DATA_N, max_delta_fraction=DATA_STEP,
                log_delta_ref=LOG_DELTA_REF, Q_b=Q_B, T_ref_K=T_REF_K, k_g_ref=g["k_g_ref"], Q_g=g["Q_g"],
                tau_s=eff.get("temperature_lag", {}).get("tau", 0.0), grain_growth_exponent=GRAIN_GROWTH_EXPONENT)


def run_engine_growth():
    """DEM runs carrying grain growth: every ENGINE_CASES case x schedule x data seed (minutes)."""
    from jaxsinter.core import grain_growth
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.core.params import make_params
    from jaxsinter.run.control import CellControl, StopCondition
    from jaxsinter.run.simulate import simulate

    from fitting.production import packing_for_sample

    packs = {s: packing_for_sample(sample_meta(), s, DATA_N) for s in DATA_SEEDS}
    assert grain_growth.EXPONENT == GRAIN_GROWTH_EXPONENT
    out = []
    for case in ENGINE_CASES:
        st = _growth_settings(case)
        params = make_params(gamma_s=1.72, log_delta_ref=LOG_DELTA_REF, Q_b=Q_B, psi_rad=np.deg2rad(146.0), eta=0.01,
                             T_ref_K=T_REF_K, grain=grain_growth.make_grain_growth(st["k_g_ref"], st["Q_g"]))
        for name in SCHEDULES:
            sched = _sample_schedule(name, st["tau_s"])
            runs = []
            for seed in DATA_SEEDS:
                t0 = time.time()
                r = simulate(packs[seed], params, sched, CellControl.free(), StopCondition(time_s=sched.duration_s),
                             StepOptions(neck_bending=True, max_delta_fraction=DATA_STEP))
                o = r.observables
                t = np.linspace(0.0, sched.duration_s, N_STORED)
                runs.append(dict(seed=int(seed), n_steps=int(r.n_steps), wall_s=time.time() - t0,
                                 rho0=float(packs[seed].relative_density),
                                 relative_density=np.interp(t, o["time_s"], o["relative_density"]).tolist(),
                                 grain_size_ratio=np.interp(t, o["time_s"], o["grain_size_ratio"]).tolist()))
                print(f"engine growth {case} {name} seed {seed}: {r.n_steps} steps, rho_end "
                      f"{o['relative_density'][-1]:.4f}, G/G0 {o['grain_size_ratio'][-1]:.3f}, {time.time() - t0:.0f} s",
                      flush=True)
            out.append(dict(settings=st, schedule=name, time_s=t.tolist(), runs=runs))
    GROWTH_FILE.write_text(json.dumps(dict(curves=out)))


def growth_curve(case: str, name: str) -> dict:
    """Noise-free data of an ENGINE_CASES case on schedule ``name``: the thermocouple temperature and
    the mean density of the data's engine runs; an error unless made with this file's settings."""
    if not GROWTH_FILE.is_file():
        raise RuntimeError(f"{GROWTH_FILE} missing: rerun with --engine-growth")
    want = _growth_settings(case)
    for c in json.loads(GROWTH_FILE.read_text())["curves"]:
        if c["settings"]["case"] == case and c["schedule"] == name:
            if c["settings"] != want:
                raise RuntimeError(f"{GROWTH_FILE.name} holds {case}/{name} made with {c['settings']}; make_hidden.py "
                                   f"asks for {want}: rerun with --engine-growth")
            t = np.asarray(c["time_s"])
            rho = np.mean([r["relative_density"] for r in c["runs"]], axis=0)
            return dict(time_s=t, temperature_K=np.asarray(_schedule(name).temperature(t)), relative_density=rho)
    raise RuntimeError(f"{GROWTH_FILE.name} has no {case}/{name}: rerun with --engine-growth")


def _schedule(name):
    from jaxsinter.core.schedule import from_segments

    spec = SCHEDULES[name]
    return from_segments(spec["T_start_K"], spec["segments"])


def _arrh(Q, T):
    return np.exp(-Q / R_GAS * (1.0 / T - 1.0 / T_REF_K))


def true_curve(master, sched, effects: dict, step: dict | None = None, with_strains=False):
    """Noise-free observation on a fine grid of the analytic schedule (Heun's method on
    (Theta, s) with N_FINE points; numpy, independent of the fitter's quadrature)."""
    t = np.linspace(0.0, sched.duration_s, N_FINE)
    T = np.asarray(sched.temperature(t))
    seg = np.searchsorted(sched.times_s, t, side="right") - 1  # exact piecewise-constant dT/dt
    seg = np.clip(seg, 0, sched.times_s.size - 2)
    slope = (np.diff(sched.temperatures_K) / np.diff(sched.times_s))[seg]
    Ts = T - effects.get("temperature_lag", {}).get("tau", 0.0) * slope
    rate = np.exp(LOG_DELTA_REF) * (T_REF_K / Ts) * _arrh(Q_B, Ts)
    if "second_mechanism" in effects:
        e = effects["second_mechanism"]
        rate = rate * (1.0 + e["delta2_ratio"] * _arrh(e["Q_2"] - Q_B, Ts))
    if "grain_growth" in effects:  # s = (G/G0)^3 - 1 = int k_g dt (trapezoid); rates x (G0/G)^4
        e = effects["grain_growth"]
        kg = e["k_g_ref"] * _arrh(e["Q_g"], Ts)
        s = np.concatenate([[0.0], np.cumsum(0.5 * (kg[1:] + kg[:-1]) * np.diff(t))])
        rate = rate * (1.0 + s) ** (-4.0 / GRAIN_GROWTH_EXPONENT)
    lt, rho_m = master.log_theta, master.relative_density

    def rho_of(th):
        return np.interp(np.log(np.maximum(th, 1e-300)), lt, rho_m, left=master.rho0)

    th = np.zeros_like(t)
    for i in range(t.size - 1):  # Heun on dTheta/dt = rate(t) (trapped gas: in the engine master)
        h = t[i + 1] - t[i]
        th[i + 1] = th[i] + 0.5 * h * (rate[i] + rate[i + 1])
    if th.max() > np.exp(lt[-1]):
        raise RuntimeError(f"Theta {th.max():.3g} beyond the engine curve ({np.exp(lt[-1]):.3g}); extend STOP_DENSITY")
    rho = rho_of(th)
    out = dict(time_s=t, temperature_K=T, relative_density=rho)
    if with_strains:
        ax = np.interp(np.log(np.maximum(th, 1e-300)), lt, master.strain_axial, left=0.0)
        rad = np.interp(np.log(np.maximum(th, 1e-300)), lt, master.strain_radial, left=0.0)
        if "anisotropy" in effects:
            b, ev = effects["anisotropy"]["beta"], ax + 2 * rad
            ax, rad = ax + 2 * b * ev / 3, rad - b * ev / 3
        out.update(strain_axial=ax, strain_radial=rad)
    if "thermal_expansion" in effects:
        a = effects["thermal_expansion"]["alpha"] * (T - T[0])
        out["relative_density"] = out["relative_density"] / (1 + a) ** 3
        if with_strains:
            out["strain_axial"], out["strain_radial"] = out["strain_axial"] + a, out["strain_radial"] + a
    if step:
        Tmax = np.maximum.accumulate(T)
        out["relative_density"] = out["relative_density"] + step["height"] * 0.5 * (
            1 + np.tanh((Tmax - step["T_K"]) / step["width_K"]))
    return out


def write_case(case: str, seed: int, master, out_dir: pathlib.Path):
    spec = CASES[case]
    strains = bool(spec.get("strains"))
    rng = np.random.default_rng(seed)
    out_dir.mkdir(parents=True, exist_ok=True)
    meta = sample_meta()
    meta.update(sample=out_dir.name, description=f"hidden-effect data ({case}); generated by make_hidden.py",
                runs=[])
    if strains:
        meta["strain_uncertainty"] = NOISE_STRAIN
    for name in SCHEDULES:
        if case in ENGINE_CASES:
            fine = growth_curve(case, name)
        else:
            fine = true_curve(master, _schedule(name), spec["effects"], spec.get("step"), strains)
        t = np.linspace(0.0, fine["time_s"][-1], N_TIMES)
        cols = {k: np.interp(t, fine["time_s"], v) for k, v in fine.items()}
        cols["relative_density"] = cols["relative_density"] + rng.normal(0, NOISE_DENSITY, t.size)
        keys = ["time_s", "temperature_K", "relative_density"]
        if strains:
            for k in ("strain_axial", "strain_radial"):
                cols[k] = cols[k] + rng.normal(0, NOISE_STRAIN, t.size)
            keys += ["strain_axial", "strain_radial"]
        fname = f"{name}.csv"
        with open(out_dir / fname, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(keys)
            for i in range(t.size):
                w.writerow([f"{cols['time_s'][i]:.2f}", f"{cols['temperature_K'][i]:.3f}"]
                           + [f"{cols[k][i]:.6f}" for k in keys[2:]])
        meta["runs"].append(dict(name=name, csv=fname, schedule=SCHEDULES[name]))
    (out_dir / "sample.json").write_text(json.dumps(meta, indent=1))
    (out_dir / "truth.json").write_text(json.dumps(dict(
        case=case, effects=spec["effects"], step=spec.get("step"), log_delta_ref=LOG_DELTA_REF, Q_b_J_per_mol=Q_B,
        T_ref_K=T_REF_K, noise_seed=seed, noise_sigma_density=NOISE_DENSITY, packing_seeds=list(DATA_SEEDS),
        n_particles=DATA_N, max_delta_fraction=DATA_STEP, grain_growth_exponent=GRAIN_GROWTH_EXPONENT), indent=1))
    (out_dir / "discover.toml").write_text(DISCOVER_TOML)


DISCOVER_TOML = """# `fitting discover` on this hidden-effect data set (a `fitting calibrate` configuration).
[data]
sample = "sample.json"

[model]
T_ref_K = 1323.0
fit = ["log_delta_ref", "Q_b"]

[initial]
delta_ref_m6_per_J_s = 2.37e-28
Q_b_kJ_per_mol = 85.0

[simulation]
seeds = [11, 12, 13, 14, 15, 16]  # the fitter's own packing realisations (not the data's)
n_particles = 80            # the fitter's N (the data: 2 x 120)
stop_density = 0.94
# cache_dir unset: fitting.production's keyed cache ($JAXSINTER_FITTING_CACHE), shared by the tests

[discover]
"""


def data_master():
    """The data's engine curve: the mean of its two N = 120 realisations (a 240-particle sample)."""
    from fitting.model import MasterCurve

    return MasterCurve.mean(load_masters(ENGINE_FILE))


# ---- trapped gas: the engine carries it (module docstring) ----------------------------------
GAS_FILE = HERE / "hidden_engine_master_gas.json"
GAS_CLOSURE_DENSITY = 0.76
GAS_CLOSURE_PRESSURE_PA = 3.27e5  # 0.9 x the data runs' Sigma_s at closure (3.64e5 Pa, module docstring)
GAS_STOP_TIME_S = 4.0e4  # engine time at 1323 K, Delta_ref 1e-27: Theta 4e-23 m^6/J
GAS_THETA_DATA_S = 1.7e4  # engine time of the data's largest Theta (1.69e-23 m^6/J, ramp10_hold1273)


def _gas_setup(meta, seeds, n, step):
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.core.params import make_params
    from jaxsinter.core.schedule import isothermal

    from fitting.production import packing_for_sample

    packs = [packing_for_sample(meta, s, n) for s in seeds]
    params = make_params(gamma_s=1.72, log_delta_ref=np.log(1e-27), Q_b=1e5, psi_rad=np.deg2rad(146.0), eta=0.01,
                         T_ref_K=T_REF_K)
    # chunk ends every 50 steps: the states along the gas path whose Sigma_s gas_truth needs
    return packs, params, isothermal(T_REF_K, 1e12), StepOptions(neck_bending=True, max_delta_fraction=step,
                                                                  chunk_steps=50)


def _run_engine_gas(meta, seeds, n, step):
    """One engine run per seed with trapped gas, isothermal, stopped by time: (MasterCurve json
    per seed, [(Theta, rho, Sigma_s)] per seed at the chunk ends with the pores closed and Theta
    within the data's range (GAS_THETA_DATA_S x 1e-27))."""
    from jaxsinter.run.control import CellControl, StopCondition
    from jaxsinter.run.simulate import simulate_batch
    from jaxsinter.run.sintering_stress import sintering_stress

    from fitting.model import MasterCurve

    packs, params, sched, opt = _gas_setup(meta, seeds, n, step)
    cell = CellControl(gas_closure_density=GAS_CLOSURE_DENSITY, gas_closure_pressure_Pa=GAS_CLOSURE_PRESSURE_PA)
    ends = [[] for _ in seeds]

    def keep(b, rows, state, keys):
        rho, tt = float(rows["relative_density"][-1]), float(rows["time_s"][-1])
        if rho > GAS_CLOSURE_DENSITY and tt <= GAS_THETA_DATA_S:
            ends[b].append((float(rows["theta"][-1]), rho, state, keys))

    t0 = time.time()
    res = simulate_batch(packs, [params] * len(packs), [sched] * len(packs), cell,
                         stop=StopCondition(time_s=GAS_STOP_TIME_S), options=opt, on_chunk=keep)
    wall = time.time() - t0
    out, path = [], []
    for b, (s, pk, r) in enumerate(zip(seeds, packs, res)):
        o = r.observables
        info = dict(sample="hidden", seed=int(s), n_particles=int(pk.n), rho0=float(pk.relative_density),
                    n_steps=int(r.n_steps), max_delta_fraction=step, neck_bending=True, wall_s_batch=wall,
                    gas_closure_density=GAS_CLOSURE_DENSITY, gas_closure_pressure_Pa=GAS_CLOSURE_PRESSURE_PA,
                    stop_time_s=GAS_STOP_TIME_S, end_time_s=float(o["time_s"][-1]))
        out.append(MasterCurve.from_observables(o, info, n_grid=600).to_json())
        sig = list(sintering_stress([pk] * len(ends[b]), params, sched, [e[2] for e in ends[b]], [e[3] for e in ends[b]], opt))
        path.append([[e[0], e[1], v] for e, v in zip(ends[b], sig)])
        print(f"engine (gas) seed {s} N={pk.n}: {r.n_steps} steps, rho_end {float(o['relative_density'][-1]):.4f}, "
              f"{wall:.0f} s; Sigma_s on the gas path {[round(v / 1e3, 1) for v in sig]} kPa", flush=True)
    return out, path


def _closure_sintering_stress(meta, seeds, n, step):
    """Sigma_s (Pa) of each seed's gas-free run at the closure density (the run to
    GAS_CLOSURE_DENSITY, then :func:`jaxsinter.run.sintering_stress.sintering_stress` from its exact state)."""
    from jaxsinter.run.control import StopCondition
    from jaxsinter.run.simulate import simulate_batch
    from jaxsinter.run.sintering_stress import sintering_stress

    packs, params, sched, opt = _gas_setup(meta, seeds, n, step)
    res = simulate_batch(packs, [params] * len(packs), [sched] * len(packs),
                         stop=StopCondition(density=GAS_CLOSURE_DENSITY), options=opt)
    out = list(sintering_stress(packs, params, sched, [r.final_state for r in res], [r.ever_contact_keys for r in res], opt))
    for s, v, r in zip(seeds, out, res):
        print(f"seed {s}: Sigma_s {v:.4g} Pa at rho {float(r.observables['relative_density'][-1]):.5f}", flush=True)
    return out


def run_engine_gas():
    """Simulate and store the data's engine curves with trapped gas, the Sigma_s along them and
    the gas-free Sigma_s at closure."""
    masters, path = _run_engine_gas(sample_meta(), list(DATA_SEEDS), DATA_N, DATA_STEP)
    sigma = _closure_sintering_stress(sample_meta(), list(DATA_SEEDS), DATA_N, DATA_STEP)
    GAS_FILE.write_text(json.dumps(dict(masters=masters, sigma_s_closure_Pa=sigma, sigma_s_gas_path=path)))


def load_masters_gas(path):
    """The data's engine curves with gas; an error unless made with DATA_SEEDS, DATA_N, DATA_STEP,
    neck bending, the GAS_* constants and run to GAS_STOP_TIME_S (rerun with --engine-gas)."""
    from fitting.model import MasterCurve

    curves = [MasterCurve.from_json(m) for m in json.loads(pathlib.Path(path).read_text())["masters"]]
    keys = ("seed", "n_particles", "max_delta_fraction", "neck_bending", "gas_closure_density",
            "gas_closure_pressure_Pa", "stop_time_s")
    got = [tuple(c.info.get(k) for k in keys) for c in curves]
    want = [(s, DATA_N, DATA_STEP, True, GAS_CLOSURE_DENSITY, GAS_CLOSURE_PRESSURE_PA, GAS_STOP_TIME_S)
            for s in DATA_SEEDS]
    if got != want or any(abs(c.info.get("end_time_s", 0.0) - GAS_STOP_TIME_S) > 1e-6 * GAS_STOP_TIME_S
                          for c in curves):
        raise RuntimeError(f"{path} holds engine curves made with {keys} = {got}; make_hidden.py asks for {want}, "
                           f"run to {GAS_STOP_TIME_S} s: rerun with --engine-gas")
    return curves


def gas_master(curves):
    """The data's gas curve: the mean of its two realisations (as :func:`data_master`)."""
    from fitting.model import MasterCurve

    return MasterCurve.mean(curves)


def gas_truth(curves, sigma_s_closure_Pa, sigma_s_gas_path) -> dict:
    """The trapped-gas truths of the data (densities 1, stresses Pa).

    The fitter's factor (fitting/effects.py) holds Sigma_s constant from closure; on the engine's
    gas path it is not (it falls behind, docs/physics.md 7.1), so its truth in the fitter's terms
    is the constant that densifies alike over the data's closed-pore range: with the rate
    r0 (1 - p_gas/Sigma_s(Theta)) and r0, p_gas ~ constant over the short range, the density
    gained is that of 1/Sigma_eff = the Theta-mean of 1/Sigma_s (from closure, Sigma_s(rho_c), to
    the data's largest Theta; the mean over the two runs). rho_inf: Boyle's p_gas reaches
    Sigma_eff, x(rho_inf) = x(rho_c) Sigma_eff/p_c, x = rho/(1 - rho). Also recorded: rho_inf
    from Sigma_s(rho_c) alone (the upper end), the maximum of the mean engine curve (where the
    gas run stops densifying: the lower end) and its density at the end (it swells back)."""
    x_c = GAS_CLOSURE_DENSITY / (1.0 - GAS_CLOSURE_DENSITY)
    rho_of_x = lambda x: x / (1.0 + x)
    eff = []
    for c, s_c, path in zip(curves, sigma_s_closure_Pa, sigma_s_gas_path):
        th_c = float(np.exp(c.log_theta[np.argmax(c.relative_density > GAS_CLOSURE_DENSITY)]))  # closure
        th = np.array([th_c] + [q[0] for q in path])
        inv = np.array([1.0 / s_c] + [1.0 / q[2] for q in path])
        eff.append(1.0 / (np.sum(0.5 * (inv[1:] + inv[:-1]) * np.diff(th)) / (th[-1] - th[0])))
    s_eff = float(np.mean(eff))
    m = gas_master(curves)
    k = int(np.argmax(m.relative_density))
    return dict(rho_inf=rho_of_x(x_c * s_eff / GAS_CLOSURE_PRESSURE_PA), sigma_s_eff_Pa=s_eff,
                sigma_s_eff_per_run_Pa=[float(v) for v in eff],
                rho_inf_from_closure_sigma=rho_of_x(x_c * float(np.mean(sigma_s_closure_Pa)) / GAS_CLOSURE_PRESSURE_PA),
                plateau_density=float(m.relative_density[k]), plateau_theta=float(np.exp(m.log_theta[k])),
                end_density=float(m.relative_density[-1]), end_theta=float(np.exp(m.log_theta[-1])))


def write_gas_truth(out_dir: pathlib.Path, curves, sigma_s_closure_Pa, sigma_s_gas_path):
    """truth.json of the trapped-gas case: the fitter's parameters where they are truths of the
    data (rho_closure = the engine's rho_c; rho_inf_gap = rho_inf - rho_c, :func:`gas_truth`),
    the engine's p_c and what the engine curve shows."""
    truth = json.loads((out_dir / "truth.json").read_text())
    g = gas_truth(curves, sigma_s_closure_Pa, sigma_s_gas_path)
    truth["effects"] = {"trapped_gas": {"rho_closure": GAS_CLOSURE_DENSITY,
                                        "rho_inf_gap": round(g["rho_inf"] - GAS_CLOSURE_DENSITY, 5)}}
    rounded = {k: (round(v, 5) if isinstance(v, float) and v > 1e-3 and "Pa" not in k else v) for k, v in g.items()}
    truth["engine_gas"] = dict(
        gas_closure_density=GAS_CLOSURE_DENSITY, gas_closure_pressure_Pa=GAS_CLOSURE_PRESSURE_PA,
        stop_time_s=GAS_STOP_TIME_S, sigma_s_closure_Pa=[round(v, 1) for v in sigma_s_closure_Pa], **rounded,
        note="rho_inf in the fitter's terms (Sigma_s constant from closure): x(rho_inf) = x(rho_c) Sigma_eff/p_c, "
             "x = rho/(1 - rho), 1/Sigma_eff the Theta-mean of 1/Sigma_s on the gas path over the data's "
             "closed-pore range (make_hidden.gas_truth); it lies between plateau_density (where the engine curve "
             "stops densifying) and rho_inf_from_closure_sigma; the curve swells back towards closure beyond the "
             "data's Theta (max 1.7e-23 m^6/J)")
    (out_dir / "truth.json").write_text(json.dumps(truth, indent=1))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--engine", action="store_true", help="rerun the engine (minutes) before writing the data")
    ap.add_argument("--engine-growth", action="store_true",
                    help="rerun the engine runs carrying grain growth (ENGINE_CASES; tens of minutes)")
    ap.add_argument("--engine-gas", action="store_true", help="rerun the engine with trapped gas (minutes)")
    ap.add_argument("--cases", nargs="+", choices=list(CASES), default=list(CASES), help="write only these cases")
    a = ap.parse_args(argv)
    if a.engine or not ENGINE_FILE.is_file():
        run_engine()
    if a.engine_growth or not GROWTH_FILE.is_file():
        run_engine_growth()
    if a.engine_gas or not GAS_FILE.is_file():
        run_engine_gas()
    master = data_master()
    gas_curves = load_masters_gas(GAS_FILE)
    gas_file = json.loads(GAS_FILE.read_text())
    for case, spec in CASES.items():
        if case not in a.cases:
            continue
        for seed in spec["seeds"]:
            d = HERE / (f"hidden_{case}" if len(spec["seeds"]) == 1 else f"hidden_{case}_s{seed}")
            write_case(case, seed, gas_master(gas_curves) if spec.get("engine_gas") else master, d)
            if spec.get("engine_gas"):
                write_gas_truth(d, gas_curves, gas_file["sigma_s_closure_Pa"], gas_file["sigma_s_gas_path"])
            print(f"wrote {d.name}/", flush=True)


if __name__ == "__main__":
    if "--engine-only" in sys.argv:
        run_engine()
    elif "--engine-gas-only" in sys.argv:
        run_engine_gas()
    else:
        main()
