"""Benchmark of the calibration side: ``run() -> dict``.

1. Calibration cost. With the Theta-surrogate a calibration needs one engine run per packing
   seed (k simulations, default 3), whatever the number of optimiser iterations; the fit itself
   is milliseconds per Jacobian. The engine run is measured here at small N (CPU budget) and
   extrapolated to N = 2000 assuming cost/step ~ N (contacts ~ N, CG iterations ~ constant) and
   a step count independent of N (geometric step control).
2. Forward- vs reverse-mode derivative through the engine: a pure-JAX loop of chunks
   (``engine.make_chunk`` on a fixed neighbour list, tiny N, a few hundred steps), derivative of
   the final density w.r.t. ln Delta_ref (well-posed: geometric steps advance Theta exactly; the
   derivatives w.r.t. path-changing parameters such as eta can blow up at contact formation and
   are not benchmarked): forward = ``jax.jvp``, reverse = ``jax.grad`` with ``jax.checkpoint``
   around each chunk, and reverse without checkpointing (memory comparison), all checked against
   central differences of the same loop (``value`` mode at ln Delta_ref +- h). Each mode runs in
   its own subprocess; peak memory = VmHWM of /proc/self/status (resident high-water mark,
   includes XLA's buffers) minus the value after setup.
3. The bundled calibration as ``fitting demo`` runs it (its N and seeds), from an empty cache:
   packing, engine and fit time.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np


def _vmhwm_mb() -> float:
    with open("/proc/self/status") as f:
        for line in f:
            if line.startswith("VmHWM:"):
                return float(line.split()[1]) / 1024.0
    return float("nan")


def _setup(n: int, seed: int = 3, chunk_steps: int = 50, t_end_s: float = 3.0):
    # density at a FIXED time (t_end): after a fixed number of geometric steps the configuration
    # does not depend on Delta_ref at all (only the time does), so its derivative would be 0
    import jax
    import jax.numpy as jnp
    from jax_md import partition, space

    from jaxsinter.core import engine, rate_problem
    from jaxsinter.packing.generate import generate_packing
    from jaxsinter.core.params import COPPER, make_params
    from jaxsinter.core.size_distribution import SizeDistribution

    pk = generate_packing(SizeDistribution.uniform(25.0, 35.0), n=n, relative_density=0.64, seed=seed)
    dt = jnp.float64
    H0 = jnp.asarray(pk.cell_m)
    disp, _ = space.periodic_general(H0, fractional_coordinates=True)
    rmax = float(pk.radii_m.max())
    r_c = 2 * rmax * (1 + 1e-6)
    skin = 0.6 * float(pk.radii_m.mean())  # generous: a fixed list for the whole (short) run
    nf = partition.neighbor_list(disp, H0, r_cutoff=r_c + 0.0, dr_threshold=skin, fractional_coordinates=True,
                                 format=partition.OrderedSparse, capacity_multiplier=1.5)
    s0 = jnp.asarray(pk.fractional_positions())
    nb = nf.allocate(s0, box=H0)
    idx = nb.idx
    state = engine.State(s0, H0, jnp.asarray(0.0, dt), jnp.asarray(0.0, dt))
    aux = engine.initial_aux(state, idx.shape[1], dt, False)
    T = 1323.0
    data = engine.RunData(radii=jnp.asarray(pk.radii_m), materials=jnp.asarray(pk.materials),
                          sched_t=jnp.asarray([0.0, 1e9]), sched_T=jnp.asarray([T, T]), t_end=jnp.asarray(t_end_s),
                          rho_stop=jnp.asarray(2.0), free_mask=jnp.ones(6), sigma_ext=jnp.zeros(6),
                          strain_rate=jnp.zeros((2, 6)), strain_rate_t=jnp.asarray([0.0, 1e9]), H0=H0, r_contact=jnp.asarray(r_c), skin=jnp.asarray(skin),
                          opened_outside=jnp.asarray(0, jnp.int32))
    params = make_params(gamma_s=COPPER.gamma_s, log_delta_ref=np.log(6e-27), Q_b=COPPER.Q_b,
                         psi_rad=np.deg2rad(COPPER.psi_deg), eta=0.01, T_ref_K=T)
    chunk = engine.make_chunk(engine.StepOptions(chunk_steps=chunk_steps, rotations=False, cg_tol=1e-11))
    return jax, jnp, engine, pk, state, aux, data, rate_problem.PairList(idx), params, chunk


def _gradient_worker(mode: str, n: int, n_chunks: int, chunk_steps: int) -> dict:
    """Run in a fresh process: gradient of the final density by ``mode``; prints one JSON line."""
    import jax

    jax.config.update("jax_enable_x64", True)
    jax_, jnp, engine, pk, state, aux, data, pairs, params, chunk = _setup(n, chunk_steps=chunk_steps)
    def set_logd(v):
        return params._replace(pair=params.pair._replace(log_delta_ref=jnp.full_like(params.pair.log_delta_ref, v)))

    v0 = float(params.pair.log_delta_ref[0, 0])

    def make_loss(ckpt: bool):
        ch = jax.checkpoint(chunk) if ckpt else chunk

        def loss(v):
            p = set_logd(v)

            def body(carry, _):
                st, ax = carry
                st, ax, rec = ch(st, ax, p, data, pairs)
                return (st, ax), rec["valid"].sum()

            (st, ax), nvalid = jax.lax.scan(body, (state, aux), None, length=n_chunks)
            return engine.relative_density(st.H, data.radii), (nvalid.sum(), ax.frozen)

        return loss

    base = _vmhwm_mb()
    h = 1e-3
    if mode == "forward":
        loss = make_loss(False)
        f = jax.jit(lambda v: jax.jvp(lambda x: loss(x)[0], (v,), (jnp.ones_like(v),))[1])
    elif mode in ("reverse_checkpoint", "reverse"):
        loss = make_loss(mode == "reverse_checkpoint")
        f = jax.jit(jax.grad(lambda v: loss(v)[0]))
    elif mode == "value":  # central difference (two primal runs)
        loss = make_loss(False)
        lv = jax.jit(lambda v: loss(v)[0])
        f = lambda v: (lv(v + h) - lv(v - h)) / (2 * h)
    else:
        raise ValueError(mode)
    aux_f = jax.jit(lambda v: make_loss(False)(v)[1])
    x0 = jnp.asarray(v0)
    t0 = time.perf_counter()
    g = float(f(x0))
    t1 = time.perf_counter()
    g2 = float(f(x0 + 1e-12))
    t2 = time.perf_counter()
    peak = _vmhwm_mb()
    nvalid, frozen = aux_f(x0)
    out = dict(mode=mode, n=int(pk.n), steps=int(nvalid), frozen=bool(frozen), first_call_s=t1 - t0,
               second_call_s=t2 - t1, peak_rss_mb=peak, rss_after_setup_mb=base,
               peak_increase_mb=peak - base, result=g, result_repeat=g2)
    print("BENCH_JSON " + json.dumps(out), flush=True)
    return out


def gradient_modes(n: int = 40, n_chunks: int = 6, chunk_steps: int = 50, timeout_s: int = 900) -> dict:
    """Forward vs reverse gradient cost/memory, one subprocess per mode."""
    out = {}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for mode in ("value", "forward", "reverse_checkpoint", "reverse"):
        code = (f"import sys; sys.path.insert(0, {root!r}); from fitting.bench import _gradient_worker; "
                f"_gradient_worker({mode!r}, {n}, {n_chunks}, {chunk_steps})")
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s)
        line = [ln for ln in p.stdout.splitlines() if ln.startswith("BENCH_JSON ")]
        out[mode] = json.loads(line[-1][11:]) if line else dict(error=p.stderr[-2000:])
    fd = out.get("value", {}).get("result")
    for m in ("forward", "reverse_checkpoint", "reverse"):
        if fd is not None and "result" in out.get(m, {}):
            out[m]["rel_diff_vs_central_difference"] = abs(out[m]["result"] / fd - 1) if fd else float("nan")
    f, r = out.get("forward", {}), out.get("reverse_checkpoint", {})
    if "result" in f and "result" in r:
        out["forward_vs_reverse_rel_diff"] = abs(f["result"] / r["result"] - 1) if r["result"] else float("nan")
    out["derivative"] = "d(final relative density)/d(ln Delta_ref); value = central difference, h = 1e-3"
    return out


def calibration_cost(n_values=(100, 200), stop_density: float = 0.80, n_extrapolate: int = 2000) -> dict:
    """Engine cost of one master-curve run at small N, extrapolated to ``n_extrapolate``."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from . import model as mdl

    meta = dict(sample="bench", size_distribution=dict(kind="lognormal", quantity="diameter", median_um=35.0,
                                                       sigma=0.35, truncate_um=[15.0, 63.0]),
                n_particles=100, initial_relative_density=0.64, formers=None)
    rows = []
    for n in n_values:
        st = mdl.EngineSettings(n_particles=int(n), stop_density=stop_density, cache_dir="")
        t0 = time.time()
        m = mdl.simulate_master_curves(dict(meta, n_particles=int(n)), [1], st, log=None)[0]
        wall = time.time() - t0
        steps = int(m.info["n_steps"])
        rows.append(dict(n=int(n), steps=steps, wall_s=wall, packing_s=m.info["packing_s"],
                         ms_per_step=1e3 * (wall - m.info["packing_s"]) / max(steps, 1)))
    # cost per step ~ a + b N (fit on the measured points; includes compilation, which is O(1))
    ns = np.array([r["n"] for r in rows], float)
    ms = np.array([r["ms_per_step"] for r in rows])
    b, a = np.polyfit(ns, ms, 1) if len(ns) > 1 else (ms[0] / ns[0], 0.0)
    ms_big = a + b * n_extrapolate
    steps_big = float(np.mean([r["steps"] for r in rows]))
    return dict(measured=rows, stop_density=stop_density,
                extrapolated=dict(n=n_extrapolate, ms_per_step=float(ms_big), steps=steps_big,
                                  wall_per_simulation_s=float(ms_big * steps_big / 1e3),
                                  note="linear in N per step, step count as measured (geometric step control); "
                                       "excludes packing generation"),
                simulations_per_calibration=dict(theta_surrogate="k (one per packing seed; default 3)",
                                                 engine_gauss_newton="(LM evaluations) x (runs batched in one call), "
                                                                     "each with k tangent directions"))


