"""Neighbour lists of a batch: per-variant jax-md lists, checked against a KD-tree so that no contact
is ever missing, cut to the pairs within a skin of contact and padded to a common capacity, and the
contact memory (which pairs were ever in contact) carried over from one list to the next when a list
is rebuilt."""
from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition

from ..core.engine import State
from ..core.padding import capacity_class
from ..core.particles import Packing, pair_overlaps
from ..core.periodic import fractional_displacement
from ..errors import NeighborListError

# The displacement takes the current cell as the ``box`` keyword, so one function serves the
# neighbour lists of every cell (not jax-md's periodic_general: see jaxsinter/core/periodic.py).
DISPLACEMENT = fractional_displacement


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
        """The same geometry with ``min_capacity`` = multiplier x the most pairs that enter the
        step (centres closer than R_i + R_j + skin, :meth:`Neighbours.near_pairs`; KD-tree on
        the host) of any of the packings."""
        most = max(pair_overlaps(p.positions_m, p.radii_m + 0.5 * self.skin_m, p.cell_m)[0].size for p in packings)
        return dataclasses.replace(self, min_capacity=int(np.ceil(multiplier * most)) + 16)


_LIST_FUNCTIONS: dict = {}
_CELL_LIST_FUNCTIONS: dict = {}
_KEPT = 256  # geometries kept per table (oldest dropped first): a process's runs rarely have more


def _memo(table: dict, key, make):
    if key not in table:
        if len(table) >= _KEPT:
            table.pop(next(iter(table)))
        table[key] = make()
    return table[key]


def list_functions(displacement, H0, r_contact, skin, capacity_multiplier, dtype, disable_cell_list: bool):
    """jax-md's neighbour-list functions for one geometry (cutoff r_contact m, skin m), made once
    per process and shared by every run with that geometry.

    jax-md jits its candidate and pruning functions inside ``partition.neighbor_list``, with the
    cutoff as a constant: a fresh set per run compiled them again on every allocation (0.79 s of
    a 1.13 s, 100-step run of the 400-particle dp3D packing, measured). ``H0`` is only jax-md's
    default box for calls without ``box=``, which :class:`Neighbours` never makes, so it is not
    part of the key."""
    key = (displacement, float(r_contact), float(skin), float(capacity_multiplier), jnp.dtype(dtype).name,
           bool(disable_cell_list))
    return _memo(_LIST_FUNCTIONS, key, lambda: partition.neighbor_list(
        displacement, jnp.asarray(H0, dtype), r_cutoff=jnp.asarray(r_contact, dtype),
        dr_threshold=jnp.asarray(skin, dtype), fractional_coordinates=True, format=partition.OrderedSparse,
        capacity_multiplier=capacity_multiplier, disable_cell_list=disable_cell_list))


def shared_cell_list(nb, capacity_multiplier):
    """``nb`` with its cell-list functions replaced by the process-wide ones of its cell size.

    jax-md makes new cell-list functions at every allocation (``partition.cell_list(1.0,
    cell_size, capacity_multiplier)`` in fractional coordinates) and keeps them in the list's
    static fields, which key the compiled rebuild: every run's first rebuild compiled it again
    (1.1 s for the dp3D packing, measured). The same arguments give the same functions, so one
    set per (cell size, multiplier) serves every list with that cell size."""
    if nb.cell_list_fn is None:
        return nb
    size = np.asarray(nb.cell_size)
    key = (size.dtype.str, size.shape, size.tobytes(), float(capacity_multiplier))
    fns = _memo(_CELL_LIST_FUNCTIONS, key, lambda: partition.cell_list(1.0, nb.cell_size, capacity_multiplier))
    return dataclasses.replace(nb, cell_list_fn=fns)


# one compiled rebuild per list layout, shared by all runs (jit keys on the list's static fields)
_update = jax.jit(lambda s, nb, H: nb.update(s, box=H))


