"""Parameter sweeps of the MLCC electrode: variants x packing seeds in one batched computation.

A sweep is a base configuration (TOML, sections below) plus ``vary`` lists
(``name -> [v1, v2, ...]``) and a number of packing seeds. Variants are the Cartesian
product of the vary lists; each variant is run on every seed (seeds ``packing.seed`` ...
``packing.seed + seeds - 1``). All variants that share a particle count run in ONE
:func:`jaxsinter.run.simulate.simulate_batch` call (schedules of different length are padded
by simulate_batch, and every variant stops at the end of its own schedule). Packings of
the same packing parameters but different seeds draw slightly different particle counts;
they are equalised (``equalise_seeds``, default on) by removing the film particles
farthest from the film mid-plane (outermost surface particles) of the larger ones, so
that a heating-rate sweep over several seeds is a single batch. Variants that change the
packing composition (explicit additive particles, thickness) differ in particle count by more
and form their own batch (the engine needs equal N within a batch); the default sub-grid
additive changes only the Ni-Ni parameters, so its variants share the packing and the batch.

Config sections (all optional; defaults in ``DEFAULT_CONFIG``)::

    [packing]   seed, ni_thickness (green Ni-layer thickness in number-mean Ni diameters; a sweep
                axis like any key), bt_additive (BT volume fraction of the Ni-layer
                solids), additive_model ("neck", default: sub-grid nanoparticles at the Ni-Ni
                grain boundaries, Delta_b(Ni-Ni) times jaxsinter.mlcc.model.neck_additive_factor, the
                film is the one without additive; "particles": explicit additive particles of
                median radius additive_radius_um (µm) in the film), lateral_size_um,
                relative_density (jaxsinter.mlcc.model.make_film)
    [schedule]  heating_rate (K/min), T_start_C, T_end_C, hold_s
    [model]     cell ("bt" | "rigid" | "free", jaxsinter.mlcc.model.film_cell), any field of MLCCModel
                but neck_additive_volume_fraction (set by bt_additive)
    [numerics]  max_delta_fraction, chunk_steps, cg_tol, cg_fixed_iterations, max_steps,
                pixel_fraction (pixel / min Ni radius), neck_bending (default true: neck
                bending/twisting moments, engine.StepOptions; without them additive particles
                hanging on one small neck roll freely and hold the explicit step near zero),
                coarse_box_diameters (default 0 = off: > 0 adds CG's coarse correction over
                in-plane boxes of that many mean diameters, jaxsinter.mlcc.model.film_coarse_bins;
                it halves the iterations on 20 um films and does nothing at 5-10 um),
                delta_floor_fraction and gaps_close_freely (engine.StepOptions; defaults the
                engine's 0.01 and false; the study's step rule, jaxsinter.mlcc.model.
                study_step_options, is 0.05 and true: a 20 um film then takes about a tenth of
                the steps, notebooks/mlcc_results/README.md)

Vary names: any key of the sections above (bare name, e.g. ``heating_rate``,
``bt_additive``, ``ni_thickness``, ``T_end_C``, ``ni_bt_gamma_s``); ``bt_additive`` may be
written ``bt_additive_volume_fraction``.

Output (HDF5, one file): ``/variants/<name>`` (B,) arrays of every varied name plus
``seed``; ``/results/discontinuity``, ``final_density``, ``n_holes``, ``n_opened``,
``n_steps``, ``theta_ni`` (B,); hole areas ragged as ``/results/hole_areas_m2`` with
``/results/hole_offsets`` (B+1,); time series (B, K) NaN-padded under ``/series``
(``time_s``, ``temperature_K``, ``strain_xx``, ``discontinuity`` after every chunk); ``final_density`` is the film's
slab density (:func:`jaxsinter.mlcc.model.film_density`);
attributes ``config`` (TOML/JSON text) and ``vary`` (JSON). ``run_sweep(out_path=...)`` (and
``jaxsinter sweep``) writes the file while it runs: every chunk of every variant under
``/runs/<b>`` with a checkpoint, so a killed sweep keeps what it computed and ``resume=True``
(``--resume``) continues it; the summary layout above is added when the sweep ends
(:mod:`jaxsinter.mlcc.sweep_file`).
"""
from __future__ import annotations

import copy
import dataclasses
import itertools
import json
import time

import numpy as np

