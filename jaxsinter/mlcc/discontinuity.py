"""Electrode discontinuity: 1 - coverage of the electrode plane by the projected Ni (docs/physics.md §6.2).

Every Ni sphere (centre x_i, radius R_i) is projected along the layer normal (z) onto the
electrode plane as a disc of radius R_i centred at (x_i, y_i). The discs are rasterised
on a pixel grid laid on the *in-plane periodic cell* (the 2-D lattice spanned by the
first two cell vectors, which for jaxsinter's upper-triangular cells lie in the xy-plane),
with periodic wrap, so the pixels are exactly the fractional grid
s = ((i + 1/2)/nx, (j + 1/2)/ny) and a sheared cell is handled exactly.

  coverage       = covered pixels / all pixels
  discontinuity  = 1 - coverage
  holes          = connected components of the uncovered pixels (scipy.ndimage.label,
                   4-connectivity by default), with components that touch across the
                   periodic boundary merged (union-find), areas in m^2.

A pixel counts as covered when its centre lies inside (or on) a disc, so the
rasterisation error of an area is of order (perimeter x pixel size); choose the
resolution so that the pixel is a small fraction of the smallest Ni radius (default:
R_min / 8 for the pixel edge).

Only the Ni particles of *one* layer are used: the particles of material ``ni_material``
(name or index). Ni images through the third cell vector (the next electrode of the
stack) are not projected. BaTiO3 additive particles inside the layer do not cover.

During a run, :class:`DiscontinuityTracker` is an ``on_chunk`` callback for
:func:`jaxsinter.run.simulate.simulate_batch` that records (time, discontinuity) per variant.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage

from ..errors import InputError
from ..core.particles import Packing, relative_density


@dataclasses.dataclass(frozen=True)
class DiscontinuityResult:
    """Discontinuity of one electrode plane.

    Attributes:
      discontinuity: 1 - coverage (area fraction of the plane not covered by projected Ni).
      coverage: covered area fraction.
      hole_areas_m2: (n_holes,) areas of the connected uncovered regions (m^2), descending.
      plane_area_m2: area of the in-plane periodic cell (m^2).
      pixel_area_m2: area of one pixel (m^2).
      shape: (nx, ny) pixel grid.
      covered: (nx, ny) bool raster (index [i, j] = fractional ((i+1/2)/nx, (j+1/2)/ny)), or None.
    """

    discontinuity: float
    coverage: float
    hole_areas_m2: np.ndarray
    plane_area_m2: float
    pixel_area_m2: float
    shape: tuple
    covered: np.ndarray | None = None

    @property
    def n_holes(self) -> int:
        return int(self.hole_areas_m2.size)

    def hole_equivalent_diameters_m(self) -> np.ndarray:
        """Diameter of the disc with each hole's area (m)."""
        return np.sqrt(4.0 * self.hole_areas_m2 / np.pi)


def _material_index(packing_names, ni_material) -> int:
    if isinstance(ni_material, (int, np.integer)):
        return int(ni_material)
    names = tuple(packing_names)
    if ni_material not in names:
        raise InputError("ni_material", ni_material, f"not among the packing's materials {names}")
    return names.index(ni_material)


def _grid_shape(A, r_min, n_pixels, pixel_size_m):
    if n_pixels is not None:
        if np.isscalar(n_pixels):
            n_pixels = (int(n_pixels), int(n_pixels))
        nx, ny = (int(v) for v in n_pixels)
        if nx < 2 or ny < 2:
            raise InputError("n_pixels", n_pixels, "need at least 2 pixels per direction")
        return nx, ny
    h = float(pixel_size_m) if pixel_size_m is not None else r_min / 8.0
    if not (np.isfinite(h) and h > 0):
        raise InputError("pixel_size_m", pixel_size_m, "pixel size must be > 0 m")
    L1 = np.linalg.norm(A[:, 0])
    L2 = np.linalg.norm(A[:, 1])
    nx, ny = max(2, int(np.ceil(L1 / h))), max(2, int(np.ceil(L2 / h)))
    if nx * ny > 64_000_000:
        raise InputError("pixel_size_m", h, f"grid of {nx}x{ny} pixels is too large")
    return nx, ny


