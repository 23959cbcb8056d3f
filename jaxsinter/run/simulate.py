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
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition, space

from ..core import engine
from ..core.engine import Aux, RunData, State, StepOptions
from ..errors import InputError, NeighborListError
from .health import StallCheck, StallDetector, check_chunk, limit_particles, limit_summary, limit_table
from ..core.params import SinterParams
from ..core.particles import Packing
from ..core.periodic import fractional_displacement
from ..core.rate_problem import VOIGT
from ..core.schedule import Schedule

OBSERVABLE_UNITS = {
    "time_s": "s",
    "temperature_K": "K",
    "theta": "m^6 J^-1 (int Delta_b dt of material pair (0,0))",
    "relative_density": "1",
    "strain_xx": "1 (log strain of cell vector 1)",
    "strain_yy": "1 (log strain of cell vector 2)",
    "strain_zz": "1 (log strain of cell vector 3)",
    **{f"stress_{k}_Pa": "Pa (tension positive)" for k in VOIGT},
    "coordination": "1",
    "neck_ratio": "1 (mean a / min(R_i, R_j) over contacts)",
    "n_contacts": "1",
    "n_opened": "1",
    "dissipation_W": "W",
    "sintering_power_W": "W",
    "cg_iterations": "1",
    "cg_residual": "1",
    "dt_s": "s",
    "limit_kind": "1 (what set the step: index into engine.LIMIT_KINDS)",
    "limit_i": "1 (particle index of the pair or particle that set the step, -1 if none)",
    "limit_j": "1 (second particle of the pair that set the step, -1 if none)",
    "limit_excess": "1 (indentation rate of the limiting pair / its free-pair growth rate; nan if no pair)",
}


@dataclasses.dataclass(frozen=True)
class CellControl:
    """Per Voigt component (xx, yy, zz, yz, xz, xy): prescribed stress or prescribed strain rate.

    Attributes:
      stress_controlled: 6 bools; True = the component's stress is prescribed.
      stress_Pa: prescribed stresses (Pa, tension positive) where stress-controlled.
      strain_rate_per_s: constant prescribed strain rates (1/s) elsewhere, or
      strain_rate_times_s + strain_rate_history_per_s: a piecewise-linear history of the
        prescribed strain rates: times (K,) in s and rates (K, 6) in 1/s (e.g. the free shrinkage
        of the layers that constrain a film); constant beyond the last time.
    """

    stress_controlled: tuple = (True,) * 6
    stress_Pa: tuple = (0.0,) * 6
    strain_rate_per_s: tuple = (0.0,) * 6
    strain_rate_times_s: tuple = ()
    strain_rate_history_per_s: tuple = ()

    @staticmethod
    def free() -> "CellControl":
        """Free sintering: zero macroscopic stress in every component (cell deforms as a full matrix)."""
        return CellControl()

    @staticmethod
    def constrained_layer(normal: str = "z") -> "CellControl":
        """Constrained layer: zero in-plane strain rates (incl. in-plane shear), zero out-of-plane stresses."""
        axis = "xyz".index(normal)
        ctrl = tuple("xyz"[axis] in k for k in VOIGT)
        return CellControl(ctrl, (0.0,) * 6, (0.0,) * 6)

    def history(self):
        """(times (K,), rates (K, 6)) of the prescribed strain rates."""
        if self.strain_rate_times_s:
            t = np.asarray(self.strain_rate_times_s, float)
            r = np.asarray(self.strain_rate_history_per_s, float)
            if r.shape != (t.size, 6):
                raise InputError("cell.strain_rate_history_per_s", r.shape, f"must be ({t.size}, 6)")
            if t.size > 1 and (np.diff(t) <= 0).any():
                raise InputError("cell.strain_rate_times_s", t.tolist(), "times must increase strictly")
            if not np.isfinite(r).all():
                raise InputError("cell.strain_rate_history_per_s", r.tolist(), "rates must be finite")
            return t, r
        r = np.asarray(self.strain_rate_per_s, float)
        return np.array([0.0]), r[None, :]

    def arrays(self, dtype):
        return (jnp.asarray(np.array(self.stress_controlled, dtype=float), dtype),
                jnp.asarray(np.array(self.stress_Pa, dtype=float), dtype))