from ..errors import InputError
from ..io.toml import check_tables, read_toml
from .sweep_file import RESULT_NAMES, SweepFile, check_target, stored_packings

DEFAULT_CONFIG = {
    "packing": dict(seed=0, ni_thickness=3.0, bt_additive=0.0, lateral_size_um=5.0, relative_density=0.6,
                    additive_radius_um=0.2, additive_model="neck"),
    "schedule": dict(heating_rate=10.0, T_start_C=700.0, T_end_C=1150.0, hold_s=0.0),
    "model": dict(cell="bt"),
    "numerics": dict(max_delta_fraction=0.05, chunk_steps=100, cg_tol=1e-6, cg_fixed_iterations=0,
                     pixel_fraction=0.125, max_steps=200000, neck_bending=True, coarse_box_diameters=0.0,
                     delta_floor_fraction=0.01, gaps_close_freely=False),
}
ALIASES = {"bt_additive_volume_fraction": "bt_additive", "ni_thickness_diameters": "ni_thickness",
           "rate": "heating_rate"}
PACKING_KEYS = ("seed", "ni_thickness", "bt_additive", "lateral_size_um", "relative_density", "additive_radius_um")
MODEL_EXTRA = {"cell"}
# set from [packing] bt_additive when additive_model = "neck", not a [model] key
_FROM_PACKING = {"neck_additive_volume_fraction"}


def _model_fields():
    from .model import MLCCModel

    return [f.name for f in dataclasses.fields(MLCCModel) if f.name not in _FROM_PACKING]


def _additive_fractions(c: dict) -> tuple[float, float]:
    """:func:`jaxsinter.mlcc.model.additive_fractions` of ``[packing] bt_additive`` and ``additive_model``."""
    from .model import additive_fractions

    p = c["packing"]
    return additive_fractions(p["bt_additive"], p["additive_model"], "config[packing].additive_model")


def load_config(path_or_dict=None) -> dict:
    """Merge a TOML file (or dict) over ``DEFAULT_CONFIG``; unknown keys raise :class:`InputError`."""
    cfg = copy.deepcopy(DEFAULT_CONFIG)
    if path_or_dict is None:
        return cfg
    if isinstance(path_or_dict, dict):
        user = path_or_dict
    else:
        user = read_toml(path_or_dict, "config")
    allowed = {sec: set(keys) for sec, keys in cfg.items()}
    allowed["model"] = set(_model_fields()) | MODEL_EXTRA
    check_tables(user, {sec: keys | {a for a, k in ALIASES.items() if k in keys} for sec, keys in allowed.items()},
                 "config")
    for sec, vals in user.items():
        for k, v in vals.items():
            cfg[sec][ALIASES.get(k, k)] = v
    for k, v in cfg["numerics"].items():
        _check_numerics_type(k, v)
    _additive_fractions(cfg)
    return cfg


def _check_numerics_type(name: str, value) -> None:
    """A [numerics] value has its default's kind: true/false for a switch, a number otherwise."""
    switch = isinstance(DEFAULT_CONFIG["numerics"][name], bool)
    if switch != isinstance(value, bool) or not isinstance(value, (bool, int, float)):
        raise InputError(f"numerics.{name}", value, "must be true or false" if switch else "must be a number")


def _section_of(name: str, cfg: dict) -> str:
    for sec in ("packing", "schedule", "numerics"):
        if name in cfg[sec]:
            return sec
    if name in set(_model_fields()) | MODEL_EXTRA:
        return "model"
    raise InputError("vary", name, "unknown parameter; use a key of [packing], [schedule], [model] or [numerics]")


def parse_vary(items) -> dict:
    """``["heating_rate=5,10", "bt_additive=0,0.1"]`` -> ``{"heating_rate": [5.0, 10.0], ...}``."""
    out = {}
    for it in items or []:
        if "=" not in it:
            raise InputError("--vary", it, "expected name=v1,v2,...")
        name, vals = it.split("=", 1)
        name = ALIASES.get(name.strip(), name.strip())
        try:
            values = [_parse_value(v) for v in vals.split(",") if v.strip() != ""]
        except ValueError:
            raise InputError(f"--vary {name}", vals, "values must be numbers or true/false") from None
        if not values:
            raise InputError(f"--vary {name}", vals, "no values")
        if name in out:
            raise InputError("--vary", name, "given twice")
        out[name] = values
    return out


