"""Synthetic ground truth for the tomography tests: cheap random sphere packings (numpy only).

Spheres are dropped at random in a periodic box and pushed apart pairwise until no overlap
exceeds ``tol`` of the smaller radius (a few hundred vectorised iterations at density <= 0.6);
``max_overlap`` then grows every radius by one factor, chosen so that the largest contact
overlap is exactly that fraction of the pair's smaller radius (sintered necks). Independent of jaxsinter.packing.generate on purpose: the truth must not come from the
code under test's neighbours.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def relaxed_spheres(n, density, polydispersity, seed, *, tol=0.002, max_iter=6000):
    """(centres (n, 3), radii (n,), box edge L) with mean radius 1, periodic box [0, L)^3."""
    rng = np.random.default_rng(seed)
    r = np.ones(n)
    if polydispersity:
        r = np.clip(1.0 + polydispersity * rng.standard_normal(n), 1 - 2.5 * polydispersity, 1 + 2.5 * polydispersity)
        r /= r.mean()
    L = (np.sum(4 / 3 * np.pi * r**3) / density) ** (1 / 3)
    x = rng.random((n, 3)) * L
    for _ in range(max_iter):
        p = cKDTree(x, boxsize=L).query_pairs(2 * r.max(), output_type="ndarray")
        d = x[p[:, 1]] - x[p[:, 0]]
        d -= L * np.round(d / L)
        dist = np.linalg.norm(d, axis=1)
        ov = r[p[:, 0]] + r[p[:, 1]] - dist
        if (ov / np.minimum(r[p[:, 0]], r[p[:, 1]])).max() < tol:
            return x, r, L
        k = ov > 0
        u = d[k] / dist[k, None] * (0.525 * ov[k])[:, None]
        dx = np.zeros_like(x)
        np.add.at(dx, p[k, 0], -u)
        np.add.at(dx, p[k, 1], u)
        x = np.mod(x + dx, L)
    raise RuntimeError("relaxation did not converge")


def sample(n, density, polydispersity, seed, *, mean_radius_vox, max_overlap=0.0):
    """Spheres in voxel units: (centres (n, 3) xyz, radii (n,), box edge in voxels)."""
    x, r, L = relaxed_spheres(n, density, polydispersity, seed)
    if max_overlap:
        p = cKDTree(x, boxsize=L).query_pairs(3 * r.max(), output_type="ndarray")
        d = x[p[:, 1]] - x[p[:, 0]]
        d = np.linalg.norm(d - L * np.round(d / L), axis=1)
        rs, rm = r[p[:, 0]] + r[p[:, 1]], np.minimum(r[p[:, 0]], r[p[:, 1]])
        lo, hi = 0.0, 1.0
        for _ in range(60):  # bisection on the growth factor
            g = 0.5 * (lo + hi)
            lo, hi = (g, hi) if np.max((rs * (1 + g) - d) / (rm * (1 + g))) < max_overlap else (lo, g)
        r = r * (1 + lo)
    s = mean_radius_vox
    return x * s, r * s, L * s


def interior(centres, radii, shape_zyx, clearance=2.0):
    """Spheres whole inside the stack with ``clearance`` voxels to spare (the blur's reach)."""
    n = np.array(shape_zyx[::-1], float)
    return ((centres - radii[:, None] >= clearance) & (centres + radii[:, None] <= n - clearance)).all(axis=1)


def match(true_c, det_c, max_dist):
    """For each true centre the index of the nearest detection within ``max_dist`` (-1 if none)."""
    if det_c.shape[0] == 0:
        return np.full(true_c.shape[0], -1)
    d, j = cKDTree(det_c).query(true_c)
    return np.where(d <= max_dist, j, -1)