@dataclasses.dataclass(frozen=True)
class StopCondition:
    """Stop at relative density >= ``density`` or time >= ``time_s`` (s), whichever first.

    ``time_s=None`` means the end of the schedule unless a density is given (then the last
    temperature is held until the density is reached, at most ``max_steps`` steps).
    """

    density: float | None = None
    time_s: float | None = None
    max_steps: int = 200_000

    def t_end(self, schedule: Schedule) -> float:
        if self.time_s is not None:
            if not self.time_s > 0:
                raise InputError("stop.time_s", self.time_s, "must be > 0 s")
            return float(self.time_s)
        if self.density is not None:
            if not 0 < self.density < 1:
                raise InputError("stop.density", self.density, "relative density must be in (0, 1)")
            return float("inf")
        return schedule.duration_s


@dataclasses.dataclass
class RunResult:
    """Observables (name -> (steps,) arrays, units in OBSERVABLE_UNITS), final state and tangents.

    ``tangents`` (when requested) maps observable name -> (directions, steps) derivatives, and
    ``final_tangent`` is the State tangent (leading axis of directions).
    """

    observables: dict
    final_state: State
    final_packing: Packing
    n_steps: int
    n_rebuilds: int
    n_reallocations: int
    tangents: dict | None = None
    final_tangent: State | None = None
    ever_contact_keys: np.ndarray | None = None
    batch_sizes: tuple = ()  # sizes the vmapped batch ran at (it shrinks as variants finish)

    def at_times(self, times_s, name="relative_density"):
        """Linear interpolation of an observable at given times (s)."""
        return np.interp(times_s, self.observables["time_s"], self.observables[name])

    def step_limits(self) -> dict:
        """{(limit kind, size class of the limiting pair): share of steps} (health.limit_table)."""
        return limit_table(self.observables, self.final_packing.radii_m)


def _record_columns(rec: dict) -> dict:
    """Flatten a (..., steps) record dict into named 1-D observables."""
    out = {}
    for k, v in rec.items():
        if k == "valid":
            continue
        v = np.asarray(v)
        if k == "strain":
            for a, ax in enumerate("xyz"):
                out[f"strain_{ax}{ax}"] = v[..., a]
        elif k == "stress_Pa":
            for a, comp in enumerate(VOIGT):
                out[f"stress_{comp}_Pa"] = v[..., a]
        else:
            out[k] = v
    return out


@dataclasses.dataclass(frozen=True)
class NeighbourGeometry:
    """Neighbour-list geometry shared by a batch: cutoff r_contact_m (m), skin_m (m), min_capacity (pairs)."""

    r_contact_m: float
    skin_m: float
    min_capacity: int = 0

    @staticmethod
    def of(packings: Sequence[Packing], skin_fraction: float = 0.3, min_capacity: int = 0) -> "NeighbourGeometry":
        """Cutoff 2 r_max (1 + 1e-6) and skin ``skin_fraction`` x mean radius over all packings."""
        rmax = max(float(p.radii_m.max()) for p in packings)
        rmean = float(np.mean([p.radii_m.mean() for p in packings]))
        return NeighbourGeometry(2.0 * rmax * (1.0 + 1e-6), skin_fraction * rmean, int(min_capacity))

    def with_capacity_for(self, packings: Sequence[Packing], multiplier: float = 2.0) -> "NeighbourGeometry":
        """The same geometry with ``min_capacity`` = multiplier x the most candidate pairs
        (centres closer than r_contact + skin, KD-tree on the host) of any of the packings."""
        from ..core.particles import pair_overlaps

        reach = 0.5 * (self.r_contact_m + self.skin_m)
        most = max(pair_overlaps(p.positions_m, np.full(p.n, reach), p.cell_m)[0].size for p in packings)
        return dataclasses.replace(self, min_capacity=int(np.ceil(multiplier * most)) + 16)


