"""Engine benchmark (``python -m jaxsinter.bench engine``).

(a) wall time, cold (with compilation) and warm (same process), for the dp3D 400-particle copper
    packing from 0.6365 to 0.90 at 1100 C (no rotations, as in its dp3D input); and the same run
    through the command line from process start, with the compilation cache off, empty and filled
    (:func:`cli_rows`);
(b) cost per particle-step (ns) and per 0.01 of densification for N = 400, 3 200 and 25 600
    (the dp3D packing tiled 1x, 2x2x2 and 4x4x4: the same local structure at every size), from the
    green packing and from the packing of the run to density 0.75 (the first steps grow necks from
    the packing's overlaps, the later ones follow the smooth path), with CG started from the rates
    extrapolated from the last two steps (the default) and from the last step's rates, as a ratio
    measured in one process (:func:`cost_rows`);
(c) one contact-force evaluation and one CG matrix-vector product (the product CG runs: the
    particles' Schur complement of :func:`rate_problem.make_particle_operator`) against a plain jax-md
    soft-sphere force evaluation on an OrderedSparse neighbour list at the same N, as ratios; in
    float64 (the engine's) and float32 at every size, and the float64 / float32 ratio of the product
    (what an operator in float32 would gain: 1.36x at 3 200, 1.87x at 25 600, one core of the 2-core CPU);
(d) peak resident memory (VmHWM) of the process;
(e) steps, CG iterations per step and wall to density 0.70 for Cu powders of one median diameter
    (30 µm) and N = 100, lognormal sigma 1.0 truncated at size ratios 1 (monodisperse), 2, 4, 8
    (tests/test_size_ratio.py), with the former floor (``packing_floor=False``: each pair's
    floor on its own R*) and the default one (on the packing's volume-weighted R*);
(f) the sub-micron alumina realisation of issue 16 (tests/data/alumina_lognormal_n120.h5) at
    1773 K to density 0.95 at the default options;
(g) the sum of pair forces onto the particles in the CG product through the ends table of
    :class:`rate_problem.PairList` against a scatter-add: one compiled chunk of 20 warm steps on the
    tiled dp3D packing run with both forms of the same list, alternately, best of 4 (a ratio measured
    in one process);
(h) XLA's compiler options: one chunk of the tiled dp3D packing compiled as the driver compiles it,
    with XLA's defaults and with the older fusion emitters; each compilation in a fresh process, the
    warm walls per step run alternately in one process (:func:`compiler_rows`: why the driver
    compiles as it does);
(i) the integrators on the run of (a): explicit Euler at steps 0.05 (the default) and 0.2, Heun at
    0.4 and 0.8 (``StepOptions.integrator``), steps, CG iterations, warm wall and the time to 0.90
    (:func:`integrator_rows`; the accuracy study is notebooks/engine_checks/heun_step.py).
"""
from __future__ import annotations

import functools
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ..core import params as P
from ..core import rate_problem as rp
from ..core.engine import StepOptions
from ..core.particles import Packing
from ..core.schedule import isothermal
from ..run.control import CellControl, StopCondition
from ..run.neighbours import DISPLACEMENT, Neighbours
from ..run.simulate import simulate

T_1100C = 1373.15
DP3D = Path(__file__).resolve().parents[2] / "data_reference" / "dp3d_cu400" / "p400p6365R6p75"  # in the checkout


def peak_rss_mb() -> float:
    for line in open("/proc/self/status"):
        if line.startswith("VmHWM"):
            return float(line.split()[1]) / 1024
    return float("nan")


def tile(pk: Packing, k: int) -> Packing:
    """The periodic packing repeated k x k x k times (a valid periodic packing of k^3 N particles)."""
    L = pk.cell_m
    shifts = np.array([[a, b, c] for a in range(k) for b in range(k) for c in range(k)], float)
    pos = np.concatenate([pk.positions_m + L @ s for s in shifts])
    return Packing(pos, np.tile(pk.radii_m, k**3), L * k, np.tile(pk.materials, k**3), pk.material_names)


def _time(f, *args, repeat=20):
    jax.block_until_ready(f(*args))
    t = time.perf_counter()
    for _ in range(repeat):
        out = f(*args)
    jax.block_until_ready(out)
    return (time.perf_counter() - t) / repeat


