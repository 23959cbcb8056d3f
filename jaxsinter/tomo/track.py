"""Particle tracking between scans with the mean-field prediction as the predictor.

Plain nearest-neighbour linking fails once the shrinkage between two scans moves particles by
more than a fraction of their spacing (a 10 % linear shrinkage of a 100-particle-wide sample moves
its edge by 5 diameters). The predictor is the mean-field (uniform isotropic shrinkage) motion
(docs/physics.md §8):

    x_pred = x_G(b) + (rho_a / rho_b)^(1/3) (x_a - x_G(a)),

with x_G the centroid of the scan's interior particles and rho the densities measured on the two
scans (1 - eps = (rho_a / rho_b)^(1/3)); without densities the scale is 1. Particles are then
assigned one-to-one within a gate (distance to the prediction < ``gate`` x mean radius) by
``scipy.optimize.linear_sum_assignment`` on each connected group of candidate pairs, with "not
linked" costing the gate, so no particle is forced onto a far candidate. An affine map is then
fitted to the links and the assignment repeated with it as the predictor (``refine`` passes).

Nothing is dropped silently: :class:`Links` lists the lost particles of scan a (no partner within
the gate), the new ones of scan b, and the ambiguous links (a second candidate within the gate
closer than ``ambiguity_ratio`` x the chosen distance).
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from ..errors import InputError

DEFAULT_GATE = 0.8  # x mean radius
DEFAULT_AMBIGUITY_RATIO = 2.0
MIN_LINKS = 4
DEFAULT_MIN_LINKED_FRACTION = 0.5


@dataclasses.dataclass(frozen=True)
class Links:
    """Links between the particles of scan a and scan b.

    Attributes:
      partner: (Na,) index into scan b of each particle of scan a, -1 when lost.
      distance_um: (Na,) distance of the linked particle from its prediction (µm; NaN when lost).
      ambiguous: (Na,) bool, a second candidate within the gate closer than ambiguity_ratio x distance.
      lost: indices of scan a without a partner.  new: indices of scan b without a partner.
      scale: the mean-field scale (rho_a / rho_b)^(1/3) used by the first prediction.
      affine: (3, 4) the final predictor [A | b] (x_b = A x_a + b, µm).
    """

    partner: np.ndarray
    distance_um: np.ndarray
    ambiguous: np.ndarray
    lost: np.ndarray
    new: np.ndarray
    scale: float
    affine: np.ndarray

    @property
    def n_linked(self) -> int:
        return int(np.count_nonzero(self.partner >= 0))


def _check_points(x, name):
    x = np.asarray(x, np.float64)
    if x.ndim != 2 or x.shape[1] != 3 or x.shape[0] == 0:
        raise InputError(name, x.shape, "need a non-empty (N, 3) array of centres (µm)")
    if not np.isfinite(x).all():
        raise InputError(name, "NaN/inf", "centres must be finite")
    return x


def fit_affine(xa, xb, weights=None) -> np.ndarray:
    """Least-squares [A | b] (3, 4) with xb ~ A xa + b (needs >= 4 non-coplanar points)."""
    X = np.hstack([xa, np.ones((xa.shape[0], 1))])
    w = np.ones(xa.shape[0]) if weights is None else np.asarray(weights, np.float64)
    sol, *_ = np.linalg.lstsq(X * w[:, None], xb * w[:, None], rcond=None)
    return sol.T


def apply_affine(M, x) -> np.ndarray:
    return x @ M[:, :3].T + M[:, 3]


def _assign(pred, xb, gate):
    """One-to-one links within ``gate`` minimising total distance; ('not linked' costs the gate)."""
    na, nb = pred.shape[0], xb.shape[0]
    tree = cKDTree(xb)
    cand = tree.query_ball_point(pred, gate)
    rows = np.repeat(np.arange(na), [len(c) for c in cand])
    cols = np.fromiter((j for c in cand for j in c), int, count=rows.size)
    partner = np.full(na, -1)
    if rows.size == 0:
        return partner, rows, cols
    dist = np.linalg.norm(pred[rows] - xb[cols], axis=1)
    graph = coo_matrix((np.ones(rows.size), (rows, na + cols)), shape=(na + nb, na + nb))
    _, comp = connected_components(graph, directed=False)
    edge_comp = comp[rows]
    order = np.argsort(edge_comp, kind="stable")
    bounds = np.flatnonzero(np.diff(edge_comp[order])) + 1
    for grp in np.split(order, bounds):
        r, c, d = rows[grp], cols[grp], dist[grp]
        ur, ri = np.unique(r, return_inverse=True)
        uc, ci = np.unique(c, return_inverse=True)
        if ur.size == 1 and uc.size == 1:
            partner[ur[0]] = uc[0]
            continue
        # cost matrix padded with one 'unlinked' option per row and per column, both costing the gate
        n1, n2 = ur.size, uc.size
        big = 1e6 * gate
        C = np.full((n1 + n2, n2 + n1), big)
        C[ri, ci] = d
        C[np.arange(n1), n2 + np.arange(n1)] = gate
        C[n1 + np.arange(n2), np.arange(n2)] = gate
        C[n1:, n2:] = 0.0
        a, b = linear_sum_assignment(C)
        for i, j in zip(a, b):
            if i < n1 and j < n2 and C[i, j] < big:
                partner[ur[i]] = uc[j]
    return partner, rows, cols


def link(xa_um, xb_um, *, r_mean_um: float, rho_a: float | None = None, rho_b: float | None = None,
         interior_a=None, interior_b=None, gate: float = DEFAULT_GATE,
         ambiguity_ratio: float = DEFAULT_AMBIGUITY_RATIO, refine: int = 2,
         min_linked_fraction: float = DEFAULT_MIN_LINKED_FRACTION, names=("scan a", "scan b")) -> Links:
    """Link the particles of scan a (centres ``xa_um``) to those of scan b (see the module docstring).

    Args:
      xa_um, xb_um: (Na, 3), (Nb, 3) centres (µm).
      r_mean_um: mean particle radius (µm); the gate is ``gate`` x this.
      rho_a, rho_b: densities measured on each scan (mean-field scale); None: scale 1.
      interior_a, interior_b: bool masks of the particles whose centroid defines x_G (default all).
      refine: passes of affine re-prediction after the mean-field pass.
      min_linked_fraction: fewer links than this fraction of the smaller scan means the scans do
        not overlap (two unrelated packings link ~30 % by chance at the default gate; two scans of
        one sample > 95 %).
      names: how errors name the two scans.
    Raises:
      InputError for empty or non-finite centres, a gate <= 0, or scans with no overlap (fewer
      than ``min_linked_fraction`` of the smaller scan, or fewer than 4, linked).
    """
    xa, xb = _check_points(xa_um, names[0]), _check_points(xb_um, names[1])
    if not (np.isfinite(r_mean_um) and r_mean_um > 0):
        raise InputError("r_mean_um", r_mean_um, "mean radius must be > 0 µm")
    if not (np.isfinite(gate) and gate > 0):
        raise InputError("gate", gate, "must be > 0 (x mean radius)")
    scale = 1.0
    if rho_a is not None and rho_b is not None:
        for nm, rho in ((f"density of {names[0]}", rho_a), (f"density of {names[1]}", rho_b)):
            if not (np.isfinite(rho) and 0 < rho <= 1):
                raise InputError(nm, rho, "relative density must be in (0, 1]")
        scale = float((rho_a / rho_b) ** (1 / 3))
    ia = np.ones(xa.shape[0], bool) if interior_a is None else np.asarray(interior_a, bool)
    ib = np.ones(xb.shape[0], bool) if interior_b is None else np.asarray(interior_b, bool)
    ga, gb = xa[ia].mean(axis=0) if ia.any() else xa.mean(0), xb[ib].mean(axis=0) if ib.any() else xb.mean(0)
    M = np.hstack([scale * np.eye(3), (gb - scale * ga)[:, None]])
    g = gate * r_mean_um
    for it in range(refine + 1):
        pred = apply_affine(M, xa)
        partner, rows, cols = _assign(pred, xb, g)
        ok = partner >= 0
        if ok.sum() < max(MIN_LINKS, min_linked_fraction * min(xa.shape[0], xb.shape[0])):
            raise InputError("scans", f"{names[0]} -> {names[1]}",
                             f"no overlap: {int(ok.sum())} of {min(xa.shape[0], xb.shape[0])} particles within the "
                             f"gate ({g:.3g} µm) of their mean-field prediction; are these scans of the same region?")
        if it < refine:
            M = fit_affine(xa[ok], xb[partner[ok]])
    dist = np.full(xa.shape[0], np.nan)
    dist[ok] = np.linalg.norm(pred[ok] - xb[partner[ok]], axis=1)
    # ambiguity: another candidate of the same particle within the gate and close to the chosen one
    d_all = np.linalg.norm(pred[rows] - xb[cols], axis=1)
    other = cols != partner[rows]
    second = np.full(xa.shape[0], np.inf)
    np.minimum.at(second, rows[other], d_all[other])
    ambiguous = ok & (second < ambiguity_ratio * np.maximum(dist, 1e-12))
    new = np.setdiff1d(np.arange(xb.shape[0]), partner[ok])
    return Links(partner, dist, ambiguous, np.flatnonzero(~ok), new, scale, M)


def link_scans(centres_um, r_mean_um: float, densities=None, interiors=None, **kw):
    """Link a sequence of scans pairwise (scan k -> k+1); returns (tracks, links).

    ``tracks`` is (T, S) int: for track t the row index of its particle in scan s, -1 where it is
    absent (lost, or not yet seen: particles new in scan s start a track there).
    """
    S = len(centres_um)
    if S < 2:
        raise InputError("scans", S, "need at least two scans to track")
    links = []
    for s in range(S - 1):
        links.append(link(centres_um[s], centres_um[s + 1], r_mean_um=r_mean_um,
                          rho_a=None if densities is None else densities[s],
                          rho_b=None if densities is None else densities[s + 1],
                          interior_a=None if interiors is None else interiors[s],
                          interior_b=None if interiors is None else interiors[s + 1],
                          names=(f"scan {s}", f"scan {s + 1}"), **kw))
    rows = [[i] + [-1] * (S - 1) for i in range(len(centres_um[0]))]
    current = {i: t for t, i in enumerate(range(len(centres_um[0])))}  # row in scan s -> track
    for s, lk in enumerate(links):
        nxt = {}
        for i, t in current.items():
            j = int(lk.partner[i])
            if j >= 0:
                rows[t][s + 1] = j
                nxt[j] = t
        for j in lk.new:
            rows.append([-1] * (s + 1) + [int(j)] + [-1] * (S - s - 2))
            nxt[int(j)] = len(rows) - 1
        current = nxt
    return np.asarray(rows, int), links