class Neighbours:
    """Per-variant jax-md neighbour lists padded to a common capacity (host object)."""

    def __init__(self, displacement, H0, r_contact, skin, capacity_multiplier, dtype):
        self._make = lambda disable: list_functions(displacement, H0, r_contact, skin, capacity_multiplier,
                                                    dtype, disable)
        self.fns = self._make(False)
        self.capacity_multiplier = float(capacity_multiplier)
        self.skin = float(skin)
        self.reallocations = 0
        self.brute_force = False

    def _allocate_list(self, s, H):
        return shared_cell_list(self.fns.allocate(s, box=H), self.capacity_multiplier)

    def allocate(self, s, H, radii):
        """Allocate on the host; checked against a KD-tree so that no contact is ever missing."""
        nb = self._allocate_list(s, H)
        if nb.did_buffer_overflow:
            raise NeighborListError("neighbour list overflowed at allocation")
        if not self.brute_force and not holds(s, H, nb, radii):
            # never drop contacts: fall back to jax-md's O(N^2) candidate search
            self.fns, self.brute_force = self._make(True), True
            nb = self._allocate_list(s, H)
        if not holds(s, H, nb, radii):
            raise NeighborListError("neighbour list misses overlapping pairs even without a cell list")
        return nb

    def rebuild(self, s, H, nb, radii):
        """Forced rebuild: jax-md's own skin test ignores cell deformation in fractional mode."""
        forced = dataclasses.replace(nb, reference_position=jnp.mod(s + 0.5, 1.0))
        new = _update(s, forced, H)
        # Not checked: new.malformed_box. jax-md 0.2.29 sets MALFORMED_BOX when the box *is* upper
        # triangular (inverted predicate in neighbor_list_fn); our cell is upper triangular by construction.
        if bool(new.did_buffer_overflow) or bool(new.cell_size_too_small):
            self.reallocations += 1
            new = self.allocate(s, H, radii)
        return new

    def near_pairs(self, nb, s, H, radii) -> np.ndarray:
        """(2, M) the pairs of ``nb`` whose centres are closer than R_i + R_j + skin (host).

        The list is built with one cutoff for every pair, twice the largest radius; in a broad
        powder most of those pairs are far from touching (the regular Cu powder of
        data_synthetic, N = 1 000: 4 520 of 13 758 listed pairs are within a skin of contact),
        and every pair slot costs work in each CG product of every step. A pair beyond
        R_i + R_j + skin cannot touch before ``engine.skin_exhausted`` asks for a rebuild: that
        test bounds the change of every pair vector for the cutoff 2 r_max, and its bound
        (c + 2 m) / (1 - phi) - c grows with c, so it holds for each smaller R_i + R_j too.
        """
        return near_pairs(nb.idx, s, H, radii, self.skin)


def near_pairs(idx, s, H, radii, skin) -> np.ndarray:
    """(2, M) the listed pairs of a padded (2, P) list ``idx`` closer than R_i + R_j + skin (m),
    with the engine's branch vectors (nearest image in fractional coordinates, x = H s)."""
    radii = np.asarray(radii, np.float64)
    pairs = listed_pairs(idx, radii.size)
    ds = np.asarray(s, np.float64)[pairs[1]] - np.asarray(s, np.float64)[pairs[0]]
    ds -= np.round(ds)
    d = np.linalg.norm(ds @ np.asarray(H, np.float64).T, axis=1)
    return pairs[:, d < radii[pairs[0]] + radii[pairs[1]] + skin]


def pair_capacity(n_slots: int) -> int:
    """Padded length of a batch's pair lists for at least ``n_slots`` slots: a rung of the ladder of
    :func:`jaxsinter.core.padding.capacity_class` (from 64), so that runs of one particle count
    whose pair counts differ by a few percent (seeds of one powder) share one compiled chunk."""
    return capacity_class(n_slots, smallest=64, multiple=8)


def pair_ends(idx, N: int, min_width: int = 0) -> np.ndarray:
    """(B, K, N) ends tables of a batch of padded pair lists idx (B, 2, P)
    (:class:`jaxsinter.core.rate_problem.PairList`): column n lists the slots of particle n's pair
    ends in [j ends; i ends] (2P), padded with 2P. K is the largest count of the batch plus 2
    (room for the pairs that later lists gain as the packing densifies), rounded up to a multiple
    of 4, and at least ``min_width``, so that a batch's tables never narrow: each new K recompiles
    the chunk."""
    idx = np.asarray(idx)
    B, _, P = idx.shape
    valid = idx[:, 0] < N
    owner = np.where(np.concatenate([valid, valid], axis=1), np.concatenate([idx[:, 1], idx[:, 0]], axis=1), N)  # (B, 2P)
    counts = np.stack([np.bincount(o, minlength=N + 1)[:N] for o in owner])
    K = max(int(min_width), 4 * int(np.ceil((int(counts.max()) + 2) / 4)))
    out = np.full((B, K, N), 2 * P, np.int32)
    for b in range(B):
        order = np.argsort(owner[b], kind="stable")
        who = owner[b][order]
        keep = who < N
        starts = np.concatenate([[0], np.cumsum(counts[b])[:-1]])
        rank = np.arange(order.size)[keep] - starts[who[keep]]
        out[b, rank, who[keep]] = order[keep]
    return out