def kernel_ratios(pk: Packing, dtype=jnp.float32) -> dict:
    """(c): contact-force evaluation and CG matvec vs jax-md soft-sphere forces, same list, same N."""
    from jax_md import energy, partition, space

    N = pk.n
    s = jnp.asarray(pk.fractional_positions(), dtype)
    H = jnp.asarray(pk.cell_m, dtype)
    R = jnp.asarray(pk.radii_m, dtype)
    rc = jnp.asarray(2 * pk.radii_m.max(), dtype)
    nbr = Neighbours(DISPLACEMENT, pk.cell_m, float(rc), 0.3 * float(pk.radii_m.mean()), 1.25, dtype)
    nb = nbr.allocate(s, H, pk.radii_m)
    idx = nb.idx
    coeff = lambda a, b: (1.72 + 0 * a, 2.548 + 0 * a, 0.01 + 0 * a, 1.0 + 0 * a)
    mats = jnp.zeros(N, jnp.int32)

    def contact_forces(s):
        c = rp.build_contacts(s, H, R, idx, mats, coeff)
        return rp.contact_velocity_transpose(c.f_s * c.n, c, N, 1.0, False).w

    c = rp.build_contacts(s, H, R, idx, mats, coeff)
    eps = rp.regularisation(c, N, 1e-9)
    mv = rp.make_particle_operator(c, N, jnp.asarray(1.0, dtype), eps, jnp.ones(6, dtype), False).apply
    u = jnp.ones((3, N), dtype)
    disp, _ = space.periodic_general(H, fractional_coordinates=True)
    fns = partition.neighbor_list(disp, H, rc, jnp.asarray(0.3 * float(pk.radii_m.mean()), dtype),
                                  fractional_coordinates=True, format=partition.OrderedSparse,
                                  capacity_multiplier=1.25)
    nb_md = fns.allocate(s)
    energy_fn = energy.soft_sphere_neighbor_list(disp, H, sigma=jnp.asarray(2 * float(R.mean()), dtype),
                                                 fractional_coordinates=True, format=partition.OrderedSparse)[1]
    jaxmd_force = jax.jit(jax.grad(lambda s, nb: energy_fn(s, nb)))
    t_md = _time(jaxmd_force, s, nb_md)
    t_cf = _time(jax.jit(contact_forces), s)
    t_mv = _time(jax.jit(mv), u)
    return {"N": N, "dtype": jnp.dtype(dtype).name, "pairs_listed": int(idx.shape[1]),
            "jaxmd_soft_sphere_force_ns_per_particle": t_md / N * 1e9,
            "contact_force_ns_per_particle": t_cf / N * 1e9,
            "cg_matvec_ns_per_particle": t_mv / N * 1e9,
            "contact_force_over_jaxmd": t_cf / t_md, "cg_matvec_over_jaxmd": t_mv / t_md}


def _wall_run(pk, pr, schedule, stop, opts) -> dict:
    simulate(pk, pr, schedule, CellControl.free(), StopCondition(density=stop.density, max_steps=2), opts,
             stall=None)  # compile this packing's chunk
    t = time.perf_counter()
    res = simulate(pk, pr, schedule, CellControl.free(), stop, opts)
    wall = time.perf_counter() - t
    o = res.observables
    return {"steps": res.n_steps, "mean_cg_iterations": float(o["cg_iterations"][:-1].mean()), "wall_s": wall,
            "final_density": float(o["relative_density"][-1]),
            "step_limits": {f"{k[0]} {k[1]}": v for k, v in res.step_limits().items()}}


def size_ratio_rows(ratios=(1, 2, 4, 8)) -> list:
    """(e): rows per size ratio and step scheme (steps, CG iterations per step, warm wall)."""
    from ..packing.generate import generate_packing
    from ..core.size_distribution import SizeDistribution

    T = 1323.15
    pr = P.params_from_materials([P.COPPER], T_ref_K=T, eta=0.01)
    rows = []
    for ratio in ratios:
        dist = (SizeDistribution.uniform(30.0, 30.0) if ratio == 1 else
                SizeDistribution.lognormal(30.0, 1.0, truncate_um=(30.0 / ratio**0.5, 30.0 * ratio**0.5)))
        pk = generate_packing(dist, n=100, relative_density=0.62, seed=ratio)
        for scheme, packing_floor in (("floor on own R* (former)", False), ("floor on packing R* (default)", True)):
            row = _wall_run(pk, pr, isothermal(T, 1e9), StopCondition(density=0.70),
                            StepOptions(packing_floor=packing_floor))
            rows.append({"size_ratio": ratio, "R_max_over_R_min": float(pk.radii_m.max() / pk.radii_m.min()),
                         "scheme": scheme, **row})
    return rows


