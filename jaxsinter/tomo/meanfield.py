"""Mean-field analysis of particle trajectories (images or DEM): affine fit, non-affine residual,
rearrangement flags, densification from the shrinkage, and the trajectory figure.

Mean field (docs/physics.md §8): uniform isotropic shrinkage about the centroid,

    x_mf(t) = x_G(t) + (1 - eps(t)) (x(0) - x_G(0)),   eps = 1 - (rho0 / rho(t))^(1/3).

The measured displacement field is fitted by an affine map x(t) ~ A(t) x(0) + b(t) (least
squares over the particles present in both scans, refitted without the flagged ones so a
rearranging region does not tilt the fit); the non-affine residual is u = x(t) - A x(0) - b.
A particle is flagged as rearranging when the median of |u| over itself and its ``neighbours``
nearest particles (in scan 0) exceeds ``threshold`` x the mean radius: the median rejects an
isolated mislocated centre, a coherent region passes. Densification from the images follows
from the volume change of the affine map, rho(t) = rho(0) / det A(t) (matter is conserved; the
affine map measures the sample's shrinkage independently of the overlap lenses, which a grey
level fraction counts once).

:func:`tracks_from_run` turns a DEM run file into the same trajectory array (identities are
known; periodic jumps are unwrapped), so images and simulation are compared with one metric.
"""
from __future__ import annotations

import dataclasses

import numpy as np
from scipy.spatial import cKDTree

from ..errors import InputError
from .track import apply_affine, fit_affine

DEFAULT_THRESHOLD = 0.5  # x mean radius
DEFAULT_NEIGHBOURS = 6


@dataclasses.dataclass(frozen=True)
class MeanFieldAnalysis:
    """Result of :func:`analyse` (lengths in µm).

    Attributes:
      affine: (S, 3, 4) [A | b] mapping scan-0 centres to scan s.
      eps_affine: (S,) linear shrinkage 1 - det(A)^(1/3).
      eps_density: (S,) 1 - (rho0 / rho_s)^(1/3) from the given densities (NaN without).
      residual_um: (T, S, 3) non-affine residual (NaN where a track is absent in scan 0 or s).
      meanfield_residual_um: (T, S, 3) x - x_mf of the isotropic mean field (eps from the
        densities when given, else eps_affine).
      flags: (T, S) bool rearranging (see the module docstring).
      rms_nonaffine_over_r: (S,) RMS |residual| / mean radius.
      density_from_shrinkage: (S,) rho0 / det A (NaN without rho0).
      threshold_um: the flag threshold (µm).
    """

    affine: np.ndarray
    eps_affine: np.ndarray
    eps_density: np.ndarray
    residual_um: np.ndarray
    meanfield_residual_um: np.ndarray
    flags: np.ndarray
    rms_nonaffine_over_r: np.ndarray
    density_from_shrinkage: np.ndarray
    threshold_um: float

    def summary(self) -> dict:
        """JSON-ready per-scan numbers."""
        return {"eps_affine": self.eps_affine.tolist(), "eps_density": self.eps_density.tolist(),
                "rms_nonaffine_over_r": self.rms_nonaffine_over_r.tolist(),
                "n_flagged": self.flags.sum(axis=0).astype(int).tolist(),
                "density_from_shrinkage": self.density_from_shrinkage.tolist(),
                "threshold_um": self.threshold_um,
                "affine": self.affine.tolist()}


def _flags(x0, umag, present, r_mean, threshold, k):
    out = np.zeros(x0.shape[0], bool)
    idx = np.flatnonzero(present)
    if idx.size == 0:
        return out
    kk = min(k + 1, idx.size)
    _, nb = cKDTree(x0[idx]).query(x0[idx], kk)
    nb = np.asarray(nb).reshape(idx.size, kk)
    out[idx] = np.median(umag[idx][nb], axis=1) > threshold * r_mean
    return out