def _parse_value(v):
    v = v.strip()
    if v.lower() in ("true", "false"):
        return v.lower() == "true"
    return float(v)


@dataclasses.dataclass
class Variant:
    """One run: the varied values and the packing seed, and the resolved configuration."""

    values: dict
    seed: int
    config: dict


def build_variants(cfg: dict, vary: dict, seeds: int = 1) -> list[Variant]:
    """Cartesian product of ``vary`` (in the given order), each on ``seeds`` packing seeds."""
    seeds = int(seeds)
    if seeds < 1:
        raise InputError("--seeds", seeds, "need at least one seed")
    names = list(vary)
    for n in names:
        _section_of(n, cfg)
    out = []
    base_seed = int(cfg["packing"]["seed"])
    for combo in itertools.product(*[vary[n] for n in names]):
        for k in range(seeds):
            c = copy.deepcopy(cfg)
            vals = dict(zip(names, combo))
            for n, v in vals.items():
                c[_section_of(n, cfg)][n] = v
            c["packing"]["seed"] = base_seed + k
            out.append(Variant(vals, base_seed + k, c))
    return out


def _packing_key(c):
    """The values that make the film: the sub-grid additive does not change it."""
    film = _additive_fractions(c)[0]
    return tuple((k, film if k == "bt_additive" else float(c["packing"][k])) for k in PACKING_KEYS)


def make_packing(c, n_target=None):
    from .model import make_film

    p = c["packing"]
    return make_film(seed=int(p["seed"]), ni_thickness_diameters=float(p["ni_thickness"]),
                     bt_additive=_additive_fractions(c)[0], lateral_size_um=float(p["lateral_size_um"]),
                     relative_density=float(p["relative_density"]), n_target=n_target,
                     additive_median_radius_um=float(p["additive_radius_um"]))


@dataclasses.dataclass
class SweepResult:
    """Per-variant arrays (B,) and ragged hole sizes; see the module docstring for the file layout."""

    variants: list
    vary: dict
    config: dict
    discontinuity: np.ndarray
    final_density: np.ndarray
    n_holes: np.ndarray
    n_opened: np.ndarray
    n_steps: np.ndarray
    theta_ni: np.ndarray
    hole_areas_m2: list
    series: list
    final_packings: list
    wall_s: float = 0.0
    n_batches: int = 0
    sharded: bool = False  # True when at least one batch was sharded across devices

    def values(self, name):
        if name == "seed":
            return np.array([v.seed for v in self.variants])
        return np.array([v.values[name] for v in self.variants], dtype=float)

    def summary(self, quantity="discontinuity"):
        """Rows {varied values..., mean, std, n} over seeds (std with ddof=1 when n > 1)."""
        data = getattr(self, quantity)
        groups = {}
        for v, x in zip(self.variants, data):
            groups.setdefault(tuple(v.values.get(n) for n in self.vary), []).append(float(x))
        rows = []
        for key, xs in groups.items():
            xs = np.asarray(xs)
            rows.append(dict(zip(self.vary, key), mean=float(xs.mean()),
                             std=float(xs.std(ddof=1)) if xs.size > 1 else 0.0, n=int(xs.size)))
        return rows


