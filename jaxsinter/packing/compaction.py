"""Compaction of soft spheres in a shrinking periodic box: the engine behind the packers.

:func:`compact` compresses spheres isotropically in equal density stages and relaxes each
stage with jax-md's FIRE minimiser (``jax_md.minimize.fire_descent``). The pair energy is
the "sticky" soft sphere described in :mod:`jaxsinter.packing.generate` (harmonic repulsion plus a
short cohesive well, range R_i + R_j + g_ij with capture gap g_ij = 0.02 min(R_i, R_j)).
Everything runs in units of the number-mean radius (stiffness 1, mass 1).

Two Verlet lists with per-pair cutoffs (a list with skin s holds every pair with
d_ij < R_i + R_j + g_ij + s and stays exact while the two largest displacements since it
was built sum to less than s):

* the coarse list (skin SKIN_COARSE = 1 mean radius, up to 2 at the looser stages) is built
  on the host by :func:`pair_list`: periodic ``scipy.spatial.cKDTree`` searches, one per pair
  of size classes (radii within a factor 1.5), so the search radius follows the sizes of the
  pair rather than the largest particle; cost O(N log N), done a few times per stage;
* the pruned list the forces use (skin SKIN = 0.3) is cut from the coarse one on the device
  (:func:`_prune`) whenever it expires, inside the jitted FIRE loop; a chunk returns to the
  host only when it has converged, spent its steps, or the coarse list has expired.

Why not ``jax_md.partition.neighbor_list``: it takes one cutoff for every pair (2 R_max +
skin), and its OrderedSparse format with a cell list keeps every candidate of the 27
neighbouring cells without pruning by distance (for the benchmark powder, 8-50 µm: 37 listed
pairs per particle for about 3 contacts, and a candidate search of N x 27 x 40 distances per
rebuild); and its ``periodic_general`` metric with a 3x3 box is miscompiled by jaxlib 0.10.2
on CPU past 16 384 pairs (:mod:`jaxsinter.core.periodic`), which made its lists miss overlapping
pairs at N = 200 (``tests/test_packing_small_n.py``). Here the box is a (3,) vector of edge
lengths and every distance is elementwise. jax-md still provides FIRE and the periodic shift.

One compilation per (N, capacity class): both lists are padded to capacities from a fixed
geometric ladder (:func:`capacity_class`, steps of 2^(1/4)) sized once per compaction from the
expected pair count at the final density; the relaxation is one jitted function of
(positions, lists, box lengths, radii, well), so every packing of the same N and similar
contact number reuses the compiled code, whatever its size distribution or seed.

Precision: all stages and the overlap calibration run in float32 (positions are fractional
in [0, 1), so float32 resolves 1e-7 of the cell, far below the 0.5 % overlaps); then the
largest force is evaluated in float64 (when x64 is on) and, if above FTOL_FINAL, the state
is relaxed further in float64, so the returned minimum meets the tolerance in float64.
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np
from jax_md import minimize, space
from scipy.spatial import cKDTree

from ..errors import InputError
from ..core.padding import capacity_class

CAPTURE_GAP_FRACTION = 0.02  # range of the cohesive well beyond contact / smaller radius
SKIN = 0.3  # Verlet skin of the pruned list the forces use, in mean radii
SKIN_COARSE = 1.0  # skin of the host-built list the pruned one is cut from
FTOL_STAGE = 1e-3  # max force per particle at intermediate stages (stiffness * mean radius)
FTOL_FINAL = 1e-4
STEPS_STAGE = 1500
STEPS_FINAL = 20000
_SIZE_CLASS_RATIO = 1.5  # radii within one KD-tree size class differ by at most this factor


def _size_classes(r):
    """Index arrays grouping radii into classes whose max/min ratio is <= _SIZE_CLASS_RATIO."""
    lr = np.log(r / r.min())
    label = np.floor(lr / math.log(_SIZE_CLASS_RATIO)).astype(int)
    return [np.nonzero(label == c)[0] for c in np.unique(label)]


def pair_list(s, r, lengths, skin=SKIN):
    """Pairs with d_ij < R_i + R_j + g_ij + skin (minimum image), as (2, P) int32, i < j.

    ``s`` (N, 3) fractional positions, ``r`` (N,) radii and ``lengths`` (3,) cell edges, in
    one length unit; orthorhombic cells only. Exact: every such pair is returned (KD-tree
    per pair of size classes, searched at the classes' largest reach, then filtered).
    """
    s = np.asarray(s, np.float64)
    x = np.mod(s, 1.0) * lengths
    x = np.where(x >= lengths, 0.0, x)  # mod can round up to the edge; the tree wants [0, L)
    classes = _size_classes(r)
    trees = [cKDTree(x[c], boxsize=lengths) for c in classes]
    found_i, found_j = [], []
    for a, ca in enumerate(classes):
        for b in range(a, len(classes)):
            cb = classes[b]
            cut = r[ca].max() + r[cb].max() + CAPTURE_GAP_FRACTION * min(r[ca].max(), r[cb].max()) + skin
            if a == b:
                p = trees[a].query_pairs(cut, output_type="ndarray")
                pi, pj = ca[p[:, 0]], ca[p[:, 1]]
            else:
                m = trees[a].sparse_distance_matrix(trees[b], cut, output_type="ndarray")
                pi, pj = ca[m["i"]], cb[m["j"]]
            found_i.append(pi)
            found_j.append(pj)
    i = np.concatenate(found_i) if found_i else np.zeros(0, int)
    j = np.concatenate(found_j) if found_j else np.zeros(0, int)
    ds = s[j] - s[i]
    ds -= np.round(ds)
    d = np.linalg.norm(ds * lengths, axis=1)
    keep = d < r[i] + r[j] + CAPTURE_GAP_FRACTION * np.minimum(r[i], r[j]) + skin
    i, j = i[keep], j[keep]
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    order = np.lexsort((hi, lo))  # deterministic order: the same packing from the same seed
    return np.stack([lo[order], hi[order]]).astype(np.int32)


def _padded(pairs, n, capacity):
    out = np.full((2, capacity), n, np.int32)
    out[:, :pairs.shape[1]] = pairs
    return out


def pair_energy(s, pairs, box, radii, well):
    """Total sticky soft-sphere energy (stiffness 1) of the listed pairs; padded pairs are i = N.

    ``s`` (N, 3) fractional positions, ``box`` (3,) cell edges, ``radii`` (N,), ``well``: the
    overlap delta0 / smaller radius where a contact carries no load.
    """
    n = s.shape[0]
    i, j = pairs[0], pairs[1]
    mask = i < n
    ii, jj = jnp.where(mask, i, 0), jnp.where(mask, j, 0)
    ds = s[ii] - s[jj]
    dx = (ds - jnp.round(ds)) * box
    d = jnp.sqrt(jnp.where(mask, jnp.sum(dx * dx, axis=-1), 1.0))  # no sqrt(0) on padded pairs
    ri, rj = radii[ii], radii[jj]
    rmin = jnp.minimum(ri, rj)
    x = ri + rj - d - well * rmin
    a = 0.5 * (well + CAPTURE_GAP_FRACTION) * rmin
    u = jnp.where(x >= -a, 0.5 * x**2 - a**2, jnp.where(x >= -2.0 * a, -0.5 * (x + 2.0 * a) ** 2, 0.0))
    return jnp.sum(jnp.where(mask, u, 0.0))


def _force(s, pairs, box, radii, well):
    # gradient with respect to fractional s, divided by the edges: the Cartesian force
    return -jax.grad(pair_energy)(s, pairs, box, radii, well) / box


_SHIFT = space.periodic_general(jnp.ones(3), fractional_coordinates=True)[1]  # edges passed as box=
# FIRE's dt/alpha constants are cast by jax-md to float32; they control the step only.
_FIRE_INIT, _FIRE_APPLY = minimize.fire_descent(_force, _SHIFT, dt_start=0.1, dt_max=0.5)


@jax.jit
def _max_force(s, pairs, box, radii, well):
    return jnp.sqrt(jnp.max(jnp.sum(_force(s, pairs, box, radii, well) ** 2, axis=1)))


def _moved(s, s_ref, box):
    """Sum of the two largest displacements since ``s_ref`` (Cartesian, minimum image)."""
    ds = s - s_ref
    return jnp.sum(jnp.sqrt(jax.lax.top_k(jnp.sum(((ds - jnp.round(ds)) * box) ** 2, axis=1), 2)[0]))


def _prune(coarse, s, box, radii, capacity):
    """The pairs of ``coarse`` within range + SKIN at ``s``, compacted into ``capacity`` slots.

    Returns ((2, capacity) int32 padded with N, number of pairs found).
    """
    n = s.shape[0]
    i, j = coarse[0], coarse[1]
    mask = i < n
    ii, jj = jnp.where(mask, i, 0), jnp.where(mask, j, 0)
    ds = s[ii] - s[jj]
    d2 = jnp.sum(((ds - jnp.round(ds)) * box) ** 2, axis=-1)
    ri, rj = radii[ii], radii[jj]
    keep = mask & (d2 < (ri + rj + CAPTURE_GAP_FRACTION * jnp.minimum(ri, rj) + SKIN) ** 2)
    slot = jnp.where(keep, jnp.cumsum(keep) - 1, capacity)  # slot >= capacity is dropped
    fine = jnp.full((2, capacity), n, coarse.dtype).at[:, slot].set(coarse, mode="drop")
    return fine, jnp.sum(keep)


@functools.partial(jax.jit, static_argnames="capacity")
def _relax_chunk(state, coarse, s_coarse, skin_coarse, box, radii, well, max_steps, ftol, capacity):
    """FIRE steps on the pruned list until max |F| <= ftol, ``max_steps``, the coarse list
    (built at ``s_coarse`` with skin ``skin_coarse``) expires, or the pruned list overflows.

    Verlet lists: a list built with skin s stays exact while the two largest displacements
    since it was built sum to less than s (an unlisted pair was farther than its range + s).
    The pruned list (skin SKIN) is rebuilt from the coarse list whenever it expires, and the
    force recomputed with it; the coarse list is valid for pruning while the displacement
    since ``s_coarse`` is below skin_coarse - SKIN.
    Returns (state, steps, max |F|, pairs in the last pruned list).
    """
    def prune(st):
        fine, count = _prune(coarse, st.position, box, radii, capacity)
        st = st.set(force=_force(st.position, fine, box, radii, well))
        return st, fine, st.position, count

    def cond(c):
        st, fine, s_fine, count, k = c
        expired = _moved(st.position, s_fine, box) >= SKIN
        busy = (jnp.max(jnp.sum(st.force**2, axis=1)) > ftol**2) | expired
        return (k < max_steps) & (count <= capacity) & busy & (_moved(st.position, s_coarse, box)
                                                                  < skin_coarse - SKIN)

    def body(c):
        st, fine, s_fine, count, k = c
        st, fine, s_fine, count = jax.lax.cond(_moved(st.position, s_fine, box) >= SKIN, prune,
                                               lambda st: (st, fine, s_fine, count), st)
        ok = count <= capacity
        st = jax.lax.cond(ok, lambda st: _FIRE_APPLY(st, pairs=fine, box=box, radii=radii, well=well),
                          lambda st: st, st)
        return st, fine, s_fine, count, k + ok.astype(jnp.int32)

    state, fine, s_fine, count = prune(state)
    c = jax.lax.while_loop(cond, body, (state, fine, s_fine, count, jnp.asarray(0, jnp.int32)))
    state, fine, _, count, k = c
    return state, k, jnp.sqrt(jnp.max(jnp.sum(state.force**2, axis=1))), count


@dataclasses.dataclass
class _Run:
    """Host state of one compaction: list capacities (they never shrink) and counters."""

    capacity: int  # pruned list (skin SKIN)
    coarse_capacity: int  # host list (skin >= SKIN_COARSE)
    coarse_expected: float  # pairs expected in the host list at the final density
    steps: int = 0
    builds: int = 0


def _fire_state(s, dtype):
    # the state fire_descent's init would make; the force is computed at the start of a chunk
    z = jnp.zeros(s.shape, dtype)
    return minimize.FireDescentState(position=jnp.asarray(s, dtype), momentum=z, force=z,
                                     mass=jnp.asarray(1.0, dtype), dt=jnp.asarray(0.1, dtype),
                                     alpha=jnp.asarray(0.1, dtype), n_pos=jnp.asarray(0, jnp.int32))


def _relax(s, r, lengths, well, max_steps, ftol, dtype, run):
    """FIRE-relax fractional positions ``s`` (host array) at fixed edges; new host positions."""
    n = s.shape[0]
    f = lambda v: jnp.asarray(v, dtype)  # noqa: E731
    box, radii, w = f(lengths), f(r), f(well)
    left = int(max_steps)
    state = _fire_state(s, dtype)
    coarse = None
    # a looser stage affords a wider coarse skin for the same list length: fewer host builds
    skin = next((k * SKIN_COARSE for k in (2.0, 1.5, 1.25)
                 if _expected_pairs(r, lengths, k * SKIN_COARSE) <= run.coarse_expected), SKIN_COARSE)
    skin = max(min(skin, _widest_skin(r, lengths)), SKIN)  # minimum image for the host search
    while True:
        if coarse is None:  # (re)build the host list at the current positions
            pairs = pair_list(s, r, lengths, skin)
            run.builds += 1
            if pairs.shape[1] > run.coarse_capacity:
                run.coarse_capacity = capacity_class(int(1.1 * pairs.shape[1]))
            coarse, s_coarse = jnp.asarray(_padded(pairs, n, run.coarse_capacity)), f(s)
        state, k, fmax, count = _relax_chunk(state, coarse, s_coarse, f(skin), box, radii, w,
                                             jnp.asarray(left, jnp.int32), f(ftol), capacity=run.capacity)
        k, count = int(k), int(count)
        left -= k
        run.steps += k
        s = np.asarray(state.position, np.float64)
        if count > run.capacity:
            run.capacity = capacity_class(int(1.1 * count))
        elif left <= 0 or float(fmax) <= ftol:
            return s
        else:
            coarse = None


def _widest_skin(r, lengths):
    """Largest skin whose pair range stays below half the shortest edge (minimum image)."""
    return 0.5 * float(np.min(lengths)) - 2.0 * float(r.max()) * (1.0 + 0.5 * CAPTURE_GAP_FRACTION) - 1e-9


def _expected_pairs(r, lengths, skin=SKIN, n_sample=4096, seed=0):
    """Listed pairs expected in a dense packing: 1.6 x the ideal-gas count within reach.

    The factor is the measured ratio for the benchmark powder at 0.62 (the core d < R_i + R_j
    is empty in a packing but the contact shell is crowded). Only sizes the lists.
    """
    rng = np.random.default_rng(seed)
    i, j = rng.integers(0, r.size, (2, n_sample))
    reach = r[i] + r[j] + CAPTURE_GAP_FRACTION * np.minimum(r[i], r[j]) + skin
    return 1.6 * 0.5 * r.size**2 * float(np.mean(4.0 / 3.0 * np.pi * reach**3)) / float(np.prod(lengths))


def _mean_overlap_fraction(s, r, lengths):
    pairs = pair_list(s, r, lengths, skin=0.0)
    i, j = pairs
    ds = s[j] - s[i]
    ds -= np.round(ds)
    ov = r[i] + r[j] - np.linalg.norm(ds * lengths, axis=1)
    rel = ov[ov > 0] / np.minimum(r[i], r[j])[ov > 0]
    return float(rel.mean()) if rel.size else 0.0


def compact(radii_m, cell_shape, s0, relative_density, target_overlap_fraction, initial_density, n_stages,
            progress: bool = False):
    """Compress spheres from fractional positions ``s0`` (N, 3) to ``relative_density``.

    ``cell_shape`` (3,) are the relative edge lengths (the cell is diag(c * cell_shape)).
    Stages: densities linspace(initial_density, relative_density, n_stages), each relaxed to
    max force FTOL_STAGE (<= STEPS_STAGE FIRE steps); the last to FTOL_FINAL, then the well
    position is rescaled until the mean contact overlap is within 10 % of the target (<= 3 times).
    Returns (fractional positions (N, 3), cell_m (3, 3), FIRE steps taken, list builds).
    Raises InputError (field "n") before any work when the cell is too small for minimum-image
    pairs of the largest particles. ``progress``: a progress bar over the stages (stderr).
    """
    radii_m = np.asarray(radii_m, dtype=np.float64)
    unit = float(radii_m.mean())  # length unit of the minimisation: the number-mean radius
    r = radii_m / unit
    solid = float(np.sum(4.0 / 3.0 * np.pi * r**3))
    shape = np.asarray(cell_shape, dtype=np.float64)
    shape = shape / np.prod(shape) ** (1.0 / 3.0)

    def lengths_at(phi):
        return shape * (solid / phi) ** (1.0 / 3.0)

    final = lengths_at(relative_density)
    if _widest_skin(r, final) < SKIN:
        reach = 2.0 * r.max() * (1.0 + CAPTURE_GAP_FRACTION / 2.0) + SKIN
        raise InputError("n", r.size, f"cell too small for the largest particle at this N: the shortest cell edge "
                         f"({final.min() * unit * 1e6:.3g} µm) must exceed twice the largest pair range "
                         f"({2 * reach * unit * 1e6:.3g} µm, about two largest diameters); use more particles")
    coarse = _expected_pairs(r, final, SKIN_COARSE)
    run = _Run(capacity=capacity_class(int(_expected_pairs(r, final))), coarse_capacity=capacity_class(int(coarse)),
               coarse_expected=coarse)
    s = np.mod(np.asarray(s0, np.float64), 1.0)
    well = float(target_overlap_fraction)
    phis = np.linspace(min(initial_density, relative_density), relative_density, max(int(n_stages), 1))
    bar = _stage_bar(r.size, phis.size + 1, progress)
    for k, phi in enumerate(phis):
        last = k == phis.size - 1
        s = _relax(s, r, lengths_at(phi), well, STEPS_FINAL if last else STEPS_STAGE,
                   FTOL_FINAL if last else FTOL_STAGE, jnp.float32, run)
        bar.update(1)
        bar.set_postfix(density=f"{phi:.3f}", fire_steps=run.steps)
    target = float(target_overlap_fraction)
    for _ in range(3):
        mean_ov = _mean_overlap_fraction(s, r, final)
        if target == 0 or mean_ov == 0 or abs(mean_ov / target - 1.0) <= 0.1:
            break
        well = max(well * target / mean_ov, 0.0)
        s = _relax(s, r, final, well, STEPS_FINAL, FTOL_FINAL, jnp.float32, run)
    # float64 check (float32 when x64 is off), polished there if needed: the returned
    # minimum meets FTOL_FINAL in the working precision
    high = jnp.asarray(0.0).dtype
    pairs = pair_list(s, r, final)
    pairs = jnp.asarray(_padded(pairs, r.size, max(run.capacity, capacity_class(pairs.shape[1]))))
    g = lambda v: jnp.asarray(v, high)  # noqa: E731
    if float(_max_force(g(s), pairs, g(final), g(r), g(well))) > FTOL_FINAL:
        s = _relax(s, r, final, well, STEPS_FINAL, FTOL_FINAL, high, run)
    bar.update(1)
    bar.close()
    return np.mod(s, 1.0), np.diag(final * unit), run.steps, run.builds


def _stage_bar(n_particles: int, n_stages: int, progress: bool):
    """tqdm bar over the compression stages (plus the final overlap and precision check)."""
    from tqdm import tqdm

    return tqdm(total=n_stages, unit="stage", desc=f"packing N={n_particles}", disable=not progress)