def listed_pairs(idx, N: int) -> np.ndarray:
    """(2, M) the pairs of a padded (2, P) pair list (padding = N dropped)."""
    idx = np.asarray(idx)
    return idx[:, idx[0] < N]


def pad_pairs(pairs, capacity: int, N: int) -> np.ndarray:
    """(2, capacity) int32 pair list: ``pairs`` (2, M) then padding N."""
    M = pairs.shape[1]
    if M > capacity:
        raise NeighborListError(f"pair list of {M} exceeds capacity {capacity}")
    out = np.full((2, capacity), N, dtype=np.int32)
    out[:, :M] = pairs
    return out


def holds(s, H, nb, radii) -> bool:
    """True when every pair with R_i + R_j > d (KD-tree, minimum image) is listed in ``nb``."""
    if radii is None:
        return True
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


def coordination(st: State, radii) -> np.ndarray:
    """(N,) contacts per particle (KD-tree overlaps of the state, on the host)."""
    H = np.asarray(st.H)
    i, j, _ = pair_overlaps(np.asarray(st.s) @ H.T, radii, H)
    return np.bincount(np.concatenate([i, j]).astype(np.int64), minlength=radii.size)


def pair_keys(idx, N):
    """(keys i * N + j of the listed pairs, mask of the listed slots) of a padded (2, P) pair list."""
    idx = np.asarray(idx)
    ok = idx[0] < N
    return idx[0][ok].astype(np.int64) * N + idx[1][ok], ok


def ever_keys_of(b, idx_b, aux_b):
    """Keys of the pairs of batch position b that were ever in contact."""
    keys, ok = pair_keys(np.asarray(idx_b[b]), aux_b.s_ref.shape[1])
    return keys[np.asarray(aux_b.ever[b])[ok]]


class ContactMemory:
    """Which pairs of each variant were ever in contact (keys i * N + j), carried from one padded
    pair list to the next, so that a pair that opened is not treated as a fresh one when its list
    is rebuilt; ``capacity`` is the common padded length of the lists (a rung of :func:`pair_capacity`), grown by ``growth`` when a
    list needs more (each growth recompiles the chunk)."""

    def __init__(self, n_particles: int, capacity: int, initial_keys, growth: float = 1.5):
        self.N, self.capacity, self.growth = n_particles, capacity, float(growth)
        self.keys = [np.asarray(k, np.int64) if k is not None else np.zeros(0, np.int64) for k in initial_keys]

    def fits(self, n_pairs: int) -> bool:
        """True if ``n_pairs`` fit the capacity; otherwise the capacity grows to fit them."""
        if n_pairs <= self.capacity:
            return True
        self.capacity = pair_capacity(int(np.ceil(self.growth * n_pairs)))
        return False

    def fresh(self, b, pairs, old_idx=None, old_ever=None):
        """(padded idx, ever-in-contact flags, pairs ever in contact but outside the new list) of
        variant b's new pair list ``pairs`` (2, M); the flags of its previous list (old_idx,
        old_ever) are kept."""
        if old_idx is not None:
            keys, ok = pair_keys(old_idx, self.N)
            self.keys[b] = np.union1d(self.keys[b], keys[np.asarray(old_ever)[ok]])
        idx = pad_pairs(pairs, self.capacity, self.N)
        keys, ok = pair_keys(idx, self.N)
        ever = np.zeros(self.capacity, bool)
        ever[np.flatnonzero(ok)] = np.isin(keys, self.keys[b])
        outside = int(np.sum(~np.isin(self.keys[b], keys)))
        return idx, ever, outside