def run_sweep(cfg: dict, vary: dict | None = None, seeds: int = 1, *, batch: bool = True, shard: bool = True,
              equalise_seeds: bool = True, track: bool = True, progress: bool = False, out_path=None,
              resume: bool = False, overwrite: bool = False) -> SweepResult:
    """Build and run the sweep. ``batch=False`` runs the variants one after another (reference).

    All variants of equal particle count run in ONE ``simulate_batch`` call (different heating
    rates give different schedules and BT strain-rate histories, padded by simulate_batch).
    Packings of different seeds but the same composition are equalised (``equalise_seeds``)
    by removing the particles farthest from the film mid-plane of the larger ones; variants
    of different composition (e.g. additive) have a different N and form their own batch.

    With ``out_path`` the sweep file is written as it runs (:mod:`jaxsinter.mlcc.sweep_file`: every
    chunk of every variant, a checkpoint per variant, results as each batch ends, the summary
    layout of :func:`write_sweep_h5` at the end); ``resume=True`` continues a killed sweep from
    that file (its stored initial packings are used, finished variants are read back, running
    ones restart from their checkpoint).
    """
    vary = dict(vary or {})
    t0 = time.perf_counter()
    variants = build_variants(cfg, vary, seeds)
    packs, writer = None, None
    if out_path is not None:
        check_target(out_path, resume, overwrite)  # before any packing is generated
        if resume:
            packs = stored_packings(out_path, len(variants))
    if packs is None:
        packs = _sweep_packings(variants, equalise_seeds)
    if out_path is not None:
        writer = SweepFile(out_path, cfg, vary, seeds, [v.values for v in variants], [v.seed for v in variants],
                           packs, resume=resume, overwrite=overwrite)
    runs = _SweepRuns.of(variants, packs, cfg["numerics"])
    groups, geometry = _sweep_batches(packs, batch)
    results, series, summary = [None] * len(variants), [None] * len(variants), [None] * len(variants)
    try:
        for idx in groups.values():
            todo = [b for b in idx if writer is None or not writer.is_done(b)]
            if todo:
                _run_sweep_batch(todo, runs, geometry[packs[todo[0]].n], writer, track, progress, shard,
                                 results, series, summary)
        if writer is not None:
            _read_back_finished(writer, packs, series, summary)
        out = _sweep_result(variants, vary, cfg, summary, series, time.perf_counter() - t0, groups, batch, shard)
        out._results = results
        if writer is not None:
            _write_summary(writer.f, out)
            writer.mark_complete()
    finally:
        if writer is not None:
            writer.close()
    return out


def _sweep_packings(variants, equalise_seeds: bool) -> list:
    """One packing per variant, generated once per packing configuration; with ``equalise_seeds``
    the packings of one composition are cut to the smallest particle count among its seeds."""
    cache = {}
    for v in variants:
        key = _packing_key(v.config)
        if key not in cache:
            cache[key] = (make_packing(v.config), v.config)
    if equalise_seeds:
        by_comp = {}
        for key in cache:
            comp = tuple(kv for kv in key if kv[0] != "seed")
            by_comp.setdefault(comp, []).append(key)
        for keys in by_comp.values():
            n_min = min(cache[k][0].n for k in keys)
            for k in keys:
                if cache[k][0].n > n_min:
                    cache[k] = (make_packing(cache[k][1], n_target=n_min), cache[k][1])
    return [cache[_packing_key(v.config)][0] for v in variants]


def _coarse_bins(packs, box_diameters) -> tuple:
    """StepOptions.coarse_bins shared by the sweep's films (one StepOptions serves the batch)."""
    from .model import film_coarse_bins

    d = float(box_diameters)
    if d == 0:
        return ()
    if not (np.isfinite(d) and d > 0):
        raise InputError("numerics.coarse_box_diameters", box_diameters, "must be > 0 (mean diameters), or 0 for none")
    grids = {film_coarse_bins(p, d) for p in packs}
    if len(grids) > 1:
        raise InputError("numerics.coarse_box_diameters", box_diameters,
                         f"the films give different box grids {sorted(grids)}: sweep each lateral size on its own")
    return grids.pop()


@dataclasses.dataclass
class _SweepRuns:
    """Per variant (sweep order): packing, parameters, schedule, cell control, model and the reduced
    time of its Ni at the end; shared step options, step budget and pixel rule."""

    packs: list
    params: list
    scheds: list
    cells: list
    models: list
    theta: list
    options: object
    max_steps: int
    pixel_fraction: float

    @staticmethod
    def of(variants, packs, num: dict) -> "_SweepRuns":
        from ..core.engine import StepOptions
        from .model import MLCCModel, film_cell, mlcc_schedule, theta_ni_at_end

        params, scheds, cells, models = [], [], [], []
        model_names = set(_model_fields())
        for v in variants:
            c = v.config
            m = MLCCModel(**{k: float(x) for k, x in c["model"].items() if k in model_names},
                          neck_additive_volume_fraction=_additive_fractions(c)[1])
            s = c["schedule"]
            sc = mlcc_schedule(float(s["heating_rate"]), float(s["T_end_C"]), float(s["T_start_C"]), float(s["hold_s"]))
            models.append(m)
            params.append(m.params())
            scheds.append(sc)
            cells.append(film_cell(str(c["model"].get("cell", "bt")), sc, m))
        opts = StepOptions(max_delta_fraction=float(num["max_delta_fraction"]), chunk_steps=int(num["chunk_steps"]),
                           cg_tol=float(num["cg_tol"]), cg_fixed_iterations=int(num["cg_fixed_iterations"]),
                           neck_bending=bool(num["neck_bending"]),
                           delta_floor_fraction=float(num["delta_floor_fraction"]),
                           gaps_close_freely=bool(num["gaps_close_freely"]),
                           coarse_bins=_coarse_bins(packs, num["coarse_box_diameters"]))
        theta = [theta_ni_at_end(s, m) for s, m in zip(scheds, models)]
        return _SweepRuns(packs, params, scheds, cells, models, theta, opts, int(num["max_steps"]),
                          float(num["pixel_fraction"]))

    def pixel(self, b) -> float:
        """Pixel size (m) of variant b's discontinuity raster: a fraction of its smallest Ni radius."""
        p = self.packs[b]
        return self.pixel_fraction * float(p.radii_m[p.materials == 0].min())


