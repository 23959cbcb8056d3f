"""Segmentation of a grey-level stack into particles: threshold, distance transform, watershed.

Pipeline (docs/physics.md §8): threshold (Otsu by default) -> Euclidean distance
transform of the solid -> markers at its local maxima, the highest first and none closer than
``min_separation`` x the expected radius to a kept one -> ``skimage.segmentation.watershed`` of the
distance landscape (solid depth inside, distance to the solid outside) -> per particle
centre, volume, radius and a border flag.

Radius estimation, and why it is not the equivalent sphere of the voxel count:

1. *partial volume and blur*: thresholding a blurred sphere at mid-contrast moves its surface
   inward by about sigma^2 / R (curvature), so the binary voxel count is biased low. Instead
   the grey level is normalised to the solid fraction ``g = (I - I_pore) / (I_solid - I_pore)``
   with the two levels measured as medians of voxels deeper than 3 voxels inside each phase, and
   the particle volume is the sum of ``g`` over its watershed basin grown ``margin_vox`` voxels into
   the pore. Blur and noise conserve that sum (blur redistributes grey level, noise has zero mean).
2. *necks*: the watershed cuts two sintered spheres along their contact, so each basin misses the
   spherical cap beyond the cut. With the centres and radii of the basins, the cut is taken as
   the radical plane of each overlapping pair (a_i = (d^2 + R_i^2 - R_j^2) / 2d from centre i) and
   the radii solve ``4/3 pi R_i^3 - sum_j cap(R_i, R_i - a_i) = V_i`` by fixed-point iteration.
Centres are grey-weighted centroids of the basins. Both corrections are geometric identities,
not fitted factors; the uncorrected radii are kept as ``r_binary_um`` and ``r_grey_um``.

A particle whose solid voxels touch a face of the stack is flagged ``border`` (truncated: its
centre and radius are not measured). Coordinates in µm, origin at the corner of voxel (0, 0, 0).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..errors import InputError
from .io import check_volume, check_voxel_um

LEVEL_DEPTH_VOX = 3.0  # voxels deeper than this inside a phase give its grey level
MIN_DEEP_VOXELS = 100
DEFAULT_MARGIN_VOX = 3
DEFAULT_MIN_SEPARATION = 0.6


@dataclasses.dataclass(frozen=True)
class Segmentation:
    """Particles of one scan.

    Attributes:
      columns: name -> (N,) array: ``label``, ``x_um``, ``y_um``, ``z_um`` (grey-weighted centre),
        ``r_um`` (corrected radius, see the module docstring), ``volume_um3`` (grey-level volume of
        the basin), ``r_grey_um`` (sphere of that volume), ``r_binary_um`` (sphere of the binary
        voxel count), ``border`` (bool).
      meta: scalars: voxel_um, shape (z, y, x), threshold, pore_level, solid_level,
        solid_fraction (mean normalised grey level of the stack: the solid volume fraction, an
        overlap lens counted once), sphere_fraction (the DEM's relative density convention, sum of
        sphere volumes over the volume, lenses counted with both spheres: solid_fraction x
        sum 4/3 pi r^3 / sum of basin volumes over the interior particles), binary_fraction,
        radius_estimate_um, min_distance_vox, fov_um (x, y, z), n_particles, n_border.
      labels: (z, y, x) int32 label image (0 = pore) when asked for, else None.
    """

    columns: dict
    meta: dict
    labels: np.ndarray | None = None

    @property
    def interior(self) -> np.ndarray:
        return ~self.columns["border"]

    def centres_um(self) -> np.ndarray:
        return np.stack([self.columns[k] for k in ("x_um", "y_um", "z_um")], axis=1)


def cap_volume(R, h):
    """Volume of a spherical cap of height h (0 <= h <= 2R) of a sphere of radius R."""
    h = np.clip(h, 0.0, 2 * R)
    return np.pi * h * h * (3 * R - h) / 3.0


def neck_corrected_radii(centres, volumes, n_iter: int = 20):
    """Radii R_i with 4/3 pi R_i^3 - sum_j cap_ij = V_i (caps cut by the radical planes of the
    overlapping pairs); centres (N, 3) and volumes (N,) in any one length unit."""
    V = np.asarray(volumes, np.float64)
    R = np.cbrt(3 * np.maximum(V, 0) / (4 * np.pi))
    if R.size < 2:
        return R
    tree = cKDTree(centres)
    pairs = tree.query_pairs(2.2 * R.max(), output_type="ndarray")
    if pairs.size == 0:
        return R
    i, j = pairs[:, 0], pairs[:, 1]
    d = np.linalg.norm(centres[j] - centres[i], axis=1)
    for _ in range(n_iter):
        touching = d < R[i] + R[j]
        a_i = (d * d + R[i] ** 2 - R[j] ** 2) / (2 * d)
        a_j = d - a_i
        cut = np.zeros_like(R)
        np.add.at(cut, i, np.where(touching, cap_volume(R[i], R[i] - a_i), 0.0))
        np.add.at(cut, j, np.where(touching, cap_volume(R[j], R[j] - a_j), 0.0))
        R_new = np.cbrt(3 * np.maximum(V + cut, 0) / (4 * np.pi))
        if np.max(np.abs(R_new - R)) < 1e-9 * R.max():
            return R_new
        R = R_new
    return R


def _threshold(vol, threshold):
    if threshold is None or threshold == "otsu":
        from skimage.filters import threshold_otsu

        return float(threshold_otsu(vol))
    try:
        t = float(threshold)
    except (TypeError, ValueError):
        raise InputError("threshold", threshold, "give a grey level or 'otsu'") from None
    if not (vol.min() < t < vol.max()):
        raise InputError("threshold", t, f"must lie between the stack's grey levels {vol.min():.4g} and {vol.max():.4g}")
    return t


def _level(vol, deep, phase):
    if np.count_nonzero(deep) < MIN_DEEP_VOXELS:
        raise InputError("segmentation", f"{np.count_nonzero(deep)} {phase} voxels deeper than {LEVEL_DEPTH_VOX:g}",
                         f"empty segmentation: no {phase} region thicker than {2 * LEVEL_DEPTH_VOX:g} voxels "
                         "(noise only, or particles under ~3 voxels in radius)")
    return float(np.median(vol[deep]))


def segment(volume, voxel_um: float, *, threshold=None, radius_um: float | None = None,
            min_separation: float = DEFAULT_MIN_SEPARATION, margin_vox: int = DEFAULT_MARGIN_VOX,
            levels: tuple[float, float] | None = None, keep_labels: bool = False) -> Segmentation:
    """Segment a stack (z, y, x) of solid (bright) particles in pore (dark).

    Args:
      volume: the grey-level stack.
      voxel_um: voxel edge (µm).
      threshold: grey level separating solid from pore, or None / "otsu" (default).
      radius_um: expected mean particle radius (µm); default: 4 x (the mean distance-transform
        value over the solid - 1/2 voxel) (a ball's mean distance to its surface is R / 4).
      min_separation: markers closer than this fraction of the expected radius are merged.
      margin_vox: how far (voxels) basins grow into the pore to collect the blurred grey level.
      levels: (pore, solid) grey levels, e.g. calibrated on a large region of the scan; default:
        medians of the voxels deeper than 3 voxels inside each phase, which is unbiased only when
        the particles are thicker than the blur (radius >~ 3 + 3 sigma voxels): under that the
        blurred core never reaches the solid level and the volumes come out too large.
      keep_labels: also return the label image.
    Raises:
      InputError for a stack that is not 3-D, a voxel size <= 0, a threshold outside the grey
      range, or an empty segmentation (no solid, no pore, or no particle marker).
    """
    from skimage.segmentation import watershed

    vol = check_volume(volume)
    v = check_voxel_um(voxel_um)
    if not (np.isfinite(min_separation) and min_separation > 0):
        raise InputError("min_separation", min_separation, "must be > 0 (fraction of the radius)")
    if vol.max() <= vol.min():
        raise InputError("volume", float(vol.min()), "empty segmentation: the stack has a single grey level")
    t = _threshold(vol, threshold)
    solid = vol > t
    n_solid = int(np.count_nonzero(solid))
    if n_solid == 0 or n_solid == solid.size:
        raise InputError("segmentation", f"{n_solid} of {solid.size} voxels solid at threshold {t:.4g}",
                         "empty segmentation: no solid or no pore")
    dt = ndimage.distance_transform_edt(solid)
    dtp = ndimage.distance_transform_edt(~solid)
    pore_level = _level(vol, dtp >= LEVEL_DEPTH_VOX, "pore")
    solid_level = _level(vol, dt >= LEVEL_DEPTH_VOX, "solid")
    if levels is not None:
        pore_level, solid_level = (float(x) for x in levels)
    if not solid_level > pore_level:
        raise InputError("volume", (pore_level, solid_level), "solid is not brighter than pore")
    g = (vol - pore_level) / (solid_level - pore_level)
    del vol
    # the binary transform measures to the nearest pore voxel centre, half a voxel past the surface
    r_vox = radius_um / v if radius_um is not None else 4.0 * (float(dt[solid].mean()) - 0.5)
    if not (np.isfinite(r_vox) and r_vox > 0):
        raise InputError("radius_um", radius_um, "expected radius must be > 0 µm")
    min_distance = max(1, int(round(min_separation * r_vox)))
    peaks = _markers(dt, min_distance, 0.3 * r_vox)
    if peaks.shape[0] == 0:
        raise InputError("segmentation", f"no distance-transform peak above {0.3 * r_vox:.3g} voxels",
                         "empty segmentation: no particle found (check radius_um and the threshold)")
    markers = np.zeros(solid.shape, np.int32)
    markers[tuple(peaks.T)] = np.arange(1, peaks.shape[0] + 1, dtype=np.int32)
    labels = watershed(dtp - dt, markers, mask=dtp <= margin_vox)
    del dt, dtp, markers
    columns = _measure(labels, g, solid, v)
    fov = [n * v for n in solid.shape[::-1]]
    # DEM convention: sphere volumes over the cell, overlap lenses counted with both spheres
    inner = ~columns["border"]
    sphere_ratio = (float(np.sum(4 / 3 * np.pi * columns["r_um"][inner] ** 3) / np.sum(columns["volume_um3"][inner]))
                    if inner.any() else float("nan"))
    meta = {"voxel_um": v, "shape": list(solid.shape), "threshold": t, "pore_level": pore_level,
            "solid_level": solid_level, "solid_fraction": float(g.mean()), "binary_fraction": n_solid / solid.size,
            "sphere_fraction": float(g.mean()) * sphere_ratio,
            "radius_estimate_um": r_vox * v, "min_distance_vox": min_distance, "fov_um": fov,
            "n_particles": int(columns["label"].size), "n_border": int(columns["border"].sum())}
    return Segmentation(columns, meta, labels.astype(np.int32) if keep_labels else None)


def _markers(dt, d, threshold):
    """Maxima of ``dt`` over a ball of radius ``d`` voxels (above ``threshold``), highest first and none
    within ``d`` of a kept one. A ball, not skimage's default (2 d + 1)^3 cube, whose corners reach into
    a larger neighbour's core and hide a small particle; evaluated only at the 3x3x3 maxima, since a
    ball-shaped max filter over the whole stack costs (4/3) pi d^3 operations per voxel."""
    from skimage.feature import peak_local_max

    cand = peak_local_max(dt, min_distance=1, footprint=np.ones((3, 3, 3), bool), threshold_abs=threshold,
                          exclude_border=False)
    if cand.shape[0] == 0:
        return cand
    r = np.arange(-d, d + 1)
    off = np.stack(np.meshgrid(r, r, r, indexing="ij"), -1).reshape(-1, 3)
    off = off[np.sum(off**2, axis=1) <= d * d]
    vals = dt[tuple(cand.T)]
    hi = np.array(dt.shape) - 1
    ball_max = np.empty(cand.shape[0])
    for k in range(0, cand.shape[0], 4096):
        c = cand[k:k + 4096]
        idx = np.clip(c[:, None, :] + off[None], 0, hi)
        ball_max[k:k + 4096] = dt[idx[..., 0], idx[..., 1], idx[..., 2]].max(axis=1)
    cand, vals = cand[vals >= ball_max], vals[vals >= ball_max]
    order = np.argsort(-vals, kind="stable")
    cand = cand[order]
    removed = np.zeros(cand.shape[0], bool)
    pairs = cKDTree(cand).query_pairs(d, output_type="ndarray")
    if pairs.size:
        pairs = np.sort(pairs, axis=1)  # (higher, lower) in the sorted order
        nbrs = [[] for _ in range(cand.shape[0])]
        for i, j in pairs:
            nbrs[i].append(j)
        for i in range(cand.shape[0]):
            if not removed[i]:
                removed[nbrs[i]] = True
    return cand[~removed]


def _measure(labels, g, solid, v):
    n = int(labels.max())
    idx = np.arange(1, n + 1)
    flat = labels.ravel()
    mass = np.bincount(flat, weights=g.ravel(), minlength=n + 1)[1:]
    count = np.bincount(flat, weights=solid.ravel(), minlength=n + 1)[1:]
    com = np.asarray(ndimage.center_of_mass(g, labels, idx)).reshape(-1, 3)  # (z, y, x) voxel indices
    centres = com[:, ::-1] + 0.5  # (x, y, z) in voxel units, origin at the corner of voxel 0
    faces = [labels[0], labels[-1], labels[:, 0], labels[:, -1], labels[:, :, 0], labels[:, :, -1]]
    sfaces = [solid[0], solid[-1], solid[:, 0], solid[:, -1], solid[:, :, 0], solid[:, :, -1]]
    on_face = np.unique(np.concatenate([f[s] for f, s in zip(faces, sfaces)]))
    border = np.isin(idx, on_face)
    keep = (mass > 0) & (count > 0)
    r = np.full(n, np.nan)
    r[keep] = neck_corrected_radii(centres[keep], mass[keep])
    cols = {"label": idx, "x_um": centres[:, 0] * v, "y_um": centres[:, 1] * v, "z_um": centres[:, 2] * v,
            "r_um": r * v, "volume_um3": mass * v**3, "r_grey_um": np.cbrt(3 * np.maximum(mass, 0) / (4 * np.pi)) * v,
            "r_binary_um": np.cbrt(3 * count / (4 * np.pi)) * v, "border": border}
    return {k: np.asarray(a)[keep] for k, a in cols.items()}