def alumina_row() -> dict:
    """(f): the issue-16 alumina realisation to 0.95 at the defaults."""
    from ..io.packing_file import load_packing

    path = Path(__file__).resolve().parents[2] / "tests" / "data" / "alumina_lognormal_n120.h5"  # in the checkout
    T = 1773.0
    pr = P.params_from_materials([P.ALUMINA], T_ref_K=T, eta=0.01)
    return {"packing": "tests/data/alumina_lognormal_n120.h5", "N": 120, "T_K": T,
            **_wall_run(load_packing(path), pr, isothermal(T, 1e12), StopCondition(density=0.95), StepOptions())}


def copper_row(n: int = 120) -> dict:
    """(g): the Cu packing of the same N as the alumina row, to the same density 0.95 at the defaults
    (the regular synthetic powder: lognormal d50 35 µm, sigma 0.35, 15-63 µm, green 0.64, seed 11)."""
    from ..core.size_distribution import SizeDistribution
    from ..packing.generate import generate_packing

    T = 1323.0
    pk = generate_packing(SizeDistribution.lognormal(35.0, 0.35, truncate_um=(15.0, 63.0)), n=n,
                          relative_density=0.64, seed=11)
    pr = P.params_from_materials([P.COPPER], T_ref_K=T, eta=0.01)
    return {"packing": "lognormal d50 35 um, sigma 0.35, 15-63 um, seed 11", "N": n, "T_K": T,
            **_wall_run(pk, pr, isothermal(T, 1e12), StopCondition(density=0.95), StepOptions())}


def _chunk_inputs(pk: Packing, rotations: bool, ends: bool = False):
    """(state, params, data, pairs) of one packing at 1100 C, with its near-pair list (and ends table)
    as the driver builds them, for timing compiled chunks of ``engine.make_chunk`` directly."""
    from ..core import engine
    from ..run.neighbours import NeighbourGeometry, pad_pairs, pair_capacity, pair_ends

    pr = jax.tree_util.tree_map(lambda x: jnp.asarray(x, jnp.float64),
                                P.params_from_materials([P.COPPER], T_ref_K=T_1100C, eta=0.01))
    N, geo = pk.n, NeighbourGeometry.of([pk])
    nbr = Neighbours(DISPLACEMENT, pk.cell_m, geo.r_contact_m, geo.skin_m, 1.5, jnp.float64)
    s0, H0 = jnp.asarray(pk.fractional_positions()), jnp.asarray(pk.cell_m)
    near = nbr.near_pairs(nbr.allocate(s0, H0, pk.radii_m), s0, H0, pk.radii_m)
    idx_np = pad_pairs(near, pair_capacity(int(np.ceil(1.5 * near.shape[1]))), N)
    pairs = rp.PairList(jnp.asarray(idx_np), jnp.asarray(pair_ends(idx_np[None], N)[0]) if ends else None)
    state = engine.State(s0, H0, jnp.asarray(0.0), jnp.asarray(0.0), jnp.asarray(0.0))
    data = engine.RunData(radii=jnp.asarray(pk.radii_m), materials=jnp.asarray(pk.materials),
                          sched_t=jnp.asarray([0.0, 1e9]), sched_T=jnp.asarray([T_1100C, T_1100C]),
                          t_end=jnp.asarray(1e9), rho_stop=jnp.asarray(2.0), free_mask=jnp.ones(6),
                          sigma_ext=jnp.zeros(6), strain_rate=jnp.zeros((2, 6)), strain_rate_t=jnp.asarray([0.0, 1e9]),
                          H0=H0, r_contact=jnp.asarray(geo.r_contact_m), skin=jnp.asarray(geo.skin_m),
                          opened_outside=jnp.asarray(0, jnp.int32))
    return state, pr, data, pairs


def _alternately(calls: dict, repeats: int):
    """Time zero-argument calls (compiled chunks) run alternately: (first call s, best of ``repeats``
    warm calls s, last outputs), each a dict by name."""
    first, best, outs = {}, {}, {}
    for name, f in calls.items():
        t = time.perf_counter()
        jax.block_until_ready(f())
        first[name] = time.perf_counter() - t
    for _ in range(repeats):
        for name, f in calls.items():
            t = time.perf_counter()
            outs[name] = jax.block_until_ready(f())
            best[name] = min(best.get(name, np.inf), time.perf_counter() - t)
    return first, best, outs