def _sweep_batches(packs, batch: bool):
    """({batch key: variant indices}, {particle count: neighbour geometry}): one batch per particle
    count (or one per variant without ``batch``)."""
    from ..run.neighbours import NeighbourGeometry

    groups = {}
    for b, p in enumerate(packs):
        groups.setdefault(p.n, []).append(b)
    # one neighbour geometry (cutoff, skin, pair capacity) per batch, used by the sequential
    # reference runs too: the skin caps the step and the capacity sets the padding of the pair
    # sums, so only with the same geometry is "batched == sequential" a test of vmap alone
    geometry = {}
    for n, idx in groups.items():
        sel = [packs[b] for b in idx]
        geometry[n] = NeighbourGeometry.of(sel).with_capacity_for(sel)
    if not batch:
        groups = {("seq", b): [b] for b in range(len(packs))}
    return groups, geometry


def _run_sweep_batch(todo, runs: _SweepRuns, geometry, writer, track, progress, shard, results, series, summary):
    """Run the variants ``todo`` in one simulate_batch call (resumed from their checkpoints in the
    sweep file, if any) and fill their entries of results, series and summary."""
    import jax.numpy as jnp

    from ..io.hdf5 import state_from_checkpoint
    from ..run.control import StopCondition
    from ..run.simulate import simulate_batch
    from .discontinuity import DiscontinuityTracker

    sel = [runs.packs[b] for b in todo]
    steps_so_far = [0] * len(todo)

    def write(k, rows, st, ever_keys):
        steps_so_far[k] += len(rows["time_s"])
        srs = tracker.series[k]
        writer.write_chunk(todo[k], rows, (srs["time_s"][-1], srs["discontinuity"][-1],
                                           srs["relative_density"][-1]), st, ever_keys, steps_so_far[k])

    tracker = None
    if track or writer is not None:
        # its first row is the green state of each packing
        tracker = DiscontinuityTracker(sel, pixel_size_m=runs.pixel(todo[0]), chain=write if writer is not None else None)
    checkpoints = [None] * len(todo)
    if writer is not None:
        checkpoints = [writer.prepare_resume(b, tuple(tracker.series[k][n][0] for n in
                                                      ("time_s", "discontinuity", "relative_density")))
                       for k, b in enumerate(todo)]
    steps_before = [ck.n_steps if ck else 0 for ck in checkpoints]
    steps_so_far[:] = steps_before
    stops = [StopCondition(max_steps=max(1, runs.max_steps - n)) for n in steps_before]
    init = ever = None
    if any(ck is not None for ck in checkpoints):
        init = [None if ck is None else state_from_checkpoint(dataclasses.asdict(ck))[0] for ck in checkpoints]
        ever = [None if ck is None else ck.ever_contact_keys for ck in checkpoints]
    res = simulate_batch(sel, [runs.params[b] for b in todo], [runs.scheds[b] for b in todo],
                         [runs.cells[b] for b in todo], stops, runs.options, dtype=jnp.float64,
                         on_chunk=tracker, progress=progress, shard=shard, neighbour_geometry=geometry,
                         initial_states=init, initial_ever_keys=ever)
    for k, b in enumerate(todo):
        results[b] = res[k]
        summary[b], series[b] = _record_variant(b, k, res[k], steps_before[k], runs, writer, tracker)


