"""Synthetic tomograms: spheres rendered to a grey-level stack with partial-volume voxels, blur, noise.

Partial volume: a voxel whose centre lies at signed distance ``s = |x - c| - R`` (voxel units)
from a sphere's surface gets the solid fraction ``clip(1/2 - s, 0, 1)`` -- the exact fraction of a
unit voxel cut by a plane at that distance along an axis. Summed over the grid this ramp gives
the sphere volume plus ``pi R / 3`` voxels (integrate the ramp over the shell), so each sphere is
drawn with ``R' = R - 1 / (12 R)``, which makes the voxel sum equal ``4/3 pi R^3`` to O(R^-3).
Spheres of one material are united by adding their fractions and capping the sum at 1: exact
where two spheres' parts of a voxel do not overlap (near contacts, where ``max`` would lose up to
half of every voxel in the gap ring, ~pi R / 4 voxels per contact) and where one contains the
other (inside an overlap lens, counted once as in a real sample); only voxels on the circle where
two surfaces cross are overcounted. Materials are added with their contrast. Blur is a Gaussian of ``blur_vox`` voxels
(the window is padded by 4 sigma with the spheres beyond it, so the image edge is not darkened),
then additive Gaussian noise of ``noise`` times the solid-pore contrast.

A periodic packing (DEM cell) is rendered with every periodic image of a sphere that reaches the
window, so the image is a view into the infinite compact; the window defaults to the largest
whole number of voxels inside the cell. Stacks are (z, y, x), origin at the corner of voxel 0.
"""
from __future__ import annotations

import itertools

import numpy as np
from scipy import ndimage

from ..errors import InputError
from ..core.particles import Packing
from .io import check_voxel_um


def _check_shape(shape) -> tuple[int, int, int]:
    s = tuple(int(v) for v in np.atleast_1d(shape))
    if len(s) != 3 or min(s) < 3:
        raise InputError("shape", shape, "need 3 sizes (z, y, x) of at least 3 voxels")
    if np.prod(s, dtype=np.float64) > 2048**3:
        raise InputError("shape", shape, "stack too large")
    return s


def render_spheres(centres_um, radii_um, voxel_um, shape, *, origin_um=(0.0, 0.0, 0.0), materials=None,
                   contrast=(1.0,), background: float = 0.0, blur_vox: float = 0.0, noise: float = 0.0,
                   seed: int = 0) -> np.ndarray:
    """Grey-level stack (z, y, x) of spheres (float32).

    Args:
      centres_um: (N, 3) centres (x, y, z) in µm, same frame as ``origin_um`` (the corner of voxel 0).
      radii_um: (N,) radii (µm).
      voxel_um: voxel edge (µm).
      shape: (nz, ny, nx) voxels.
      materials: (N,) index into ``contrast`` (default all 0).
      contrast: grey level of each material's solid above ``background``.
      blur_vox: Gaussian blur sigma in voxels (0: none).
      noise: standard deviation of the additive Gaussian noise as a fraction of the largest contrast.
      seed: noise seed.
    """
    v = check_voxel_um(voxel_um)
    shape = _check_shape(shape)
    c = np.asarray(centres_um, np.float64).reshape(-1, 3)
    r = np.asarray(radii_um, np.float64).reshape(-1)
    if r.shape[0] != c.shape[0]:
        raise InputError("radii_um", r.shape, f"need one radius per centre ({c.shape[0]})")
    if (~np.isfinite(r) | (r <= 0)).any():
        raise InputError("radii_um", float(r[~np.isfinite(r) | (r <= 0)][0]), "radii must be finite and > 0 µm")
    mats = np.zeros(r.size, int) if materials is None else np.asarray(materials, int).reshape(-1)
    contrast = np.atleast_1d(np.asarray(contrast, np.float64))
    if mats.size and (mats.min() < 0 or mats.max() >= contrast.size):
        raise InputError("materials", int(mats.max()), f"no contrast given for it ({contrast.size} contrasts)")
    for name, val in (("blur_vox", blur_vox), ("noise", noise)):
        if not (np.isfinite(val) and val >= 0):
            raise InputError(name, val, "must be finite and >= 0")
    pad = int(np.ceil(4 * blur_vox)) if blur_vox > 0 else 0
    big = tuple(n + 2 * pad for n in shape)
    # sphere centres in (x, y, z) voxel units of the padded grid, whose voxel [k,j,i] centre is (i+1/2, ...)
    cv = (c - np.asarray(origin_um, np.float64)) / v + pad
    rv = r / v
    rdraw = np.where(rv > 1, rv - 1 / (12 * np.maximum(rv, 1)), rv)
    img = np.full(big, 0.0, np.float32)
    for m in np.unique(mats):
        layer = np.zeros(big, np.float32)
        for k in np.flatnonzero(mats == m):
            _draw(layer, cv[k], rdraw[k])
        np.minimum(layer, 1.0, out=layer)
        img += np.float32(contrast[m]) * layer
    if blur_vox > 0:
        img = ndimage.gaussian_filter(img, float(blur_vox), mode="nearest")
    img = img[pad:pad + shape[0], pad:pad + shape[1], pad:pad + shape[2]] + np.float32(background)
    if noise > 0:
        rng = np.random.default_rng(seed)
        img += (noise * np.abs(contrast).max() * rng.standard_normal(img.shape)).astype(np.float32)
    return img