def pair_sum_rows(cases=((2, False), (4, False), (2, True)), steps: int = 20, repeats: int = 4) -> list:
    """(g): per (tiling k, rotations), the wall of a warm chunk with the ends table over that with the scatter."""
    from ..core import engine
    from ..io.dp3d import read_coordinates
    from ..run.simulate import CHUNK_COMPILER_OPTIONS

    rows = []
    for k, rot in cases:
        pk = tile(read_coordinates(DP3D), k)
        N = pk.n
        state, pr, data, with_ends = _chunk_inputs(pk, rot, ends=True)
        forms = {"scatter": rp.PairList(with_ends.idx), "ends_table": with_ends}
        chunk = jax.jit(engine.make_chunk(StepOptions(rotations=rot, neck_bending=rot, chunk_steps=steps)),
                        compiler_options=CHUNK_COMPILER_OPTIONS)
        state, aux, _ = chunk(state, engine.initial_aux(state, with_ends.idx.shape[1], jnp.float64, rot), pr, data,
                              forms["scatter"])
        calls = {name: functools.partial(chunk, state, aux, pr, data, pairs) for name, pairs in forms.items()}
        _, best, outs = _alternately(calls, repeats)
        out = outs["ends_table"]
        rows.append({"N": N, "rotations": rot, "ends_per_particle_K": int(forms["ends_table"].ends.shape[0]),
                     "mean_cg_iterations": float(out[2]["cg_iterations"].mean()),
                     **{f"{name}_ns_per_particle_step": w / (steps * N) * 1e9 for name, w in best.items()},
                     "ends_table_over_scatter": best["ends_table"] / best["scatter"]})
    return rows


def _chunk_case(k: int, rot: bool, steps: int):
    """(chunk, args) of row (h): the tiled dp3D packing at tiling k, its pair list as the driver builds it."""
    from ..core import engine
    from ..io.dp3d import read_coordinates
    from ..run.simulate import ENDS_TABLE_MIN_PARTICLES

    pk = tile(read_coordinates(DP3D), k)
    state, pr, data, pairs = _chunk_inputs(pk, rot, ends=pk.n >= ENDS_TABLE_MIN_PARTICLES)
    chunk = engine.make_chunk(StepOptions(rotations=rot, neck_bending=rot, chunk_steps=steps))
    return chunk, (state, engine.initial_aux(state, pairs.idx.shape[1], jnp.float64, rot), pr, data, pairs)


def compile_seconds(k: int, rot: bool, steps: int, options: dict) -> None:
    """Print the seconds of ``lower().compile()`` of the chunk of :func:`_chunk_case` with these XLA
    options: run in a fresh process by :func:`compiler_rows`, so that no compilation before it
    (kernels XLA keeps within a process) shortens it."""
    jax.config.update("jax_enable_x64", True)
    chunk, args = _chunk_case(k, rot, steps)
    lowered = jax.jit(chunk, compiler_options=options).lower(*args)
    t = time.perf_counter()
    lowered.compile()
    print(time.perf_counter() - t)