class _Neighbours:
    """Per-variant jax-md neighbour lists padded to a common capacity (host object)."""

    def __init__(self, displacement, H0, r_contact, skin, capacity_multiplier, dtype):
        make = lambda disable: partition.neighbor_list(
            displacement, jnp.asarray(H0, dtype), r_cutoff=jnp.asarray(r_contact, dtype),
            dr_threshold=jnp.asarray(skin, dtype), fractional_coordinates=True,
            format=partition.OrderedSparse, capacity_multiplier=capacity_multiplier, disable_cell_list=disable)
        self.fns = make(False)
        self._make = make
        self.reallocations = 0
        self.brute_force = False
        self._update = jax.jit(lambda s, nb, H: nb.update(s, box=H))

    def allocate(self, s, H, radii):
        """Allocate on the host; checked against a KD-tree so that no contact is ever missing."""
        nb = self.fns.allocate(s, box=H)
        if nb.did_buffer_overflow:
            raise NeighborListError("neighbour list overflowed at allocation")
        if not self.brute_force and not _holds(s, H, nb, radii):
            # never drop contacts: fall back to jax-md's O(N^2) candidate search
            self.fns, self.brute_force = self._make(True), True
            nb = self.fns.allocate(s, box=H)
        if not _holds(s, H, nb, radii):
            raise NeighborListError("neighbour list misses overlapping pairs even without a cell list")
        return nb

    def rebuild(self, s, H, nb, radii):
        """Forced rebuild: jax-md's own skin test ignores cell deformation in fractional mode."""
        forced = dataclasses.replace(nb, reference_position=jnp.mod(s + 0.5, 1.0))
        new = self._update(s, forced, H)
        # Not checked: new.malformed_box. jax-md 0.2.29 sets MALFORMED_BOX when the box *is* upper
        # triangular (inverted predicate in neighbor_list_fn); our cell is upper triangular by construction.
        if bool(new.did_buffer_overflow) or bool(new.cell_size_too_small):
            self.reallocations += 1
            new = self.allocate(s, H, radii)
        return new

    def padded(self, nb, capacity, N):
        idx = np.asarray(nb.idx)
        P = idx.shape[1]
        if P > capacity:
            raise NeighborListError(f"pair list of {P} exceeds capacity {capacity}")
        out = np.full((2, capacity), N, dtype=np.int32)
        out[:, :P] = idx
        return out


def _holds(s, H, nb, radii) -> bool:
    """True when every pair with R_i + R_j > d (KD-tree, minimum image) is listed in ``nb``."""
    if radii is None:
        return True
    from ..core.particles import pair_overlaps

    s = np.asarray(s)
    H = np.asarray(H)
    i, j, _ = pair_overlaps(s @ H.T, radii, H)
    if i.size == 0:
        return True
    N = s.shape[0]
    idx = np.asarray(nb.idx)
    ok = idx[0] < N
    listed = np.minimum(idx[0][ok], idx[1][ok]).astype(np.int64) * N + np.maximum(idx[0][ok], idx[1][ok])
    want = np.minimum(i, j).astype(np.int64) * N + np.maximum(i, j)
    return bool(np.all(np.isin(want, listed)))


def _coordination(st: State, radii) -> np.ndarray:
    """(N,) contacts per particle (KD-tree overlaps of the state, on the host)."""
    from ..core.particles import pair_overlaps

    H = np.asarray(st.H)
    i, j, _ = pair_overlaps(np.asarray(st.s) @ H.T, radii, H)
    return np.bincount(np.concatenate([i, j]).astype(np.int64), minlength=radii.size)