def analyse(positions_um, r_mean_um: float, densities=None, *, threshold: float = DEFAULT_THRESHOLD,
            neighbours: int = DEFAULT_NEIGHBOURS, robust_passes: int = 2) -> MeanFieldAnalysis:
    """Mean-field analysis of trajectories ``positions_um`` (T tracks, S scans, 3; NaN where absent).

    ``densities``: (S,) relative densities of the scans (optional; gives eps_density, the isotropic
    mean field and the densification from the shrinkage). Raises InputError for fewer than two
    scans, fewer than 4 tracks present in scan 0 and another scan, or bad densities.
    """
    X = np.asarray(positions_um, np.float64)
    if X.ndim != 3 or X.shape[2] != 3 or X.shape[1] < 2:
        raise InputError("positions_um", X.shape, "need (tracks, scans >= 2, 3) centres")
    if not (np.isfinite(r_mean_um) and r_mean_um > 0):
        raise InputError("r_mean_um", r_mean_um, "mean radius must be > 0 µm")
    T, S, _ = X.shape
    rho = None
    if densities is not None:
        rho = np.asarray(densities, np.float64).reshape(-1)
        if rho.size != S or not (np.isfinite(rho).all() and (rho > 0).all() and (rho <= 1).all()):
            raise InputError("densities", rho.tolist(), f"need {S} relative densities in (0, 1]")
    present = np.isfinite(X).all(axis=2)
    x0 = X[:, 0]
    affine = np.zeros((S, 3, 4))
    affine[0] = np.hstack([np.eye(3), np.zeros((3, 1))])
    res = np.full_like(X, np.nan)
    mf = np.full_like(X, np.nan)
    flags = np.zeros((T, S), bool)
    eps_d = np.full(S, np.nan) if rho is None else 1 - np.cbrt(rho[0] / rho)
    res[present[:, 0], 0] = 0.0
    mf[present[:, 0], 0] = 0.0
    for s in range(1, S):
        both = present[:, 0] & present[:, s]
        if both.sum() < 4:
            raise InputError("tracks", f"scan 0 and scan {s}", f"only {int(both.sum())} particles in both; need >= 4")
        use = both.copy()
        for _ in range(robust_passes + 1):
            M = fit_affine(x0[use], X[use, s])
            u = np.full((T, 3), np.nan)
            u[both] = X[both, s] - apply_affine(M, x0[both])
            umag = np.linalg.norm(np.nan_to_num(u), axis=1)
            f = _flags(x0, umag, both, r_mean_um, threshold, neighbours)
            if (both & ~f).sum() < 4 or np.array_equal(use, both & ~f):
                break
            use = both & ~f
        affine[s], res[:, s], flags[:, s] = M, u, f
        eps = eps_d[s] if rho is not None else 1 - np.cbrt(np.linalg.det(M[:, :3]))
        g0, gs = x0[both].mean(axis=0), X[both, s].mean(axis=0)
        mf[both, s] = X[both, s] - (gs + (1 - eps) * (x0[both] - g0))
    eps_a = 1 - np.cbrt(np.linalg.det(affine[:, :, :3]))
    umag = np.linalg.norm(res, axis=2)
    rms = np.array([np.sqrt(np.nanmean(umag[:, s] ** 2)) for s in range(S)]) / r_mean_um
    dens = np.full(S, np.nan) if rho is None else rho[0] / np.linalg.det(affine[:, :, :3])
    return MeanFieldAnalysis(affine, eps_a, eps_d, res, mf, flags, rms, dens, threshold * r_mean_um)


@dataclasses.dataclass(frozen=True)
class RunTracks:
    """Trajectories of a DEM run file in the tomography frame (µm).

    positions_um (N, F, 3) unwrapped centres; radii_um (N,); times_s (F,); densities (F,) the
    run's relative density at each frame.
    """

    positions_um: np.ndarray
    radii_um: np.ndarray
    times_s: np.ndarray
    densities: np.ndarray