def compiler_rows(cases=((1, False), (1, True), (2, False), (2, True)), steps: int = 40, repeats: int = 4) -> list:
    """(h): per (tiling k, rotations), one chunk compiled three ways: as the driver compiles it
    (``run.simulate.CHUNK_COMPILER_OPTIONS``: XLA's tree-reduction rewrite off), with XLA:CPU's
    defaults, and as the driver but with XLA's older fusion emitters
    (``xla_cpu_use_fusion_emitters=False``). Per way: the compilation (s, ``lower().compile()`` in a
    fresh process, no persistent cache), the warm wall per step (best of ``repeats``, the three run
    alternately from the same state in this process), its ratio to the driver's, and the largest
    difference of the final fractional positions from the driver's. The ends table as the driver
    uses it (from ``ENDS_TABLE_MIN_PARTICLES`` on). The engine keeps the MLIR emitters: the older
    ones compiled in about half the time but ran the chunk 1.4-1.8x slower at N = 400 and at 3 200
    without rotations (0.98x at 3 200 with rotations; 2 CPU cores, jaxlib 0.10.2)."""
    import json
    import subprocess
    import sys

    from ..run.compilation_cache import ENV
    from ..run.simulate import CHUNK_COMPILER_OPTIONS

    ways = {"driver": CHUNK_COMPILER_OPTIONS, "xla_default": {},
            "legacy_emitters": {**CHUNK_COMPILER_OPTIONS, "xla_cpu_use_fusion_emitters": False}}
    rows = []
    for k, rot in cases:
        chunk, args = _chunk_case(k, rot, steps)
        compile_s = {}
        for name, options in ways.items():
            code = ("import json, sys; from jaxsinter.bench.engine import compile_seconds; "
                    "compile_seconds(*json.loads(sys.argv[1]))")
            r = subprocess.run([sys.executable, "-c", code, json.dumps([k, rot, steps, options])], capture_output=True,
                               text=True, check=True, env=dict(os.environ, **{ENV: "off"}))
            compile_s[name] = float(r.stdout.split()[-1])
        calls = {name: functools.partial(jax.jit(chunk, compiler_options=options), *args) for name, options in ways.items()}
        _, best, outs = _alternately(calls, repeats)
        out = outs["driver"]
        row = {"N": args[0].s.shape[0], "rotations": rot, "steps": steps,
               "mean_cg_iterations": float(out[2]["cg_iterations"].mean())}
        for name in ways:
            ds = np.asarray(outs[name][0].s) - np.asarray(out[0].s)
            row.update({f"{name}_compile_s": compile_s[name], f"{name}_ms_per_step": best[name] / steps * 1e3,
                        f"{name}_over_driver": best[name] / best["driver"],
                        f"{name}_max_abs_ds": float(np.max(np.abs(ds - np.round(ds))))})
        rows.append(row)
    return rows


def cli_rows(until: str = "density>=0.90") -> list:
    """(a) through the command line: ``jaxsinter simulate --dp3d`` on the dp3D input, wall from
    process start to exit, with the compilation cache off, empty, then filled by that run
    (:mod:`jaxsinter.run.compilation_cache`)."""
    import subprocess
    import sys
    import tempfile

    from ..run.compilation_cache import ENV

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "xla"
        for label, where in (("off", "off"), ("empty", str(cache)), ("filled", str(cache))):
            out = Path(tmp) / f"{label}.h5"
            t = time.perf_counter()
            r = subprocess.run([sys.executable, "-m", "jaxsinter", "simulate", "--dp3d", str(DP3D.parent / "input_dp3D"),
                                "--until", until, "--out", str(out), "--quiet"],
                               capture_output=True, text=True, env=dict(os.environ, **{ENV: where}))
            wall = time.perf_counter() - t
            if r.returncode != 0:
                raise RuntimeError(f"jaxsinter simulate failed: {r.stderr.strip().splitlines()[-1:]}")
            rows.append({"cache": label, "wall_s": wall, "stdout": r.stdout.strip().splitlines()[-1],
                         "cache_entries": len(list(cache.iterdir())) if cache.exists() else 0})
    return rows


def integrator_rows(pk: Packing, pr, cases=(("euler", 0.05), ("euler", 0.2), ("heun", 0.4), ("heun", 0.8))) -> list:
    """(i): each case of the run of (a), warm (each integrator's first case is run once before, to
    compile), in one process."""
    rows, compiled = [], set()
    for integ, f in cases:
        opts = StepOptions(rotations=False, integrator=integ, max_delta_fraction=f)
        run = functools.partial(simulate, pk, pr, isothermal(T_1100C, 1e5), CellControl.free(),
                                StopCondition(density=0.90), opts)
        if integ not in compiled:
            run()
            compiled.add(integ)
        t = time.perf_counter()
        res = run()
        wall = time.perf_counter() - t
        o = res.observables
        rows.append({"integrator": integ, "max_delta_fraction": f, "steps": res.n_steps, "wall_s": wall,
                     "cg_iterations": int(np.asarray(o["cg_iterations"][:-1]).sum()),
                     "time_to_0.90_s": float(np.interp(0.90, o["relative_density"], o["time_s"]))})
    return rows