def _record_variant(b, k, r, steps_before: int, runs: _SweepRuns, writer, tracker):
    """(summary, series) of variant b (position k of its batch) from its RunResult; with a sweep
    file, the variant's result is written and its series read back from the file."""
    from .discontinuity import discontinuity
    from .model import film_density

    d = discontinuity(r.final_packing, "Ni", pixel_size_m=runs.pixel(b))
    summary = dict(discontinuity=d.discontinuity, final_density=film_density(r.final_packing),
                   n_holes=d.n_holes, n_opened=r.observables["n_opened"][-1],
                   n_steps=r.n_steps + steps_before, theta_ni=runs.theta[b],
                   hole_areas_m2=d.hole_areas_m2, final_packing=r.final_packing)
    if writer is not None:
        summary["n_opened"] = writer.last_finite(b, "n_opened", r.observables["n_opened"])
        # the row of the final state completes the stored series
        writer.finish(b, summary, d.hole_areas_m2, r.final_packing,
                      {name: r.observables[name][-1:] for name in r.observables})
        return summary, writer.series(b)
    o = r.observables
    ser = dict(time_s=o["time_s"], temperature_K=o["temperature_K"], strain_xx=o["strain_xx"])
    if tracker is not None:
        a = tracker.arrays(k)
        ser.update(chunk_time_s=a["time_s"], discontinuity=a["discontinuity"])
    return summary, ser


def _read_back_finished(writer, packs, series, summary):
    """Summary and series of the variants that had finished before a resume, read from the file."""
    from ..core.particles import Packing

    for b, p in enumerate(packs):
        if summary[b] is None:
            st = writer.result(b)
            fp = Packing(st["positions_m"], p.radii_m, st["cell_m"], p.materials, p.material_names)
            summary[b] = {**{k: st[k] for k in RESULT_NAMES}, "hole_areas_m2": st["hole_areas_m2"], "final_packing": fp}
            series[b] = writer.series(b)


def _sweep_result(variants, vary, cfg, summary, series, wall_s, groups, batch, shard) -> SweepResult:
    from ..run.simulate import batch_is_sharded

    col = lambda k: np.array([s[k] for s in summary])  # noqa: E731
    return SweepResult(
        variants=variants, vary=vary, config=cfg, discontinuity=col("discontinuity").astype(float),
        final_density=col("final_density").astype(float), n_holes=col("n_holes"), n_opened=col("n_opened"),
        n_steps=col("n_steps"), theta_ni=col("theta_ni").astype(float),
        hole_areas_m2=[np.asarray(s["hole_areas_m2"]) for s in summary], series=series,
        final_packings=[s["final_packing"] for s in summary],
        wall_s=wall_s, n_batches=len(groups),
        sharded=bool(batch and shard and any(batch_is_sharded(len(ix)) for ix in groups.values())))


def write_sweep_h5(path, res: SweepResult) -> None:
    """Write the sweep to one HDF5 file (layout: module docstring)."""
    import h5py

    with h5py.File(path, "w") as f:
        f.attrs["config"] = json.dumps(res.config)
        f.attrs["vary"] = json.dumps(res.vary)
        g = f.create_group("variants")
        for n in res.vary:
            g.create_dataset(n, data=res.values(n))
        g.create_dataset("seed", data=res.values("seed"))
        _write_summary(f, res)


def _write_summary(f, res: SweepResult) -> None:
    """/results and /series of the summary layout (module docstring) into the open file ``f``."""
    f.attrs["wall_s"] = res.wall_s
    f.attrs["n_batches"] = res.n_batches
    for name in ("results", "series"):
        if name in f:
            del f[name]
    r = f.create_group("results")
    for n in RESULT_NAMES:
        r.create_dataset(n, data=np.asarray(getattr(res, n)))
    r["discontinuity"].attrs["units"] = "1 (area fraction of the electrode plane not covered by Ni)"
    r["theta_ni"].attrs["units"] = "m^6/J"
    r.create_dataset("hole_areas_m2", data=np.concatenate(res.hole_areas_m2) if res.hole_areas_m2 else [])
    r.create_dataset("hole_offsets", data=np.cumsum([0] + [h.size for h in res.hole_areas_m2]))
    s = f.create_group("series")
    for name in ("time_s", "temperature_K", "strain_xx", "chunk_time_s", "discontinuity"):
        rows = [ser.get(name) for ser in res.series]
        if any(x is None for x in rows):
            continue
        K = max(len(x) for x in rows)
        arr = np.full((len(rows), K), np.nan)
        for b, x in enumerate(rows):
            arr[b, :len(x)] = x
        s.create_dataset(name, data=arr)