def _pair_keys(idx, N):
    idx = np.asarray(idx)
    ok = idx[0] < N
    return idx[0][ok].astype(np.int64) * N + idx[1][ok], ok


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
    if not (len(params) == len(schedules) == B):
        raise InputError("variants", (len(packings), len(params), len(schedules)),
                         "packings, params and schedules must have the same length")
    cells = list(cell) if isinstance(cell, (list, tuple)) else [cell] * B
    stops = list(stop) if isinstance(stop, (list, tuple)) else [stop] * B
    N = packings[0].n
    for b, p in enumerate(packings):
        p.validate()
        if p.n != N:
            raise InputError(f"packings[{b}].n", p.n, f"all variants need the same particle count ({N})")
    for b, (pk, pr) in enumerate(zip(packings, params)):
        M = pr.pair.gamma_s.shape[0]
        if pk.materials.max() >= M:
            raise InputError(f"packings[{b}].materials", int(pk.materials.max()), f"no parameters for material (only {M})")
        for s in (stops[b],):
            if s.density is None and s.time_s is None and not np.isfinite(schedules[b].duration_s):
                raise InputError("stop", s, "needs a density or a time")

    K = max(len(s.times_s) for s in schedules)

    def pad_sched(s: Schedule):
        # pad with copies of the last breakpoint: no new breakpoint, so a padded variant takes
        # exactly the steps it takes alone (T stays at its last value beyond the schedule)
        t, T = list(s.times_s), list(s.temperatures_K)
        while len(t) < K:
            t.append(t[-1])
            T.append(T[-1])
        return np.array(t), np.array(T)

    geo = neighbour_geometry if neighbour_geometry is not None else NeighbourGeometry.of(packings, skin_fraction)
    r_contact, skin = geo.r_contact_m, geo.skin_m
    if r_contact < 2.0 * max(float(p.radii_m.max()) for p in packings):
        raise InputError("neighbour_geometry.r_contact_m", r_contact, "must be at least twice the largest radius")
    H0 = packings[0].cell_m
    nbr = _Neighbours(_DISPLACEMENT, H0, r_contact, skin, capacity_multiplier, dtype)

    states, lists = [], []
    for b, p in enumerate(packings):
        st = initial_states[b] if initial_states is not None and initial_states[b] is not None else State(
            jnp.asarray(p.fractional_positions(), dtype), jnp.asarray(p.cell_m, dtype),
            jnp.asarray(0.0, dtype), jnp.asarray(0.0, dtype))
        states.append(st)
        lists.append(nbr.allocate(st.s, st.H, p.radii_m))
    capacity = max([int(nb.idx.shape[1]) for nb in lists] + [int(geo.min_capacity)])
    ever_keys = [np.asarray(k, np.int64) if k is not None else np.zeros(0, np.int64)
                 for k in (initial_ever_keys or [None] * B)]

    hist = [c.history() for c in cells]
    Kr = max(h[0].size for h in hist)

    def pad_hist(h):
        t, r = list(h[0]), list(h[1])
        while len(t) < Kr:
            t.append(t[-1])
            r.append(r[-1])
        return np.array(t), np.array(r)

    data_list = []
    for b in range(B):
        fm, se = cells[b].arrays(dtype)
        rt, rv = pad_hist(hist[b])
        st_t, st_T = pad_sched(schedules[b])
        data_list.append(RunData(
            radii=jnp.asarray(packings[b].radii_m, dtype), materials=jnp.asarray(packings[b].materials),
            sched_t=jnp.asarray(st_t, dtype), sched_T=jnp.asarray(st_T, dtype),
            t_end=jnp.asarray(stops[b].t_end(schedules[b]), dtype),
            rho_stop=jnp.asarray(stops[b].density if stops[b].density is not None else 2.0, dtype),
            free_mask=fm, sigma_ext=se, strain_rate=jnp.asarray(rv, dtype), strain_rate_t=jnp.asarray(rt, dtype), H0=jnp.asarray(packings[b].cell_m, dtype),
            r_contact=jnp.asarray(r_contact, dtype), skin=jnp.asarray(skin, dtype),
            opened_outside=jnp.asarray(0, jnp.int32)))

    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)
    params_b = stack([jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), p) for p in params])
    state_b = stack(states)

    def fresh_idx_and_ever(b, nb, old_idx, old_ever):
        """Padded idx for variant b and contact memory carried to the new pairs."""
        if old_idx is not None:
            keys, ok = _pair_keys(old_idx, N)
            ev = np.asarray(old_ever)[ok]
            ever_keys[b] = np.union1d(ever_keys[b], keys[ev])
        idx = nbr.padded(nb, capacity, N)
        keys, ok = _pair_keys(idx, N)
        ever = np.zeros(capacity, bool)
        ever[np.flatnonzero(ok)] = np.isin(keys, ever_keys[b])
        outside = int(np.sum(~np.isin(ever_keys[b], keys)))
        return idx, ever, outside

    idx_list, ever_list, outside = [], [], []
    for b in range(B):
        i, e, o = fresh_idx_and_ever(b, lists[b], None, None)
        idx_list.append(i); ever_list.append(e); outside.append(o)
    idx_b = jnp.asarray(np.stack(idx_list))
    if shard:
        idx_b = _batch_sharder(B)(idx_b)
    aux_b = stack([engine.initial_aux(states[b], capacity, dtype, options.rotations) for b in range(B)])
    aux_b = aux_b._replace(ever=jnp.asarray(np.stack(ever_list)))
    data_b = stack(data_list)._replace(opened_outside=jnp.asarray(outside, jnp.int32))

    put = _batch_sharder(B) if shard else (lambda x: x)
    state_b, aux_b, params_b, data_b = put(state_b), put(aux_b), put(params_b), put(data_b)

    chunk_b, chunk_jvp_b = _compiled_chunks(options)
    tan_b = None
    if tangents is not None:
        tan_params_b = stack([jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype), t) for t in tangents])
        n_dir = jax.tree_util.tree_leaves(tan_params_b)[0].shape[1]
        tan_b = put(jax.tree_util.tree_map(lambda x: jnp.zeros((B, n_dir) + x.shape[1:], dtype), state_b))
        tan_params_b = put(tan_params_b)

    rows = [dict() for _ in range(B)]
    tan_rows = [dict() for _ in range(B)]
    n_rebuilds = 0
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=100, unit="%", desc="sintering")
    total_steps = np.zeros(B, int)
    max_steps = np.array([s.max_steps for s in stops])
    # ``active``: original indices of the variants still in the (compacted) batch, in batch order
    active = np.arange(B)
    final = {}  # original index -> (state, ever keys) of a variant that left the batch
    n_dev = len(jax.devices()) if shard else 1
    batch_sizes = [B]
    stalls = StallDetector(stall, [p.radii_m for p in packings])
    held = ""

    def leave(k):
        """Keep the final state, contact keys and tangent of batch position k (current batch)."""
        final[active[k]] = (jax.tree_util.tree_map(lambda x: x[k], state_b), ever_keys_of(k, idx_b, aux_b),
                            None if tan_b is None else jax.tree_util.tree_map(lambda x: x[k], tan_b))

    while True:
        if tan_b is None:
            state_b, aux_b, rec = chunk_b(state_b, aux_b, params_b, data_b, idx_b)
        else:
            (state_b, rec), (tan_b, rec_t), aux_b = chunk_jvp_b(state_b, aux_b, params_b, data_b, idx_b,
                                                                tan_b, tan_params_b)
        valid = np.asarray(rec["valid"])
        cols = _record_columns(jax.device_get(rec))
        tcols = _record_columns(jax.device_get(rec_t)) if tan_b is not None else None
        idx_np = np.asarray(idx_b)
        for k, b in enumerate(active):
            new = limit_particles({name: v[k][valid[k]] for name, v in cols.items()}, idx_np[k])
            st_k = jax.tree_util.tree_map(lambda x: x[k], state_b)
            for name, v in new.items():
                rows[b].setdefault(name, []).append(v)
            if tcols is not None:
                for name, v in tcols.items():
                    if np.asarray(v).dtype.kind == "f":
                        tan_rows[b].setdefault(name, []).append(np.asarray(v)[k][:, valid[k]])
            if on_chunk is not None and valid[k].any():
                on_chunk(b, new, st_k, ever_keys_of(k, idx_b, aux_b))
            total_steps[b] += valid[k].sum()
            # after on_chunk, so that a run file keeps the chunk that failed
            check_chunk(b, new, st_k, options.cg_maxiter, options.cg_tol, options.cg_fixed_iterations)
            stalls.update(b, new, lambda: _coordination(st_k, packings[b].radii_m))
            held = limit_summary(new, packings[b].radii_m) or held
        done = np.asarray(aux_b.done) | (total_steps[active] >= max_steps[active])
        frozen = np.asarray(aux_b.frozen)
        if bar is not None:
            last = [r["relative_density"][-1][-1] if r.get("relative_density") and len(r["relative_density"][-1]) else np.nan
                    for r in rows]
            bar.set_postfix(density=f"{np.nanmean(last):.4f}", steps=int(total_steps.sum()), step_set_by=held)
            frac = min(100, int(100 * np.mean([_progress(rows[b], stops[b], data_list[b]) for b in range(B)])))
            bar.update(max(0, frac - bar.n))
        if done.all():
            for k in range(active.size):
                leave(k)
            break
        if compact and done.sum() * 4 >= done.size:
            # finished variants leave the batch (a vmapped step costs the same for a finished
            # variant as for a running one); the batch keeps a multiple of the device count
            keep = list(np.flatnonzero(~done))
            spare = [k for k in np.flatnonzero(done)]
            while n_dev > 1 and len(keep) % n_dev and spare:
                keep.append(spare.pop())
            keep = np.array(sorted(keep))
        if compact and done.sum() * 4 >= done.size and keep.size < active.size:
            for k in np.setdiff1d(np.arange(active.size), keep):
                leave(k)
            sel = jnp.asarray(keep)
            put = _batch_sharder(keep.size) if shard else (lambda x: x)
            take = lambda tree: put(jax.tree_util.tree_map(lambda x: x[sel], tree))  # noqa: E731
            state_b, aux_b, params_b, data_b, idx_b = (take(state_b), take(aux_b), take(params_b), take(data_b),
                                                       take(idx_b))
            if tan_b is not None:
                tan_b, tan_params_b = take(tan_b), take(tan_params_b)
            active, done, frozen = active[keep], done[keep], frozen[keep]
            lists = [lists[k] for k in keep]
            batch_sizes.append(int(keep.size))
        if frozen.any():
            n_rebuilds += 1
            new_lists = list(lists)
            for k in np.flatnonzero(frozen & ~done):
                b = active[k]
                st = jax.tree_util.tree_map(lambda x: x[k], state_b)
                new_lists[k] = nbr.rebuild(st.s, st.H, lists[k], packings[b].radii_m)
            need = max(int(nb.idx.shape[1]) for nb in new_lists)
            occupancy_grew = need > capacity
            if occupancy_grew:
                capacity = int(need)
            idx_np = np.asarray(idx_b)
            ever_np = np.asarray(aux_b.ever)
            idx_list, ever_list, outside = [], [], []
            for k, b in enumerate(active):
                if (frozen[k] and not done[k]) or occupancy_grew:
                    i, e, o = fresh_idx_and_ever(b, new_lists[k], idx_np[k], ever_np[k])
                else:
                    i = idx_np[k]
                    e = ever_np[k]
                    o = int(np.asarray(data_b.opened_outside)[k])
                idx_list.append(i); ever_list.append(e); outside.append(o)
            lists = new_lists
            put = _batch_sharder(active.size) if shard else (lambda x: x)
            idx_b = put(jnp.asarray(np.stack(idx_list)))
            s_ref = jnp.where(jnp.asarray(frozen)[:, None, None], state_b.s, aux_b.s_ref)
            H_ref = jnp.where(jnp.asarray(frozen)[:, None, None], state_b.H, aux_b.H_ref)
            aux_b = aux_b._replace(ever=jnp.asarray(np.stack(ever_list)), s_ref=s_ref, H_ref=H_ref,
                                   frozen=jnp.zeros_like(aux_b.frozen))
            data_b = put(data_b._replace(opened_outside=jnp.asarray(outside, jnp.int32)))
            aux_b = put(aux_b)
    if bar is not None:
        bar.close()

    results = []
    for b in range(B):
        obs = {k: np.concatenate(v) for k, v in rows[b].items()}
        # append the final state as the last row of the state observables
        st, ev_keys, final_t = final[b]
        obs = _append_final(obs, st, data_list[b])
        tang = None
        if tan_b is not None:
            tang = {k: np.concatenate(v, axis=1) for k, v in tan_rows[b].items()}
            tang = _append_final_tangent(tang, st, final_t, data_list[b])
        H = np.asarray(st.H)
        final_packing = Packing(np.asarray(st.s) @ H.T, packings[b].radii_m, H, packings[b].materials,
                                packings[b].material_names)
        results.append(RunResult(obs, st, final_packing, int(total_steps[b]), n_rebuilds, nbr.reallocations,
                                 tang, final_t, np.union1d(ever_keys[b], ev_keys), tuple(batch_sizes)))
    return results