def cost_rows(pk: Packing, pr, sizes) -> list:
    """(b): per tiling k, the cost per particle-step of 100 steps (40 at k = 4) at the default options
    without rotations, and the same steps with CG started from the last step's rates
    (``warm_start_extrapolation`` 0) instead of the line through the last two: one compiled chunk
    (the extrapolation is data), the two run alternately twice, best of two each."""
    per = []
    for k in sizes:
        big = tile(pk, k)
        steps = 100 if k < 4 else 40
        stop = StopCondition(density=0.99, max_steps=steps)
        walls, res = {1.0: [], 0.0: []}, {}
        simulate(big, pr, isothermal(T_1100C, 1e5), CellControl.free(), stop,
                 StepOptions(rotations=False, chunk_steps=steps))  # compile
        for x in (1.0, 0.0, 1.0, 0.0):
            t = time.perf_counter()
            res[x] = simulate(big, pr, isothermal(T_1100C, 1e5), CellControl.free(), stop,
                              StepOptions(rotations=False, chunk_steps=steps, warm_start_extrapolation=x))
            walls[x].append(time.perf_counter() - t)
        row = {"N": big.n, "steps": res[1.0].n_steps}
        for x, label in ((1.0, ""), (0.0, "_last_step_start")):
            o, wall = res[x].observables, min(walls[x])
            drho = float(o["relative_density"][-1] - o["relative_density"][0])
            row.update({f"wall_s{label}": wall, f"ns_per_particle_step{label}": wall / (res[x].n_steps * big.n) * 1e9,
                        f"s_per_0.01_densification{label}": wall / (drho / 0.01) if drho > 0 else None,
                        f"mean_cg_iterations{label}": float(o["cg_iterations"][:-1].mean())})
        row["cost_ratio_extrapolated_to_last_step_start"] = row["wall_s"] / row["wall_s_last_step_start"]
        per.append(row)
    return per


def run(quick: bool = False) -> dict:
    from ..io.dp3d import read_coordinates

    pk = read_coordinates(DP3D)
    pr = P.params_from_materials([P.COPPER], T_ref_K=T_1100C, eta=0.01)
    opts = StepOptions(rotations=False)
    out = {"options": {k: (str(v) if isinstance(v, float) and not np.isfinite(v) else v)
                       for k, v in opts._asdict().items()}}
    # (a)
    runs = []
    for label in ("cold", "warm"):
        t = time.perf_counter()
        res = simulate(pk, pr, isothermal(T_1100C, 1e5), CellControl.free(), StopCondition(density=0.90), opts)
        wall = time.perf_counter() - t
        o = res.observables
        runs.append({"run": label, "wall_s": wall, "steps": res.n_steps, "rebuilds": res.n_rebuilds,
                     "mean_cg_iterations": float(o["cg_iterations"][:-1].mean()),
                     "time_to_0.90_s": float(np.interp(0.90, o["relative_density"], o["time_s"]))})
    out["dp3d_400_to_0.90"] = runs
    out["cli_dp3d_400_to_0.90"] = cli_rows()
    # (b), from the green packing and from the packing at density 0.75 of a run to it
    sizes = (1, 2) if quick else (1, 2, 4)
    out["cost_per_particle_step"] = cost_rows(pk, pr, sizes)
    mid = simulate(pk, pr, isothermal(T_1100C, 1e5), CellControl.free(), StopCondition(density=0.75),
                   opts).final_packing
    out["cost_per_particle_step_from_0.75"] = cost_rows(mid, pr, sizes)
    # (c)
    out["kernels"] = [kernel_ratios(tile(pk, k), dt) for k in sizes for dt in (jnp.float64, jnp.float32)]
    out["matvec_float64_over_float32"] = {
        str(a["N"]): a["cg_matvec_ns_per_particle"] / b["cg_matvec_ns_per_particle"]
        for a, b in zip(out["kernels"][0::2], out["kernels"][1::2])}
    # (e), (f)
    out["size_ratio_to_0.70"] = size_ratio_rows((1, 8) if quick else (1, 2, 4, 8))
    if not quick:
        out["alumina_n120_to_0.95"] = alumina_row()
        out["copper_n120_to_0.95"] = copper_row()
    out["pair_sum_ends_table_vs_scatter"] = pair_sum_rows(((2, False), (2, True)) if quick else
                                                         ((2, False), (4, False), (2, True)))
    out["compiler_options"] = compiler_rows(((1, False), (1, True), (2, True)) if quick else
                                          ((1, False), (1, True), (2, False), (2, True), (4, False)))
    out["integrators_dp3d_400_to_0.90"] = integrator_rows(pk, pr)
    out["peak_rss_MB"] = peak_rss_mb()
    return out