def rasterise_discs(centres_xy, radii, plane_cell, shape) -> np.ndarray:
    """Boolean (nx, ny) raster of periodic discs on the in-plane cell.

    Args:
      centres_xy: (n, 2) disc centres (m), Cartesian in-plane coordinates.
      radii: (n,) disc radii (m).
      plane_cell: (2, 2) in-plane cell, columns are the periodic vectors (m).
      shape: (nx, ny) pixels along the first and second cell vector.
    """
    A = np.asarray(plane_cell, dtype=np.float64)
    nx, ny = shape
    covered = np.zeros((nx, ny), dtype=bool)
    c = np.asarray(centres_xy, dtype=np.float64).reshape(-1, 2)
    r = np.asarray(radii, dtype=np.float64).reshape(-1)
    if c.shape[0] == 0:
        return covered
    Ainv = np.linalg.inv(A)
    s = np.mod(c @ Ainv.T, 1.0)  # fractional centres
    # half-widths of the disc's bounding box in fractional units: R * |row of A^-1|
    hw = np.linalg.norm(Ainv, axis=1)  # (2,)
    for k in range(c.shape[0]):
        R = r[k]
        w1 = min(R * hw[0], 0.5) * nx
        w2 = min(R * hw[1], 0.5) * ny
        c1 = s[k, 0] * nx - 0.5  # continuous pixel index of the centre
        c2 = s[k, 1] * ny - 0.5
        i = np.arange(int(np.floor(c1 - w1)), int(np.ceil(c1 + w1)) + 1)
        j = np.arange(int(np.floor(c2 - w2)), int(np.ceil(c2 + w2)) + 1)
        if i.size > nx:
            i = np.arange(nx)
        if j.size > ny:
            j = np.arange(ny)
        di = (i + 0.5) / nx - s[k, 0]
        dj = (j + 0.5) / ny - s[k, 1]
        di -= np.round(di)
        dj -= np.round(dj)
        # Cartesian offsets of every window pixel from the centre (minimum image per axis)
        dx = A[0, 0] * di[:, None] + A[0, 1] * dj[None, :]
        dy = A[1, 0] * di[:, None] + A[1, 1] * dj[None, :]
        inside = dx * dx + dy * dy <= R * R
        if inside.any():
            ii = np.mod(i, nx)
            jj = np.mod(j, ny)
            covered[np.ix_(ii, jj)] |= inside
    return covered


def periodic_label(mask, connectivity: int = 1):
    """Label connected True regions of a 2-D mask with periodic boundaries.

    Returns (labels, n) with labels in 1..n (0 = background), components that touch
    across either periodic boundary merged.
    """
    mask = np.asarray(mask, dtype=bool)
    structure = ndimage.generate_binary_structure(2, connectivity)
    lab, n = ndimage.label(mask, structure=structure)
    if n == 0:
        return lab, 0
    parent = np.arange(n + 1)

    def find(a):
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    def union_pairs(x, y):
        ok = (x > 0) & (y > 0)
        for a, b in zip(x[ok], y[ok]):
            ra, rb = find(a), find(b)
            if ra != rb:
                parent[max(ra, rb)] = min(ra, rb)

    nx, ny = mask.shape
    # wrap along axis 0: last row touches first row
    union_pairs(lab[-1, :], lab[0, :])
    union_pairs(lab[:, -1], lab[:, 0])
    if connectivity == 2:  # diagonal neighbours across the boundary
        union_pairs(lab[-1, :], np.roll(lab[0, :], -1))
        union_pairs(lab[-1, :], np.roll(lab[0, :], 1))
        union_pairs(lab[:, -1], np.roll(lab[:, 0], -1))
        union_pairs(lab[:, -1], np.roll(lab[:, 0], 1))
    roots = np.array([find(a) for a in range(n + 1)])
    uniq, new = np.unique(roots, return_inverse=True)
    # uniq[0] == 0 (background root)
    return new[lab], int(uniq.size - 1)


def discontinuity_from_arrays(positions_m, radii_m, cell_m, is_ni, *, n_pixels=None, pixel_size_m=None,
                              connectivity: int = 1, keep_raster: bool = False) -> DiscontinuityResult:
    """Discontinuity of the projected Ni (``is_ni`` mask) of a periodic packing (arrays in m)."""
    positions_m = np.asarray(positions_m, dtype=np.float64)
    radii_m = np.asarray(radii_m, dtype=np.float64)
    cell_m = np.asarray(cell_m, dtype=np.float64)
    is_ni = np.asarray(is_ni, dtype=bool)
    if cell_m.shape != (3, 3):
        raise InputError("cell_m", cell_m.shape, "must have shape (3, 3)")
    if abs(cell_m[2, 0]) > 0 or abs(cell_m[2, 1]) > 0:
        raise InputError("cell_m", cell_m.tolist(), "first two cell vectors must lie in the xy-plane (upper triangular)")
    A = cell_m[:2, :2]
    area = float(abs(np.linalg.det(A)))
    if not area > 0:
        raise InputError("cell_m", cell_m.tolist(), "in-plane cell has zero area")
    if not is_ni.any():
        raise InputError("ni_material", "none", "the packing has no Ni particle to project")
    r_min = float(radii_m[is_ni].min())
    shape = _grid_shape(A, r_min, n_pixels, pixel_size_m)
    cov = rasterise_discs(positions_m[is_ni, :2], radii_m[is_ni], A, shape)
    return discontinuity_of_raster(cov, area, connectivity=connectivity, keep_raster=keep_raster)