def bundled_calibration_cost() -> dict:
    """One calibration as ``fitting demo`` runs it (data_synthetic/calibrate.toml: the fitter's N
    and seeds) from an empty temporary cache, split into packing, engine runs and fit (s)."""
    import tempfile

    import jax

    jax.config.update("jax_enable_x64", True)
    from . import calibrate as cal
    from .cli import DATA
    from .master_worker import worker_count

    cfg = cal.load_config(DATA / "calibrate.toml")
    with tempfile.TemporaryDirectory() as cache:
        cfg["simulation"]["cache_dir"] = cache
        t0 = time.time()
        res = cal.run_calibration(cfg, log=None)
        wall = time.time() - t0
    infos = [m.info for m in res.masters]
    simulate = float(res.timings["simulate_s"])
    return dict(n_particles=int(infos[0]["n_particles"]), seeds=[int(i["seed"]) for i in infos],
                steps=[int(i["n_steps"]) for i in infos], stop_density=float(infos[0]["stop_density"]),
                workers=worker_count(cal.engine_settings(cfg).workers, len(infos)),
                wall_s=wall, simulate_s=simulate, fit_s=wall - simulate,
                packing_s_per_seed=[float(i["packing_s"]) for i in infos],
                engine_s_per_seed=[float(i["wall_s"] - i["packing_s"]) for i in infos],
                note="simulate_s: wall of the master-curve runs (packing and engine, each seed in its own "
                     "worker process, `workers` at a time, with start-up and compilation); the per-seed "
                     "times are those of each worker; fit_s: everything after the simulations (surrogate "
                     "fits per seed, standard errors)")