def tracks_from_run(run) -> RunTracks:
    """:class:`RunTracks` of a run file (path or :class:`jaxsinter.io.hdf5.RunData`)."""
    from ..io.hdf5 import read_run

    data = read_run(run) if not hasattr(run, "positions_m") else run
    F = data.positions_m.shape[0]
    if F < 2:
        raise InputError("run", F, "the run file needs at least two frames")
    s = np.stack([np.linalg.solve(data.cells_m[f], data.positions_m[f].T).T for f in range(F)])
    ds = s - s[0]
    ds -= np.round(ds)  # a particle that crossed the periodic boundary keeps its identity
    x = np.stack([(s[0] + ds[f]) @ data.cells_m[f].T for f in range(F)], axis=1) * 1e6
    o = data.observables
    rho = np.interp(data.times_s, o["time_s"], o["relative_density"])
    return RunTracks(x, data.packing.radii_m * 1e6, np.asarray(data.times_s), rho)


def plot_trajectories(positions_um, analysis: MeanFieldAnalysis, path, *, plane: str = "xz",
                      slab_um: float | None = None, amplify: float = 1.0, title: str = ""):
    """Figure of real vs mean-field trajectories projected on ``plane`` ("xy", "xz" or "yz") for the
    tracks whose scan-0 centre lies within ``slab_um`` (default 2 mean spacings) of the sample's
    mid-plane; the non-affine part is magnified ``amplify`` times. Flagged tracks in red."""
    from matplotlib.figure import Figure  # no pyplot: the caller's backend is left alone

    axes = {"x": 0, "y": 1, "z": 2}
    if len(plane) != 2 or any(c not in axes for c in plane) or plane[0] == plane[1]:
        raise InputError("plane", plane, "use two of x, y, z, e.g. 'xz'")
    a, b = axes[plane[0]], axes[plane[1]]
    c = 3 - a - b
    X = np.asarray(positions_um, np.float64)
    T, S, _ = X.shape
    present = np.isfinite(X).all(axis=2)
    x0 = X[:, 0]
    ok0 = present[:, 0]
    mid = np.nanmedian(x0[ok0, c])
    if slab_um is None:
        span = np.ptp(x0[ok0], axis=0)
        slab_um = 2.0 * np.cbrt(np.prod(span) / max(ok0.sum(), 1))
    sel = np.flatnonzero(ok0 & (np.abs(x0[:, c] - mid) <= slab_um))
    mf_pos = np.stack([apply_affine(analysis.affine[s], x0) for s in range(S)], axis=1)
    shown = mf_pos + amplify * analysis.residual_um
    fig = Figure(figsize=(6, 6))
    ax = fig.add_subplot()
    for t in sel:
        ok = np.isfinite(shown[t, :, 0])
        flagged = analysis.flags[t].any()
        ax.plot(mf_pos[t, ok, a], mf_pos[t, ok, b], "--", color="0.6", lw=0.8)
        ax.plot(shown[t, ok, a], shown[t, ok, b], "-", color="C3" if flagged else "C0", lw=1.0)
        ax.plot(shown[t, ok, a][-1:], shown[t, ok, b][-1:], "o", color="C3" if flagged else "C0", ms=2)
    ax.plot([], [], "--", color="0.6", label="mean field (affine)")
    ax.plot([], [], "-", color="C0", label="measured" + (f" (non-affine x{amplify:g})" if amplify != 1 else ""))
    ax.plot([], [], "-", color="C3", label="flagged: rearrangement")
    ax.set_xlabel(f"{plane[0]} (µm)")
    ax.set_ylabel(f"{plane[1]} (µm)")
    ax.set_aspect("equal")
    ax.legend(loc="upper right", fontsize=8)
    ax.set_title(title or f"{sel.size} tracks within {slab_um:.3g} µm of the mid-plane")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    return path