def _draw(layer, centre_xyz, R):
    """Add the partial-volume ramp of one sphere to ``layer`` (z, y, x); the caller caps at 1."""
    lo = np.floor(centre_xyz - R - 1).astype(int)
    hi = np.ceil(centre_xyz + R + 1).astype(int)
    n = np.array(layer.shape[::-1])
    lo, hi = np.maximum(lo, 0), np.minimum(hi, n)
    if (hi <= lo).any():
        return
    x = np.arange(lo[0], hi[0]) + 0.5 - centre_xyz[0]
    y = np.arange(lo[1], hi[1]) + 0.5 - centre_xyz[1]
    z = np.arange(lo[2], hi[2]) + 0.5 - centre_xyz[2]
    d = np.sqrt(z[:, None, None] ** 2 + y[None, :, None] ** 2 + x[None, None, :] ** 2)
    f = np.clip(R + 0.5 - d, 0.0, 1.0).astype(np.float32)
    layer[lo[2]:hi[2], lo[1]:hi[1], lo[0]:hi[0]] += f


def periodic_images(positions_m, radii_m, cell_m, lo_m, hi_m):
    """Centres (M, 3) and particle indices (M,) of every periodic image of a sphere that reaches
    the box [lo_m, hi_m) (m). Orthorhombic or mildly sheared upper-triangular cells."""
    x = np.asarray(positions_m, np.float64)
    r = np.asarray(radii_m, np.float64)
    H = np.asarray(cell_m, np.float64)
    s = np.mod(np.linalg.solve(H, x.T).T, 1.0)
    lo, hi = np.asarray(lo_m, np.float64), np.asarray(hi_m, np.float64)
    corners = np.array(list(itertools.product(*zip(lo - r.max(), hi + r.max()))))
    fr = np.linalg.solve(H, corners.T).T
    rng = [range(int(np.floor(fr[:, a].min())) - 1, int(np.ceil(fr[:, a].max())) + 1) for a in range(3)]
    cs, idx = [], []
    for shift in itertools.product(*rng):
        xc = (s + np.asarray(shift, np.float64)) @ H.T
        keep = ((xc + r[:, None] > lo) & (xc - r[:, None] < hi)).all(axis=1)
        cs.append(xc[keep])
        idx.append(np.flatnonzero(keep))
    return np.concatenate(cs), np.concatenate(idx)


def default_shape(cell_m, voxel_um) -> tuple[int, int, int]:
    """(nz, ny, nx): the largest whole number of voxels inside the cell's diagonal box."""
    L = np.diag(np.asarray(cell_m, np.float64)) * 1e6 / check_voxel_um(voxel_um)
    return tuple(int(np.floor(L[a] + 1e-9)) for a in (2, 1, 0))


def render_packing(packing: Packing, voxel_um: float, *, shape=None, origin_um=(0.0, 0.0, 0.0), contrast=None,
                   blur_vox: float = 1.0, noise: float = 0.05, seed: int = 0, positions_m=None, cell_m=None
                   ) -> np.ndarray:
    """Tomogram of a periodic packing (or of one frame: ``positions_m``, ``cell_m`` override it).

    ``contrast``: material name -> grey level (default 1 for every material, e.g.
    ``{"Ni": 1.0, "BaTiO3": 0.4}``); ``shape`` defaults to :func:`default_shape` of the cell.
    Other arguments as :func:`render_spheres`.
    """
    v = check_voxel_um(voxel_um)
    pos = packing.positions_m if positions_m is None else np.asarray(positions_m, np.float64)
    H = packing.cell_m if cell_m is None else np.asarray(cell_m, np.float64)
    shape = _check_shape(default_shape(H, v) if shape is None else shape)
    contrast = contrast or {}
    unknown = set(contrast) - set(packing.material_names)
    if unknown:
        raise InputError("contrast", sorted(unknown), f"materials of the packing are {packing.material_names}")
    levels = [float(contrast.get(name, 1.0)) for name in packing.material_names]
    pad = (4 * blur_vox + 1) * v * 1e-6
    lo = np.asarray(origin_um, np.float64) * 1e-6 - pad
    hi = lo + 2 * pad + np.array(shape[::-1]) * v * 1e-6
    centres, idx = periodic_images(pos, packing.radii_m, H, lo, hi)
    return render_spheres(centres * 1e6, packing.radii_m[idx] * 1e6, v, shape, origin_um=origin_um,
                          materials=packing.materials[idx], contrast=levels, blur_vox=blur_vox, noise=noise, seed=seed)


def render_run_frame(run, frame: int, voxel_um: float, **kw) -> np.ndarray:
    """Tomogram of frame ``frame`` of a run file (path or :class:`jaxsinter.io.hdf5.RunData`);
    keyword arguments as :func:`render_packing` (the window is fixed in space across frames when
    ``shape`` is given)."""
    from ..io.hdf5 import read_run

    data = read_run(run) if not hasattr(run, "positions_m") else run
    F = data.positions_m.shape[0]
    if not (isinstance(frame, (int, np.integer)) and -F <= frame < F):
        raise InputError("frame", frame, f"the run file has {F} frames")
    return render_packing(data.packing, voxel_um, positions_m=data.positions_m[frame], cell_m=data.cells_m[frame],
                          **kw)