# The displacement takes the current cell as the ``box`` keyword, so one function serves the
# neighbour lists of every cell (not jax-md's periodic_general: see jaxsinter/core/periodic.py).
_DISPLACEMENT = fractional_displacement


@functools.lru_cache(maxsize=16)
def _compiled_chunks(options: StepOptions):
    """(chunk_b, chunk_jvp_b): jit(vmap) of a chunk over variants, and its forward-mode version."""
    chunk = engine.make_chunk(options)
    chunk_b = jax.jit(jax.vmap(chunk))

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

    return chunk_b, jax.jit(jax.vmap(chunk_jvp_one))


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


def ever_keys_of(b, idx_b, aux_b):
    keys, ok = _pair_keys(np.asarray(idx_b[b]), aux_b.s_ref.shape[1])
    return keys[np.asarray(aux_b.ever[b])[ok]]


def _progress(rows, stop, data):
    if not rows.get("time_s"):
        return 0.0
    t = rows["time_s"][-1][-1] if len(rows["time_s"][-1]) else 0.0
    rho = rows["relative_density"][-1][-1] if len(rows["relative_density"][-1]) else 0.0
    f = 0.0
    if np.isfinite(float(data.t_end)):
        f = max(f, t / float(data.t_end))
    if stop.density is not None:
        rho0 = rows["relative_density"][0][0] if len(rows["relative_density"][0]) else rho
        f = max(f, (rho - rho0) / max(stop.density - rho0, 1e-12))
    return float(np.clip(f, 0, 1))


