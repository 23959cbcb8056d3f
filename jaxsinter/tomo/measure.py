"""Images -> DEM: density and size distribution measured on a segmentation, and the electrode
discontinuity of a 3-D image of a Ni layer (the same definition as jaxsinter.mlcc.discontinuity).

Density: the mean normalised grey level of the stack (``Segmentation.meta["solid_fraction"]``),
i.e. the solid volume fraction with partial-volume voxels counted by their grey level, not by a
threshold. It is the density of the field of view, so the view must lie inside the sample. The
packer gets this solid fraction: in a real compact the matter of a DEM overlap lens sits in the
neck, so the measured solid volume is what the DEM's sphere volumes must carry. (An image
rendered from DEM spheres has no neck matter; compare it with the DEM through
``meta["sphere_fraction"]`` of jaxsinter.tomo.segment instead.)

Size distribution: the corrected radii (jaxsinter.tomo.segment) of the particles that do not
touch the border. Dropping border particles biases the sample towards small sizes (a large
particle is more likely to touch a face); each kept particle is weighted by the Miles-Lantuejoul
factor 1 / prod_k (F_k - 2 r) -- the inverse of the volume where its centre could lie without
touching a face of the field of view F -- which makes the weighted sample an unbiased number
distribution. The result is a :class:`jaxsinter.core.size_distribution.SizeDistribution` (radius, by
number: the empirical distribution, uniform between neighbouring sizes) for the packing generator.
"""
from __future__ import annotations

import numpy as np

from ..mlcc.discontinuity import discontinuity_of_raster
from ..errors import InputError
from ..core.size_distribution import SizeDistribution
from .io import check_volume, check_voxel_um, read_particle_table


def miles_weights(r_um, fov_um) -> np.ndarray:
    """1 / prod_k (F_k - 2 r) (µm^-3) for a particle of radius r inside a box view F (x, y, z µm)."""
    r = np.asarray(r_um, np.float64)
    span = np.asarray(fov_um, np.float64)[None, :] - 2 * r[:, None]
    room = (span > 0).all(axis=1)
    out = np.zeros(r.size)
    out[room] = 1.0 / np.prod(span[room], axis=1)
    return out


def interior_radii(columns: dict, fov_um, *, weighted: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(radii µm, weights) of the non-border particles (weights: Miles-Lantuejoul, or ones)."""
    keep = ~np.asarray(columns.get("border", np.zeros(len(columns["r_um"]), bool)), bool)
    keep &= np.isfinite(columns["r_um"]) & (columns["r_um"] > 0)
    r = np.asarray(columns["r_um"], np.float64)[keep]
    if r.size < 2:
        raise InputError("particles", int(r.size), "need at least two interior particles for a size distribution")
    w = miles_weights(r, fov_um) if weighted else np.ones(r.size)
    if not (w > 0).any():
        raise InputError("fov_um", list(fov_um), "every particle is larger than the field of view")
    return r, w


def empirical_distribution(r_um, weights) -> SizeDistribution:
    """Number distribution of radius from weighted samples: a histogram whose bins are centred on
    the sorted distinct sizes (edges halfway between neighbours), each holding its weight."""
    r = np.asarray(r_um, np.float64)
    w = np.asarray(weights, np.float64)
    u, inv = np.unique(r, return_inverse=True)
    wu = np.bincount(inv, weights=w)
    if u.size == 1:
        return SizeDistribution.uniform(u[0], u[0], "radius")
    mid = 0.5 * (u[1:] + u[:-1])
    edges = np.concatenate([[max(u[0] - (mid[0] - u[0]), 0.5 * u[0])], mid, [u[-1] + (u[-1] - mid[-1])]])
    return SizeDistribution.histogram(edges, wu, basis="number", quantity="radius")


def measured_powder(csv_path) -> tuple[SizeDistribution, float, dict]:
    """(size distribution, relative density, info) from a segmentation written by
    ``jaxsinter tomo segment`` (STEM.csv with its sidecars STEM.extra.csv and STEM.json)."""
    cols, meta = read_particle_table(csv_path)
    for key in ("fov_um", "solid_fraction"):
        if key not in meta:
            raise InputError(str(csv_path), key, "missing from the segmentation's JSON sidecar; "
                             "write it with `jaxsinter tomo segment`")
    r, w = interior_radii(cols, meta["fov_um"])
    rho = float(meta["solid_fraction"])
    if not 0 < rho < 1:
        raise InputError(f"{csv_path} solid_fraction", rho, "measured density must be in (0, 1)")
    info = {"n_interior": int(r.size), "n_border": int(np.count_nonzero(cols.get("border", []))),
            "mean_radius_um_weighted": float(np.sum(w * r) / np.sum(w)), "relative_density": rho}
    return empirical_distribution(r, w), rho, info


def image_discontinuity(volume, voxel_um: float, *, threshold: float | None = None, z_range=None,
                        periodic: bool = True, connectivity: int = 1):
    """Electrode discontinuity of a 3-D image (z, y, x) of a Ni layer: 1 - coverage of the xy-plane by
    the projection along z of the Ni voxels (grey level above ``threshold``; default Otsu, give one
    between the BaTiO3 and Ni levels when both are bright), with the hole areas from a 2-D labelling
    of the uncovered pixels (:func:`jaxsinter.mlcc.discontinuity.discontinuity_of_raster`; ``periodic``
    merges holes across the edges of an image of a periodic cell). ``z_range`` = (k0, k1) voxel
    slices of the layer (default all). Returns a DiscontinuityResult (areas in m^2)."""
    vol = check_volume(volume)
    v = check_voxel_um(voxel_um)
    if z_range is not None:
        k0, k1 = (int(k) for k in z_range)
        if not 0 <= k0 < k1 <= vol.shape[0]:
            raise InputError("z_range", z_range, f"need 0 <= k0 < k1 <= {vol.shape[0]}")
        vol = vol[k0:k1]
    if threshold is None:
        from skimage.filters import threshold_otsu

        threshold = float(threshold_otsu(vol))
    ni = vol > float(threshold)
    if not ni.any():
        raise InputError("threshold", threshold, "empty segmentation: no Ni voxel above the threshold")
    covered = ni.any(axis=0).T  # (nx, ny): index [i, j] = pixel (x_i, y_j), as discontinuity.py
    area = covered.size * (v * 1e-6) ** 2
    return discontinuity_of_raster(covered, area, connectivity=connectivity, periodic=periodic)