def discontinuity_of_raster(covered, plane_area_m2: float, *, connectivity: int = 1, periodic: bool = True,
                            keep_raster: bool = False) -> DiscontinuityResult:
    """Discontinuity and holes of a (nx, ny) covered raster of the electrode plane (area in m^2);
    ``periodic``: holes touching across the edges are merged (a periodic cell)."""
    cov = np.asarray(covered, dtype=bool)
    pix = float(plane_area_m2) / cov.size
    coverage = float(cov.mean())
    if periodic:
        lab, n = periodic_label(~cov, connectivity)
    else:
        lab, n = ndimage.label(~cov, structure=ndimage.generate_binary_structure(2, connectivity))
    if n:
        counts = np.bincount(lab.ravel(), minlength=n + 1)[1:]
        holes = np.sort(counts.astype(np.float64) * pix)[::-1]
    else:
        holes = np.zeros(0)
    return DiscontinuityResult(1.0 - coverage, coverage, holes, float(plane_area_m2), pix, cov.shape,
                               cov if keep_raster else None)


def discontinuity(packing: Packing, ni_material="Ni", **kw) -> DiscontinuityResult:
    """Discontinuity of a saved state (:class:`Packing`, e.g. ``RunResult.final_packing``).

    Keyword arguments: ``n_pixels`` (int or (nx, ny)) or ``pixel_size_m`` (default R_min(Ni)/8),
    ``connectivity`` (1 = 4-neighbour, 2 = 8-neighbour holes), ``keep_raster``.
    """
    m = _material_index(packing.material_names, ni_material)
    return discontinuity_from_arrays(packing.positions_m, packing.radii_m, packing.cell_m,
                                     packing.materials == m, **kw)


def discontinuity_of_state(state, radii_m, materials, ni_index: int = 0, **kw) -> DiscontinuityResult:
    """Discontinuity of an engine ``State`` (fractional positions ``s``, cell ``H``)."""
    H = np.asarray(state.H, dtype=np.float64)
    x = np.asarray(state.s, dtype=np.float64) @ H.T
    return discontinuity_from_arrays(x, radii_m, H, np.asarray(materials) == ni_index, **kw)


class DiscontinuityTracker:
    """``on_chunk`` callback recording the discontinuity of each variant after every chunk.

    Usage::

        tr = DiscontinuityTracker(packings, ni_material="Ni", pixel_size_m=...)
        simulate_batch(..., on_chunk=tr)
        tr.series[b]  # dict(time_s=(k,), discontinuity=(k,), relative_density=(k,))

    Wrap another callback with ``chain=`` to keep it running.
    """

    def __init__(self, packings, ni_material="Ni", chain=None, **kw):
        self.radii = [np.asarray(p.radii_m) for p in packings]
        self.is_ni = [np.asarray(p.materials) == _material_index(p.material_names, ni_material) for p in packings]
        self.kw = kw
        self.chain = chain
        self.series = [dict(time_s=[], discontinuity=[], relative_density=[]) for _ in packings]
        for b, p in enumerate(packings):
            d = discontinuity_from_arrays(p.positions_m, p.radii_m, p.cell_m, self.is_ni[b], **kw)
            self._append(b, 0.0, d.discontinuity, p.relative_density)

    def _append(self, b, t, d, rho):
        s = self.series[b]
        s["time_s"].append(float(t))
        s["discontinuity"].append(float(d))
        s["relative_density"].append(float(rho))

    def __call__(self, b, new_rows, state, ever_keys):
        H = np.asarray(state.H, dtype=np.float64)
        x = np.asarray(state.s, dtype=np.float64) @ H.T
        d = discontinuity_from_arrays(x, self.radii[b], H, self.is_ni[b], **self.kw)
        rho = float(relative_density(H, self.radii[b]))
        self._append(b, float(np.asarray(state.t)), d.discontinuity, rho)
        if self.chain is not None:
            self.chain(b, new_rows, state, ever_keys)

    def arrays(self, b):
        return {k: np.asarray(v) for k, v in self.series[b].items()}
