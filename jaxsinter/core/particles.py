"""The packing: particle radii, positions, materials and the periodic cell (SI units).

The cell is a 3x3 matrix whose *columns* are the cell vectors (m); it is kept upper
triangular (jax-md's convention for general periodic boxes). A point with fractional
coordinates s (in [0, 1)^3) sits at x = cell @ s.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..errors import InputError

DEFAULT_MAX_OVERLAP_FRACTION = 0.2


def relative_density(cell_m, radii_m):
    """Sum (4/3) pi R^3 / |det H| (1): sphere volume over the volume of the cell H (m); jax-traceable.
    The one definition of the packing's density (engine records, packings, the MLCC tracker)."""
    return jnp.sum(4.0 / 3.0 * jnp.pi * jnp.asarray(radii_m) ** 3) / jnp.abs(jnp.linalg.det(jnp.asarray(cell_m)))


@dataclasses.dataclass(frozen=True)
class Packing:
    """A periodic particle packing.

    Attributes:
      positions_m: (N, 3) Cartesian centres (m).
      radii_m: (N,) radii (m), positive.
      cell_m: (3, 3) upper-triangular cell matrix, columns are the cell vectors (m).
      materials: (N,) integer material index into ``material_names``.
      material_names: names of the materials, e.g. ("Cu",) or ("Ni", "BaTiO3").
    """

    positions_m: np.ndarray
    radii_m: np.ndarray
    cell_m: np.ndarray
    materials: np.ndarray
    material_names: tuple[str, ...] = ("Cu",)

    def __post_init__(self):
        object.__setattr__(self, "positions_m", np.asarray(self.positions_m, dtype=np.float64))
        object.__setattr__(self, "radii_m", np.asarray(self.radii_m, dtype=np.float64))
        object.__setattr__(self, "cell_m", np.asarray(self.cell_m, dtype=np.float64))
        object.__setattr__(self, "materials", np.asarray(self.materials, dtype=np.int32))
        object.__setattr__(self, "material_names", tuple(self.material_names))

    @property
    def n(self) -> int:
        return int(self.radii_m.shape[0])

    @property
    def volume_m3(self) -> float:
        return float(abs(np.linalg.det(self.cell_m)))

    @property
    def relative_density(self) -> float:
        """Sum of sphere volumes over cell volume (dimensionless)."""
        return float(relative_density(self.cell_m, self.radii_m))

    def fractional_positions(self) -> np.ndarray:
        """(N, 3) fractional coordinates wrapped into [0, 1)."""
        s = np.linalg.solve(self.cell_m, self.positions_m.T).T
        return np.mod(s, 1.0)

    def validate(self, max_overlap_fraction: float = DEFAULT_MAX_OVERLAP_FRACTION) -> "Packing":
        """Check the packing; raise :class:`InputError` naming the field and value.

        Checks: shapes, finite values, positive radii, an upper-triangular cell with
        positive diagonal, material indices in range, and no pair overlap
        (R_i + R_j - d) larger than ``max_overlap_fraction`` of the smaller radius.
        """
        validate_packing_arrays(self.positions_m, self.radii_m, self.cell_m, self.materials,
                                len(self.material_names), max_overlap_fraction)
        return self


def validate_packing_arrays(positions, radii, cell, materials, n_materials,
                            max_overlap_fraction=DEFAULT_MAX_OVERLAP_FRACTION):
    """Array-level validation shared by every packing source (see :meth:`Packing.validate`)."""
    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    cell = np.asarray(cell, dtype=np.float64)
    materials = np.asarray(materials)
    if radii.ndim != 1 or radii.size == 0:
        raise InputError("radii_m", radii.shape, "must be a non-empty 1-D array")
    n = radii.size
    if positions.shape != (n, 3):
        raise InputError("positions_m", positions.shape, f"must have shape ({n}, 3)")
    if materials.shape != (n,):
        raise InputError("materials", materials.shape, f"must have shape ({n},)")
    if cell.shape != (3, 3):
        raise InputError("cell_m", cell.shape, "must have shape (3, 3)")
    bad = ~np.isfinite(radii)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"radii_m[{k}]", float(radii[k]), "radius must be finite")
    if (radii <= 0).any():
        k = int(np.argmin(radii))
        raise InputError(f"radii_m[{k}]", float(radii[k]), "radius must be positive (m)")
    bad = ~np.isfinite(positions).all(axis=1)
    if bad.any():
        k = int(np.argmax(bad))
        raise InputError(f"positions_m[{k}]", positions[k].tolist(), "position must be finite (no NaN/inf)")
    if not np.isfinite(cell).all():
        raise InputError("cell_m", cell.tolist(), "cell must be finite")
    if np.abs(np.tril(cell, -1)).max() > 0:
        raise InputError("cell_m", cell.tolist(), "cell must be upper triangular (columns are cell vectors)")
    if (np.diag(cell) <= 0).any():
        raise InputError("cell_m", np.diag(cell).tolist(), "cell diagonal must be positive (m)")
    if ((materials < 0) | (materials >= n_materials)).any():
        k = int(np.argmax((materials < 0) | (materials >= n_materials)))
        raise InputError(f"materials[{k}]", int(materials[k]), f"material index must be in [0, {n_materials})")
    i, j, overlap = pair_overlaps(positions, radii, cell)
    if overlap.size:
        rel = overlap / np.minimum(radii[i], radii[j])
        k = int(np.argmax(rel))
        if rel[k] > max_overlap_fraction:
            raise InputError(
                f"overlap of particles ({int(i[k])}, {int(j[k])})", float(rel[k]),
                f"overlap beyond {max_overlap_fraction:g} of the smaller radius; "
                "the packing is not a valid (pre-sintered) compact")


def pair_overlaps(positions, radii, cell):
    """All overlapping pairs under the minimum image convention.

    Returns (i, j, overlap_m) with i < j and overlap = R_i + R_j - d > 0 (m).
    Uses a KD-tree on fractional coordinates scaled by the cell (exact for
    orthorhombic cells, a conservative search for mildly sheared ones).
    """
    from scipy.spatial import cKDTree

    positions = np.asarray(positions, dtype=np.float64)
    radii = np.asarray(radii, dtype=np.float64)
    cell = np.asarray(cell, dtype=np.float64)
    s = np.mod(np.linalg.solve(cell, positions.T).T, 1.0)
    rmax = radii.max()
    diag = np.diag(cell)
    if np.allclose(cell, np.diag(diag)):
        tree = cKDTree(s * diag, boxsize=diag * (1 + 1e-12))
        pairs = tree.query_pairs(2 * rmax, output_type="ndarray")
    else:
        # sheared cell: brute force on candidate pairs from a generous tree search
        tree = cKDTree(s, boxsize=1.0 + 1e-12)
        pairs = tree.query_pairs(min(0.5, 2 * rmax / diag.min() * 1.5), output_type="ndarray")
    if pairs.size == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    i, j = pairs[:, 0], pairs[:, 1]
    ds = s[j] - s[i]
    ds -= np.round(ds)
    d = np.linalg.norm(ds @ cell.T, axis=1)
    ov = radii[i] + radii[j] - d
    keep = ov > 0
    return i[keep], j[keep], ov[keep]