def _final_state_values(st: State, data: RunData):
    H = st.H
    rho = engine.relative_density(H, data.radii)
    strain = jnp.log(jnp.linalg.norm(H, axis=0) / jnp.linalg.norm(data.H0, axis=0))
    return dict(time_s=st.t, theta=st.theta, relative_density=rho, strain_xx=strain[0], strain_yy=strain[1],
                strain_zz=strain[2])


def _append_final(obs, st, data):
    vals = _final_state_values(st, data)
    out = {}
    for k, v in obs.items():
        if k in vals:
            out[k] = np.append(v, float(vals[k]))
        elif k == "temperature_K":
            T, _, _ = engine.schedule_segment(st.t, data.sched_t, data.sched_T)
            out[k] = np.append(v, float(T))
        else:
            out[k] = np.append(v, v[-1] if v.size else np.nan)
    return out


def _append_final_tangent(tang, st, st_t, data):
    def f(s):
        return _final_state_values(s, data)

    _, jv = jax.vmap(lambda t: jax.jvp(f, (st,), (t,)), out_axes=(None, 0))(st_t)
    out = {}
    for k, v in tang.items():
        if k in jv:
            out[k] = np.concatenate([v, np.asarray(jv[k])[:, None]], axis=1)
        else:
            out[k] = np.concatenate([v, v[:, -1:]], axis=1)
    return out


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
