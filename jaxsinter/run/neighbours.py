"""Neighbour lists of a batch: per-variant jax-md lists padded to a common capacity, checked against a
KD-tree so that no contact is ever missing, and the contact memory (which pairs were ever in contact)
carried over from one list to the next when a list is rebuilt."""
from __future__ import annotations

import dataclasses
from typing import Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import partition

from ..core.engine import State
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
        """The same geometry with ``min_capacity`` = multiplier x the most candidate pairs
        (centres closer than r_contact + skin, KD-tree on the host) of any of the packings."""
        reach = 0.5 * (self.r_contact_m + self.skin_m)
        most = max(pair_overlaps(p.positions_m, np.full(p.n, reach), p.cell_m)[0].size for p in packings)
        return dataclasses.replace(self, min_capacity=int(np.ceil(multiplier * most)) + 16)


class Neighbours:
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
        if not self.brute_force and not holds(s, H, nb, radii):
            # never drop contacts: fall back to jax-md's O(N^2) candidate search
            self.fns, self.brute_force = self._make(True), True
            nb = self.fns.allocate(s, box=H)
        if not holds(s, H, nb, radii):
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
    is rebuilt; ``capacity`` is the common padded length of the lists."""

    def __init__(self, n_particles: int, capacity: int, initial_keys):
        self.N, self.capacity = n_particles, capacity
        self.keys = [np.asarray(k, np.int64) if k is not None else np.zeros(0, np.int64) for k in initial_keys]

    def fresh(self, b, nbr: Neighbours, nb, old_idx=None, old_ever=None):
        """(padded idx, ever-in-contact flags, pairs ever in contact but outside the new list) of
        variant b's new list ``nb``; the flags of its previous list (old_idx, old_ever) are kept."""
        if old_idx is not None:
            keys, ok = pair_keys(old_idx, self.N)
            self.keys[b] = np.union1d(self.keys[b], keys[np.asarray(old_ever)[ok]])
        idx = nbr.padded(nb, self.capacity, self.N)
        keys, ok = pair_keys(idx, self.N)
        ever = np.zeros(self.capacity, bool)
        ever[np.flatnonzero(ok)] = np.isin(keys, self.keys[b])
        outside = int(np.sum(~np.isin(self.keys[b], keys)))
        return idx, ever, outside