def read_sweep_h5(path) -> dict:
    """Read a sweep file back into plain arrays: {variants: {...}, results: {...}, series: {...}, vary, config}.

    A sweep file still being written (or killed) has no summary yet; its finished variants are
    read from ``/runs`` (``results["done"]`` marks them; the others hold NaN) and
    ``complete`` is False.
    """
    import h5py

    with h5py.File(path, "r") as f:
        out = dict(vary=json.loads(f.attrs["vary"]), config=json.loads(f.attrs["config"]),
                   variants={k: f["variants"][k][()] for k in f["variants"]},
                   complete=bool(f.attrs.get("complete", True)))
        if "results" in f:
            out["results"] = {k: f["results"][k][()] for k in f["results"]}
            out["series"] = {k: f["series"][k][()] for k in f["series"]}
            off = out["results"]["hole_offsets"]
            ha = out["results"]["hole_areas_m2"]
            out["holes"] = [ha[off[b]:off[b + 1]] for b in range(len(off) - 1)]
            out["results"]["done"] = np.ones(len(off) - 1, bool)
            return out
        B = len(f["variants"]["seed"])
        runs = [f["runs"][str(b)] for b in range(B)]
        done = np.array([bool(r.attrs["done"]) for r in runs])
        out["results"] = {k: np.array([float(r.attrs[k]) if d else np.nan for r, d in zip(runs, done)])
                          for k in RESULT_NAMES}
        out["results"]["done"] = done
        out["holes"] = [r["hole_areas_m2"][()] if d else np.zeros(0) for r, d in zip(runs, done)]
        out["series"] = {}
    return out


def merge_sweeps(datas) -> dict:
    """Concatenate sweeps read by :func:`read_sweep_h5` along the variant axis.

    The merged ``vary`` is the union of the varied names; a sweep that did not vary a name
    gets the value of its own base configuration (``packing`` / ``schedule`` / ``model``
    section) for every variant, so runs made in several calls form one figure. Variants not
    finished in a partial (still running or killed) file are left out.
    """
    datas = list(datas)
    if not datas:
        raise InputError("sweeps", 0, "nothing to merge")
    # files written before additive_model existed had explicit additive particles
    models = {d["config"]["packing"].get("additive_model", "particles") for d in datas}
    if len(models) > 1:
        raise InputError("merge: config[packing].additive_model", sorted(models),
                         "sweeps of different additive models would share one bt_additive axis")
    names = []
    for d in datas:
        names += [n for n in d["vary"] if n not in names]
    variants = {n: [] for n in names + ["seed"]}
    results, holes = {}, []
    for d in datas:
        done = np.asarray(d["results"].get("done", np.ones(len(d["results"]["discontinuity"]), bool)), bool)
        B = int(done.sum())
        for n in names + ["seed"]:
            if n in d["variants"]:
                variants[n].append(np.asarray(d["variants"][n], float)[done])
            else:
                sec = _section_of(n, d["config"])
                v = d["config"][sec].get(n)
                if not isinstance(v, (int, float)):
                    raise InputError(f"merge: {n}", v, "not varied and not a number in the base config")
                variants[n].append(np.full(B, float(v)))
        for k in RESULT_NAMES:
            results.setdefault(k, []).append(np.asarray(d["results"][k])[done])
        holes += [h for h, ok in zip(d["holes"], done) if ok]
    return dict(vary={n: sorted(set(np.concatenate(variants[n]).tolist())) for n in names},
                config=datas[0]["config"], variants={n: np.concatenate(v) for n, v in variants.items()},
                results={k: np.concatenate(v) for k, v in results.items()}, holes=holes, series={})


def summarise_arrays(variants: dict, values: np.ndarray, names) -> list[dict]:
    """Mean/std over seeds of ``values`` grouped by the varied ``names`` (arrays from read_sweep_h5)."""
    keys = list(zip(*[variants[n] for n in names])) if names else [()] * len(values)
    groups = {}
    for k, x in zip(keys, values):
        groups.setdefault(tuple(float(v) for v in k), []).append(float(x))
    rows = []
    for k in sorted(groups):
        xs = np.asarray(groups[k])
        rows.append(dict(zip(names, k), mean=float(xs.mean()), std=float(xs.std(ddof=1)) if xs.size > 1 else 0.0,
                         n=int(xs.size)))
    return rows