def surrogate_fit_cost() -> dict:
    """Wall time of a Theta-surrogate multi-start fit (analytic master curve, 3 runs x 80 points)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsinter.core.schedule import from_segments, isothermal

    from . import calibrate as cal
    from . import model as mdl
    from .measured import MeasuredRun

    lt = np.linspace(np.log(1e-27), np.log(1e-21), 400)
    rho = 0.64 + 0.3 * (1 - np.exp(-((np.exp(lt) / 2e-23) ** (1 / 3))))
    m = mdl.MasterCurve(lt, rho, 0 * rho, 0 * rho, 0.64, {})
    truth = dict(log_delta_ref=np.log(6e-27), Q_b=105e3)
    runs = []
    rng = np.random.default_rng(0)
    for name, s in dict(a=from_segments(773.0, [{"ramp_K_per_min": 5.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
                        b=from_segments(773.0, [{"ramp_K_per_min": 20.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
                        c=isothermal(1323.0, 3600.0)).items():
        t = np.linspace(0, s.duration_s, 80)
        T = np.asarray(s.temperature(t))
        r = np.asarray(mdl.observe(m.arrays(), t, T, truth, 1323.0)["relative_density"]) + rng.normal(0, 0.002, 80)
        runs.append(MeasuredRun(name, t, T, r))
    t0 = time.time()
    f = cal.fit_master(runs, m, ("log_delta_ref", "Q_b"), dict(log_delta_ref=truth["log_delta_ref"] - 2.3,
                                                               Q_b=0.8 * 105e3), {}, 1323.0)
    t1 = time.time()
    f2 = cal.fit_master(runs, m, ("log_delta_ref", "Q_b"), dict(log_delta_ref=truth["log_delta_ref"] - 2.3,
                                                                Q_b=0.8 * 105e3), {}, 1323.0)
    t2 = time.time()
    return dict(first_fit_s=t1 - t0, fit_s_incl_recompile=t2 - t1, n_starts=len(f.starts),
                lm_evaluations=int(sum(s["lm"]["evaluations"] for s in f.starts)),
                recovered=dict(log_delta_ref_err=float(f.values["log_delta_ref"] - truth["log_delta_ref"]),
                               Q_b_rel_err=float(f.values["Q_b"] / 105e3 - 1)), _=f2.s2 > 0)


def discover_cost(case: str = "grain_growth", use_cache: bool = False, repeat_case: str | None = "null_s101") -> dict:
    """Wall time of one ``fitting discover`` on a three-schedule case of data_synthetic/
    (hidden_<case>: two ramps and a hold, 80 points each, the full candidate list), split into
    the master-curve simulation (the fitter's packings through fitting.production; without
    ``use_cache`` from an empty, temporary cache) and the fitting (base fit, detection, batched
    candidates and folds, probes, seed refits; the first call includes JAX's compilation, the
    second, on ``repeat_case`` with the same schedules, reuses it). CPU seconds of this process
    are reported with the wall times (on a shared machine wall time also counts other load)."""
    import tempfile

    import jax

    jax.config.update("jax_enable_x64", True)
    from .calibrate import load_config
    from .cli import DATA
    from .discover import discover
    from .discover_cli import fitter_masters
    from .measured import read_sample

    def clock():
        return time.time(), time.process_time()

    def since(c):
        return dict(wall_s=time.time() - c[0], cpu_s=time.process_time() - c[1])

    cfg = load_config(DATA / f"hidden_{case}" / "discover.toml")
    sample = read_sample(cfg["data"]["sample"])
    with tempfile.TemporaryDirectory() as tmp:
        if not use_cache:
            cfg["simulation"] = dict(cfg.get("simulation", {}), cache_dir=tmp)
        c = clock()
        masters = fitter_masters(cfg, sample.meta, log=None)
        sim = dict(since(c), n_seeds=len(masters), n_particles=masters[0].info.get("n_particles"),
                   steps=[m.info.get("n_steps") for m in masters], from_cache=use_cache)
    from .calibrate import initial_values

    out = dict(case=case, runs=[r.name for r in sample.runs], n_points=sum(r.n for r in sample.runs),
               simulation=sim)
    for key, name in (("fitting_first_call", case), ("fitting_warm", repeat_case)):
        if name is None:
            continue
        s = read_sample(DATA / f"hidden_{name}" / "sample.json")
        c = clock()
        rep = discover(list(s.runs), masters, float(cfg["model"]["T_ref_K"]), s.meta["density_uncertainty"],
                       initial_values(cfg), sigma_strain=s.meta.get("strain_uncertainty"), log=None)
        out[key] = dict(since(c), case=name, verdict=rep["verdict"], named=rep["named"],
                        n_candidates=len(rep["candidates"]))
    out["target"] = "fitting part < 60 s on 2 CPU cores (issue 13)"
    return out


def run(quick: bool = False) -> dict:
    """All benchmarks; ``quick`` uses smaller sizes (a smoke test)."""
    t0 = time.time()
    out = dict(surrogate_fit=surrogate_fit_cost())
    out["calibration_engine_cost"] = calibration_cost((60, 120) if quick else (100, 200),
                                                      0.72 if quick else 0.80)
    if not quick:
        out["bundled_calibration"] = bundled_calibration_cost()
    out["gradient_modes"] = gradient_modes(n=30 if quick else 40, n_chunks=4 if quick else 6,
                                           chunk_steps=25 if quick else 50)
    out["wall_s"] = time.time() - t0
    return out


BENCHMARKS = dict(calibration=lambda a: run(quick=a.quick), discover=lambda a: discover_cost(use_cache=a.cache))


def add_arguments(ap):
    ap.add_argument("which", nargs="?", default="calibration", choices=sorted(BENCHMARKS),
                    help="calibration (default) or discover")
    ap.add_argument("--json", help="write the results to this JSON file")
    ap.add_argument("--quick", action="store_true", help="calibration: smaller sizes (a smoke run)")
    ap.add_argument("--cache", action="store_true", help="discover: master curves from the fitting cache")


def main(args) -> dict:
    from jaxsinter.bench import machine

    text = json.dumps({"benchmark": args.which, "machine": machine(), **BENCHMARKS[args.which](args)}, indent=2,
                      default=float)
    print(text)
    if args.json:
        with open(args.json, "w") as f:
            f.write(text)
    return json.loads(text)


if __name__ == "__main__":
    import argparse

    ap = argparse.ArgumentParser(prog="python -m fitting.bench", description="calibration and discover benchmarks")
    add_arguments(ap)
    main(ap.parse_args())
