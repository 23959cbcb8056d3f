"""Host driver: compiled chunks of steps, neighbour lists, stop conditions, tangents, output.

The run is a host loop over jit-compiled chunks (``lax.scan`` of ``StepOptions.chunk_steps``
steps, vmapped over a batch of variants). Between chunks, on the host: the neighbour
list of every variant whose skin is used up is rebuilt (jax-md ``update``), overflow of
the list or of its cell list is checked (``did_buffer_overflow``) and the list
reallocated with a larger common capacity, contact memory is carried over to the new
pair list, records are appended (and written to HDF5), and the progress bar advances.
A step that would need a rebuild freezes its variant until the host has rebuilt, so no
contact is ever missed and none is dropped.

Forward-mode derivatives: pass ``tangents`` (a pytree like the parameters with a leading
axis of directions); every chunk is then pushed forward with ``jax.jvp`` and tangents of
the state are carried across chunks, so memory does not grow with the number of steps.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any, Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..core import engine
from ..core import rate_problem as rp
from ..core.engine import Aux, RunData, State, StepOptions
from ..core.params import SinterParams
from ..core.particles import Packing
from ..core.grain_growth import make_grain_growth
from ..core.schedule import Schedule
from ..errors import InputError
from .control import OBSERVABLE_UNITS, CellControl, RunResult, StopCondition  # noqa: F401 (re-exported)
from .health import StallCheck
from .neighbours import (DISPLACEMENT, ContactMemory, NeighbourGeometry, Neighbours, listed_pairs, pair_capacity,
                         pair_ends)
from .record import Recorder

__all__ = ["simulate", "simulate_batch", "batch_is_sharded", "CellControl", "StopCondition", "RunResult",
           "NeighbourGeometry", "OBSERVABLE_UNITS"]


# Particles from which the CG products sum pair forces through an ends table (rate_problem.PairList):
# the table saves 8-18 % of a step and costs about 2 s more compilation per chunk, so it pays once
# a run's saved time exceeds that: at N = 1 000 after about 2 500 steps (a step there ~7 ms)
ENDS_TABLE_MIN_PARTICLES = 1000

# XLA options of the compiled chunks. XLA:CPU's tree-reduction rewrite splits every sum longer than
# 32 into a windowed partial sum and a final one: two to four kernels for each of the CG's dot
# products and of the step's pair sums, 113 of the 465 fusions of the dp3D chunk. Without it
# (one kernel per sum, float64 accumulated in order) the chunk compiled 6-14 % faster and ran
# 0-3.5 % faster at N = 400 and 3 200 (bench engine row (h), jaxlib 0.10.2, 2 CPU cores)
CHUNK_COMPILER_OPTIONS = {"xla_disable_hlo_passes": "tree_reduction_rewriter"}


def simulate_batch(packings: Sequence[Packing], params: Sequence[SinterParams], schedules: Sequence[Schedule],
                   cell: CellControl | Sequence[CellControl] = CellControl(),
                   stop: StopCondition | Sequence[StopCondition] = StopCondition(),
                   options: StepOptions = StepOptions(), *, tangents=None, dtype=jnp.float64,
                   skin_fraction: float = 0.3, capacity_multiplier: float = 1.5,
                   on_chunk: Callable | None = None, progress: bool = False,
                   initial_states: Sequence[State] | None = None,
                   initial_ever_keys: Sequence[np.ndarray] | None = None,
                   shard: bool = True, neighbour_geometry: "NeighbourGeometry | None" = None,
                   compact: bool = True, stall: StallCheck | None = StallCheck()) -> list[RunResult]:
    """Run B variants (same particle count) as one vmapped computation.

    Args:
      packings, params, schedules: one per variant (length B). Parameters are SinterParams.
      cell, stop: shared or one per variant.
      options: static numerical options (the neck moments, ``neck_bending``, act only with ``rotations``).
      tangents: optional list (per variant) of SinterParams pytrees with a leading axis of
        directions (k,); derivatives of every observable are returned in ``RunResult.tangents``.
      skin_fraction: neighbour-list skin as a fraction of the mean radius.
      on_chunk: callback(variant_index, new_rows: dict, state: State, ever_keys) after each chunk.
      initial_states / initial_ever_keys: resume from a checkpoint (per variant; a None entry
        starts that variant from its packing).
      shard: when several devices are visible and B is a multiple of their count, the
        variant axis is sharded across them (``jax.sharding.NamedSharding`` on a 1-D mesh);
        results are identical to an unsharded run.
      compact: once a quarter of the batch has finished, the finished variants leave it (the
        chunk is recompiled for the smaller batch): under vmap a finished variant costs as much
        per step as a running one, so a sweep of heating rates would otherwise run every
        variant for as long as the slowest.
      neighbour_geometry: cutoff, skin and minimum pair capacity to use instead of those
        derived from these packings (:func:`neighbour_geometry`). The skin also caps the step
        (a tenth of it per particle), and the capacity sets the padding of every pair sum, so
        a variant run alone reproduces its batched run to round-off only with the batch's
        geometry.
      stall: the stall check (:class:`jaxsinter.run.health.StallCheck`), None to disable.
    Returns:
      one RunResult per variant.
    Raises:
      SolverError: a step's CG solve reached ``options.cg_maxiter`` unconverged, or the state is
        not finite; StallError: the step stayed held by driven pairs (run.health).
    """
    B = len(packings)
    cells, stops = _per_variant(cell, B), _per_variant(stop, B)
    _check_variants(packings, params, schedules, stops)
    params, tangents = _common_structure(params, tangents)
    geo = neighbour_geometry if neighbour_geometry is not None else NeighbourGeometry.of(packings, skin_fraction)
    if geo.r_contact_m < 2.0 * max(float(p.radii_m.max()) for p in packings):
        raise InputError("neighbour_geometry.r_contact_m", geo.r_contact_m, "must be at least twice the largest radius")
    nbr = Neighbours(DISPLACEMENT, packings[0].cell_m, geo.r_contact_m, geo.skin_m, capacity_multiplier, dtype)
    states = [_with_coarsening(initial_states[b], dtype) if initial_states is not None and initial_states[b] is not None
              else _initial_state(p, dtype) for b, p in enumerate(packings)]
    lists = [nbr.allocate(st.s, st.H, p.radii_m) for st, p in zip(states, packings)]
    near = [nbr.near_pairs(nb, st.s, st.H, p.radii_m) for nb, st, p in zip(lists, states, packings)]
    capacity = pair_capacity(max([int(np.ceil(capacity_multiplier * pr.shape[1])) for pr in near] + [int(geo.min_capacity)]))
    memory = ContactMemory(packings[0].n, capacity, initial_ever_keys or [None] * B, capacity_multiplier)
    data = _run_data(packings, schedules, cells, stops, geo, options, dtype)
    batch = _initial_batch(states, lists, near, params, data, tangents, memory, options, dtype, shard)
    recorder = Recorder(packings, stops, data, options, stall, on_chunk, progress)
    # one compilation for every value of the numeric options (they travel in data.numerics)
    chunk_b, chunk_jvp_b = _compiled_chunks(engine.compiled_options(options))
    n_dev = len(jax.devices()) if shard else 1
    batch_sizes, n_rebuilds = [B], 0
    while True:
        rec, rec_t = batch.run_chunk(chunk_b, chunk_jvp_b)
        done = recorder.chunk(batch, rec, rec_t)
        frozen = np.asarray(batch.aux.frozen)
        if done.all():
            for k in range(batch.active.size):
                recorder.leave(batch, k)
            break
        if compact and done.sum() * 4 >= done.size:
            keep = _survivors(done, n_dev)
            if keep.size < batch.active.size:
                for k in np.setdiff1d(np.arange(batch.active.size), keep):
                    recorder.leave(batch, k)
                batch, done, frozen = batch.take(keep), done[keep], frozen[keep]
                batch_sizes.append(int(keep.size))
        if frozen.any():
            n_rebuilds += 1
            batch = _rebuild_neighbours(batch, frozen, done, nbr, memory, packings)
    recorder.close()
    return recorder.results(memory.keys, n_rebuilds, nbr.reallocations, batch_sizes, tangents is not None)


def _per_variant(x, B: int) -> list:
    """A shared cell control or stop condition repeated B times, or the given one per variant."""
    return list(x) if isinstance(x, (list, tuple)) else [x] * B


def _check_variants(packings, params, schedules, stops):
    """InputError unless every variant has a packing, parameters and a schedule, the same particle
    count, parameters for each of its materials and a way to stop."""
    B = len(packings)
    if not (len(params) == len(schedules) == B):
        raise InputError("variants", (len(packings), len(params), len(schedules)),
                         "packings, params and schedules must have the same length")
    N = packings[0].n
    for b, (pk, pr, sched, stop) in enumerate(zip(packings, params, schedules, stops)):
        pk.validate()
        if pk.n != N:
            raise InputError(f"packings[{b}].n", pk.n, f"all variants need the same particle count ({N})")
        M = pr.pair.gamma_s.shape[0]
        if pk.materials.max() >= M:
            raise InputError(f"packings[{b}].materials", int(pk.materials.max()), f"no parameters for material (only {M})")
        if stop.density is None and stop.time_s is None and not np.isfinite(sched.duration_s):
            raise InputError("stop", stop, "needs a density or a time")


def _common_structure(params, tangents):
    """Parameters (and tangents) of one pytree structure for the batch: when some variants carry
    grain growth, the others get its null (k_ref = 0: the factor is exactly 1), their tangents zeros."""
    if all(p.grain is None for p in params):
        return list(params), tangents
    null = make_grain_growth(0.0, 0.0)
    params = [p if p.grain is not None else p._replace(grain=null) for p in params]
    if tangents is not None:
        tangents = [t if t.grain is not None else t._replace(grain=jax.tree_util.tree_map(
            lambda x: jnp.zeros((jnp.shape(t.T_ref)[0],) + jnp.shape(x)), null)) for t in tangents]
    return params, tangents


def _with_coarsening(state: State, dtype) -> State:
    """A given initial state with its coarsening (0 when it has none)."""
    return state if state.coarsening is not None else state._replace(coarsening=jnp.asarray(0.0, dtype))


def _initial_state(p: Packing, dtype) -> State:
    return State(jnp.asarray(p.fractional_positions(), dtype), jnp.asarray(p.cell_m, dtype),
                 jnp.asarray(0.0, dtype), jnp.asarray(0.0, dtype), jnp.asarray(0.0, dtype))


def _pad_rows(t, v, n: int):
    """(t, v) padded to n rows with copies of the last row: no new breakpoint, so a padded variant
    takes exactly the steps it takes alone (the value stays at its last one beyond the table)."""
    t, v = list(t), list(v)
    while len(t) < n:
        t.append(t[-1])
        v.append(v[-1])
    return np.array(t), np.array(v)


def _run_data(packings, schedules, cells, stops, geo: NeighbourGeometry, options: StepOptions,
              dtype) -> list[RunData]:
    """Per-variant static data of the chunk: radii, schedule and strain-rate tables padded to a
    common length, stop targets, boundary conditions, neighbour geometry."""
    K = max(len(s.times_s) for s in schedules)
    hist = [c.history() for c in cells]
    Kr = max(h[0].size for h in hist)
    # gas arrays for every variant when one has gas (a batch stacks one structure); else None
    any_gas = any(c.gas_closure_density is not None for c in cells)
    out = []
    for pk, sched, cell, stop, h in zip(packings, schedules, cells, stops, hist):
        fm, se = cell.arrays(dtype)
        rc, pc = cell.gas_arrays(dtype) if any_gas else (None, None)
        rt, rv = _pad_rows(h[0], h[1], Kr)
        st_t, st_T = _pad_rows(sched.times_s, sched.temperatures_K, K)
        out.append(RunData(
            radii=jnp.asarray(pk.radii_m, dtype), materials=jnp.asarray(pk.materials),
            sched_t=jnp.asarray(st_t, dtype), sched_T=jnp.asarray(st_T, dtype),
            t_end=jnp.asarray(stop.t_end(sched), dtype),
            rho_stop=jnp.asarray(stop.density if stop.density is not None else 2.0, dtype),
            free_mask=fm, sigma_ext=se, strain_rate=jnp.asarray(rv, dtype), strain_rate_t=jnp.asarray(rt, dtype),
            H0=jnp.asarray(pk.cell_m, dtype), r_contact=jnp.asarray(geo.r_contact_m, dtype),
            skin=jnp.asarray(geo.skin_m, dtype), opened_outside=jnp.asarray(0, jnp.int32),
            gas_closure_density=rc, gas_closure_pressure=pc, numerics=engine.step_numerics(options, dtype)))
    return out


def _stack(xs):
    return jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)


@dataclasses.dataclass
class _Batch:
    """Device arrays of the variants still running, stacked along a leading axis in batch order;
    ``active`` holds their original indices and ``lists`` their jax-md neighbour lists."""

    state: State
    aux: Aux
    params: Any
    data: RunData
    idx: Any
    active: np.ndarray
    lists: list
    shard: bool
    tan: Any = None
    tan_params: Any = None
    ends: Any = None  # (B, K, N) ends tables of idx (neighbours.pair_ends)

    def set_pairs(self, idx_np: np.ndarray):
        """The padded pair lists (B, 2, P) on the device(s), with their ends tables from
        ``ENDS_TABLE_MIN_PARTICLES`` particles on (below, the products scatter)."""
        self.idx = self.put(jnp.asarray(idx_np))
        N = self.state.s.shape[1]
        if N >= ENDS_TABLE_MIN_PARTICLES:
            width = 0 if self.ends is None else self.ends.shape[1]
            self.ends = self.put(jnp.asarray(pair_ends(idx_np, N, width)))

    def put(self, tree):
        return _batch_sharder(self.active.size)(tree) if self.shard else tree

    def variant_state(self, k) -> State:
        return jax.tree_util.tree_map(lambda x: x[k], self.state)

    def pairs(self) -> rp.PairList:
        return rp.PairList(self.idx, self.ends)

    def run_chunk(self, chunk_b, chunk_jvp_b):
        """Advance every variant by one compiled chunk; returns (records, tangent records or None)."""
        if self.tan is None:
            self.state, self.aux, rec = chunk_b(self.state, self.aux, self.params, self.data, self.pairs())
            return rec, None
        (self.state, rec), (self.tan, rec_t), self.aux = chunk_jvp_b(
            self.state, self.aux, self.params, self.data, self.pairs(), self.tan, self.tan_params)
        return rec, rec_t

    def take(self, keep: np.ndarray) -> "_Batch":
        """The batch of positions ``keep`` only (the chunk is recompiled for the smaller batch)."""
        sel = jnp.asarray(keep)
        out = dataclasses.replace(self, active=self.active[keep], lists=[self.lists[k] for k in keep])
        take = lambda tree: None if tree is None else out.put(jax.tree_util.tree_map(lambda x: x[sel], tree))  # noqa: E731
        for name in ("state", "aux", "params", "data", "idx", "ends", "tan", "tan_params"):
            setattr(out, name, take(getattr(self, name)))
        return out


def _initial_batch(states, lists, near, params, data, tangents, memory: ContactMemory,
                   options: StepOptions, dtype, shard: bool) -> _Batch:
    """The whole batch on the device(s): states, padded pair lists (the near pairs of each jax-md
    list) with their contact memory, parameters, run data, and zero state tangents when
    derivatives are asked for."""
    B = len(states)
    fresh = [memory.fresh(b, pairs) for b, pairs in enumerate(near)]
    aux = _stack([engine.initial_aux(st, memory.capacity, dtype, options.rotations) for st in states])
    aux = aux._replace(ever=jnp.asarray(np.stack([f[1] for f in fresh])))
    data_b = _stack(data)._replace(opened_outside=jnp.asarray([f[2] for f in fresh], jnp.int32))
    as_dtype = lambda tree: jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), tree)  # noqa: E731
    batch = _Batch(_stack(states), aux, _stack([as_dtype(p) for p in params]), data_b,
                   None, np.arange(B), list(lists), shard)
    for name in ("state", "aux", "params", "data"):
        setattr(batch, name, batch.put(getattr(batch, name)))
    batch.set_pairs(np.stack([f[0] for f in fresh]))
    if tangents is not None:
        tan_params = _stack([as_dtype(t) for t in tangents])
        n_dir = jax.tree_util.tree_leaves(tan_params)[0].shape[1]
        batch.tan = batch.put(jax.tree_util.tree_map(lambda x: jnp.zeros((B, n_dir) + x.shape[1:], dtype), batch.state))
        batch.tan_params = batch.put(tan_params)
    return batch


def _survivors(done: np.ndarray, n_dev: int) -> np.ndarray:
    """Batch positions that stay once finished variants leave (a vmapped step costs the same for a
    finished variant as for a running one): the running ones, padded with finished ones to a
    multiple of the device count."""
    keep = list(np.flatnonzero(~done))
    spare = list(np.flatnonzero(done))
    while n_dev > 1 and len(keep) % n_dev and spare:
        keep.append(spare.pop())
    return np.array(sorted(keep))


def _rebuild_neighbours(batch: _Batch, frozen, done, nbr: Neighbours, memory: ContactMemory, packings) -> _Batch:
    """Rebuild the lists of the variants frozen for a rebuild, grow the common capacity if a list
    needs more, re-pad the pair lists (carrying contact memory over) and unfreeze them."""
    new_lists = list(batch.lists)
    idx_np, ever_np = np.asarray(batch.idx), np.asarray(batch.aux.ever)
    # a variant that is not rebuilt keeps its pairs (its skin test refers to its last rebuild)
    near = [listed_pairs(idx_np[k], packings[0].n) for k in range(batch.active.size)]
    for k in np.flatnonzero(frozen & ~done):
        st = batch.variant_state(k)
        radii = packings[batch.active[k]].radii_m
        new_lists[k] = nbr.rebuild(st.s, st.H, batch.lists[k], radii)
        near[k] = nbr.near_pairs(new_lists[k], st.s, st.H, radii)
    occupancy_grew = not memory.fits(max(pr.shape[1] for pr in near))
    opened = np.asarray(batch.data.opened_outside)
    idx_list, ever_list, outside = [], [], []
    for k, b in enumerate(batch.active):
        if (frozen[k] and not done[k]) or occupancy_grew:
            i, e, o = memory.fresh(b, near[k], idx_np[k], ever_np[k])
        else:
            i, e, o = idx_np[k], ever_np[k], int(opened[k])
        idx_list.append(i); ever_list.append(e); outside.append(o)
    batch.lists = new_lists
    batch.set_pairs(np.stack(idx_list))
    f = jnp.asarray(frozen)[:, None, None]
    aux = batch.aux._replace(ever=jnp.asarray(np.stack(ever_list)), s_ref=jnp.where(f, batch.state.s, batch.aux.s_ref),
                             H_ref=jnp.where(f, batch.state.H, batch.aux.H_ref), frozen=jnp.zeros_like(batch.aux.frozen))
    batch.data = batch.put(batch.data._replace(opened_outside=jnp.asarray(outside, jnp.int32)))
    batch.aux = batch.put(aux)
    return batch


@functools.lru_cache(maxsize=16)
def _compiled_chunks(options: StepOptions):
    """(chunk_b, chunk_jvp_b): jit(vmap) of a chunk over variants, and its forward-mode version."""
    chunk = engine.make_chunk(options)
    chunk_b = jax.jit(jax.vmap(chunk), compiler_options=CHUNK_COMPILER_OPTIONS)

    def chunk_jvp_one(st, ax, pr, dt, ix, st_t, pr_t):
        def f(s, p):
            s2, a2, rec = chunk(s, ax, p, dt, ix)
            return (s2, rec), a2

        def one_dir(s_t, p_t):
            return jax.jvp(f, (st, pr), (s_t, p_t), has_aux=True)

        # primal outputs do not depend on the direction, but the CG iteration counts of the
        # tangent solves make them batched: keep direction 0 of every primal output
        primal, tang, aux = jax.vmap(one_dir)(st_t, pr_t)
        first = lambda tree: jax.tree_util.tree_map(lambda x: x[0], tree)
        return first(primal), tang, first(aux)

    return chunk_b, jax.jit(jax.vmap(chunk_jvp_one), compiler_options=CHUNK_COMPILER_OPTIONS)


def batch_is_sharded(B: int) -> bool:
    """True when a batch of B variants is sharded by :func:`simulate_batch` (several devices dividing B)."""
    n = len(jax.devices())
    return n >= 2 and B % n == 0


def _batch_sharder(B: int):
    """device_put every leaf with its leading (variant) axis sharded over all devices, if they divide B."""
    devices = jax.devices()
    if not batch_is_sharded(B):
        return lambda tree: tree
    from jax.sharding import Mesh, NamedSharding, PartitionSpec

    mesh = Mesh(np.array(devices), ("variant",))
    sharding = NamedSharding(mesh, PartitionSpec("variant"))
    return lambda tree: jax.tree_util.tree_map(lambda x: jax.device_put(x, sharding), tree)


def simulate(packing: Packing, params: SinterParams, schedule: Schedule, cell: CellControl = CellControl(),
             stop: StopCondition = StopCondition(), options: StepOptions = StepOptions(), *, tangents=None,
             dtype=jnp.float64, progress: bool = False, on_chunk: Callable | None = None,
             initial_state: State | None = None, initial_ever_keys=None,
             stall: StallCheck | None = StallCheck()) -> RunResult:
    """Run one packing (see :func:`simulate_batch`)."""
    return simulate_batch([packing], [params], [schedule], cell, stop, options,
                          tangents=None if tangents is None else [tangents], dtype=dtype, progress=progress,
                          on_chunk=on_chunk, initial_states=None if initial_state is None else [initial_state],
                          initial_ever_keys=None if initial_ever_keys is None else [initial_ever_keys],
                          stall=stall)[0]