def plot_sweep(data, path, x="heating_rate", group=None):
    """Discontinuity (%) against ``x`` (log axis for heating rate), one curve per value of ``group``,
    mean +- std over seeds. ``data`` is a SweepResult or the dict of :func:`read_sweep_h5`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if isinstance(data, SweepResult):
        variants = {n: data.values(n) for n in data.vary}
        values = data.discontinuity
        names = list(data.vary)
    else:
        data = merge_sweeps([data])  # leaves out the unfinished variants of a partial file
        variants = data["variants"]
        values = data["results"]["discontinuity"]
        names = list(data["vary"])
    if x not in names:
        raise InputError("plot x", x, f"not a varied parameter {names}")
    others = [n for n in names if n != x]
    group = group if group is not None else (others[0] if others else None)
    rows = summarise_arrays(variants, values, [x] + ([group] if group else []))
    fig, ax = plt.subplots(figsize=(5, 3.6))
    gvals = sorted({r[group] for r in rows}) if group else [None]
    for g in gvals:
        rr = sorted([r for r in rows if group is None or r[group] == g], key=lambda r: r[x])
        xs = [r[x] for r in rr]
        ax.errorbar(xs, [100 * r["mean"] for r in rr], yerr=[100 * r["std"] for r in rr], marker="o", capsize=3,
                    label=f"{group} = {g:g}" if group else None)
    if x == "heating_rate":
        ax.set_xscale("log")
        ax.set_xlabel("heating rate (K/min)")
    else:
        ax.set_xlabel(x)
    ax.set_ylabel("discontinuity (%)")
    n = max(r["n"] for r in rows)
    ax.set_title(f"Ni electrode discontinuity (mean ± std, {n} seeds)")
    if group:
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


COMPARED_OBSERVABLES = ("time_s", "relative_density", "strain_xx", "strain_yy", "strain_zz", "n_contacts", "n_opened")


def relative_difference(x, y) -> float:
    """max |x - y| / max |x|: the difference on the quantity's own scale (0 when both are all zero,
    inf when the shapes differ), so that a small quantity is not compared absolutely."""
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    if x.shape != y.shape:
        return float("inf")
    diff = float(np.abs(x - y).max(initial=0.0))
    scale = float(np.abs(x).max(initial=0.0))
    if scale == 0.0:
        return 0.0 if diff == 0.0 else float("inf")
    return diff / scale


def max_difference(a: SweepResult, b: SweepResult) -> dict:
    """Largest relative differences between two sweeps of the same variants.

    ``positions``: fractional coordinates (already relative to the cell); ``positions_over_min_radius``:
    the largest displacement between the two (m) over the smallest radius; ``cell``: cell matrix
    over its largest diagonal entry; ``observables``: the largest :func:`relative_difference` of the
    per-step ``COMPARED_OBSERVABLES``, each on its own scale (``observables_by_name`` lists them);
    ``discontinuity`` and ``final_density``: per-variant results, relative.
    """
    dpos = dpos_r = dcell = 0.0
    by_name = dict.fromkeys(COMPARED_OBSERVABLES, 0.0)
    for ra, rb in zip(a._results, b._results):
        pa, pb = ra.final_packing, rb.final_packing
        L = float(np.abs(np.diag(pa.cell_m)).max())
        ds = np.asarray(ra.final_state.s) - np.asarray(rb.final_state.s)
        ds -= np.round(ds)
        dpos = max(dpos, float(np.abs(ds).max()))
        dpos_r = max(dpos_r, float(np.linalg.norm(ds @ pa.cell_m.T, axis=1).max() / pa.radii_m.min()))
        dcell = max(dcell, float(np.abs(pa.cell_m - pb.cell_m).max() / L))
        for k in COMPARED_OBSERVABLES:
            by_name[k] = max(by_name[k], relative_difference(ra.observables[k], rb.observables[k]))
    return dict(positions=dpos, positions_over_min_radius=dpos_r, cell=dcell,
                observables=max(by_name.values()), observables_by_name=by_name,
                discontinuity=relative_difference(a.discontinuity, b.discontinuity),
                final_density=relative_difference(a.final_density, b.final_density))
