"""Host-side checks between chunks: unconverged solves, non-finite states, stalled steps.

Each compiled chunk returns per-step records; the host loop (:mod:`jaxsinter.run.simulate`) passes
every variant's new rows here and a failed check stops the run with an error that says why,
instead of recording the failure and grinding on.

What sets a step is recorded by the engine (``limit_kind``, ``limit_excess``; see
:func:`jaxsinter.core.engine.step_limit`) and translated to particle indices here
(:func:`limit_particles`), so that a slow run explains itself: which kind of limit, which
pairs, of which size class.

Stall criterion (:class:`StallCheck`). A growing neck that sets the step changes its
indentation about as fast as a free pair of its radii and neck would grow (``limit_excess``
~ 1; docs/physics.md, free pair): its step is as long as its own physics allows, however small
the particle. A step is *held* when the limiting pair's indentation changes ``max_excess``
times faster than that, i.e. the pair is driven by the motion of loosely bonded neighbours
(rolling against the regularising drag, chatter of a dangling particle) and the explicit step
in Theta is that many times shorter than the neck's own growth would allow. A run stalls when
the median excess over the last ``window_steps`` steps exceeds ``max_excess``.
"""
from __future__ import annotations

import collections
import dataclasses

import numpy as np

from ..core.engine import LIMIT_KINDS
from ..errors import SolverError, StallError


@dataclasses.dataclass(frozen=True)
class StallCheck:
    """Stop a run whose steps are held by driven pairs (module docstring).

    Attributes:
      window_steps: the run stalls when the median ``limit_excess`` of the last ``window_steps``
        steps (whole chunks, at least two) exceeds ``max_excess``.
      max_excess: limiting pair's indentation rate over its free-pair growth rate (1).
    """

    window_steps: int = 1000
    max_excess: float = 30.0


def limit_particles(rows: dict, idx: np.ndarray) -> dict:
    """Replace ``limit_pair`` / ``limit_particle`` (indices in the chunk's pair list / particles)
    by ``limit_i`` and ``limit_j``: the particles of the pair that set each step (-1 where none;
    a displacement limit names its particle in ``limit_i``)."""
    rows = dict(rows)
    k = np.asarray(rows.pop("limit_pair")).astype(np.int64)
    p = np.asarray(rows.pop("limit_particle")).astype(np.int64)
    has = k >= 0
    ks = np.where(has, k, 0)
    rows["limit_i"] = np.where(has, idx[0][ks], p).astype(np.float64)
    rows["limit_j"] = np.where(has, idx[1][ks], -1).astype(np.float64)
    return rows


def check_chunk(variant: int, rows: dict, state, cg_maxiter: int, cg_tol: float, fixed_iterations: int) -> None:
    """Raise :class:`SolverError` when a step of the chunk did not converge or the state is not finite."""
    if not rows or len(rows["time_s"]) == 0:
        return
    leaves = [np.asarray(x) for x in (state.s, state.H, state.t, state.theta)]
    bad_rows = [name for name in ("relative_density", "dt_s", "theta", "cg_residual")
                if not np.all(np.isfinite(rows[name]))]
    if not all(np.all(np.isfinite(x)) for x in leaves) or bad_rows:
        t = rows["time_s"]
        raise SolverError(f"variant {variant}: the state is not finite after t = {float(t[-1]):.6g} s "
                          f"(non-finite records: {bad_rows or 'none'}; state: "
                          f"{'finite' if all(np.all(np.isfinite(x)) for x in leaves) else 'not finite'})")
    if fixed_iterations > 0:
        return  # a fixed iteration count is deliberately unconverged (batch-deterministic sweeps)
    it, res = np.asarray(rows["cg_iterations"]), np.asarray(rows["cg_residual"])
    hit = np.flatnonzero((it >= cg_maxiter) & (res > cg_tol))
    if hit.size:
        s = hit[0]
        raise SolverError(f"variant {variant}: the CG solve reached cg_maxiter = {cg_maxiter} at t = "
                          f"{float(rows['time_s'][s]):.6g} s (density {float(rows['relative_density'][s]):.4f}) "
                          f"with relative residual {float(res[s]):.2e} > cg_tol = {cg_tol:g} "
                          f"({hit.size} such steps in the chunk); raise StepOptions.cg_maxiter or see "
                          f"StepOptions.neck_bending / regularisation")


class StallDetector:
    """Per-variant windows of the step-limit records (see :class:`StallCheck`)."""

    def __init__(self, check: StallCheck | None, radii: list[np.ndarray]):
        self.check = check
        self.radii = radii
        self.windows = collections.defaultdict(collections.deque)

    def update(self, variant: int, rows: dict, coordination) -> None:
        """Add a chunk's rows; raise :class:`StallError` when the variant stalls.
        ``coordination``: callable () -> (N,) contacts per particle (only called on a stall)."""
        if self.check is None or not rows or len(rows["time_s"]) == 0:
            return
        win = self.windows[variant]
        win.append({k: np.asarray(rows[k]) for k in ("limit_kind", "limit_excess", "limit_i", "limit_j",
                                                    "relative_density", "theta", "time_s")})
        while len(win) > 2 and sum(len(c["time_s"]) for c in list(win)[1:]) >= self.check.window_steps:
            win.popleft()
        n = sum(len(c["time_s"]) for c in win)
        if len(win) < 2 or n < self.check.window_steps:
            return
        ex = np.concatenate([c["limit_excess"] for c in win])
        excess = np.nanmedian(np.where(np.isfinite(ex), ex, 0.0))
        if excess > self.check.max_excess:
            raise StallError(self.message(variant, win, excess, coordination()))

    def message(self, variant, win, excess, coordination) -> str:
        cat = lambda k: np.concatenate([c[k] for c in win])  # noqa: E731
        kind, i, j = cat("limit_kind").astype(int), cat("limit_i").astype(int), cat("limit_j").astype(int)
        rho, theta, t = cat("relative_density"), cat("theta"), cat("time_s")
        R = self.radii[variant]
        Rm = float(R.mean())
        pairs = collections.Counter((int(min(a, b)), int(max(a, b)), int(k)) for a, b, k in zip(i, j, kind) if k <= 1)
        top = pairs.most_common(5)
        held = "; ".join(f"{LIMIT_KINDS[k]} ({a}, {b}): radii {R[a] / Rm:.2f}, {R[b] / Rm:.2f} R_mean, "
                         f"contacts {int(coordination[a])} / {int(coordination[b])}, {c} steps"
                         for (a, b, k), c in top)
        dth = np.diff(theta)
        return (f"variant {variant} stalled: over its last {kind.size} steps (t {t[0]:.4g} -> {t[-1]:.4g} s, "
                f"density {rho[0]:.4f} -> {rho[-1]:.4f}, median Theta per step {np.median(dth) if dth.size else 0:.3e} "
                f"m^6/J) the step was set by pairs whose indentation changes {excess:.3g} times faster than their "
                f"own necks grow (limit {self.check.max_excess:g}, StallCheck): {held or 'no pair'}. "
                f"Loosely bonded particles roll or chatter against the regularising drag: keep "
                f"StepOptions.neck_bending = True (neck moments, the default) with rotations, or remove them")


def limit_summary(rows: dict, radii: np.ndarray) -> str:
    """One progress-line phrase: the most frequent step limit of a chunk, with the size class
    (min radius of the limiting pair / mean radius) for necks and gaps."""
    if not rows or len(rows.get("limit_kind", ())) == 0:
        return ""
    kind = np.asarray(rows["limit_kind"]).astype(int)
    k = int(np.bincount(kind).argmax())
    share = float(np.mean(kind == k))
    text = f"{LIMIT_KINDS[k]} {100 * share:.0f}%"
    if k <= 1:
        sel = kind == k
        i, j = np.asarray(rows["limit_i"])[sel].astype(int), np.asarray(rows["limit_j"])[sel].astype(int)
        r = np.minimum(radii[i], radii[j]) / radii.mean()
        text += f" (r_min {np.median(r):.2f} R_mean, excess {np.nanmedian(np.asarray(rows['limit_excess'])[sel]):.2g})"
    return text


def limit_table(observables: dict, radii: np.ndarray, edges=(0.5, 0.8, 1.25, 2.0)) -> dict:
    """Share of steps per limit kind and, for necks and gaps, per size class of the limiting pair
    (min radius / mean radius, classes split at ``edges``): {(kind, class label): fraction}."""
    kind = np.asarray(observables["limit_kind"][:-1]).astype(int)
    i = np.asarray(observables["limit_i"][:-1]).astype(int)
    j = np.asarray(observables["limit_j"][:-1]).astype(int)
    labels = [f"<{edges[0]}"] + [f"{a}-{b}" for a, b in zip(edges[:-1], edges[1:])] + [f">{edges[-1]}"]
    out = collections.Counter()
    for k in np.unique(kind):
        sel = kind == k
        if k <= 1:
            r = np.minimum(radii[i[sel]], radii[j[sel]]) / radii.mean()
            for c, n in zip(*np.unique(np.digitize(r, edges), return_counts=True)):
                out[(LIMIT_KINDS[k], labels[c])] += n
        else:
            out[(LIMIT_KINDS[k], "")] += int(sel.sum())
    return {key: n / max(kind.size, 1) for key, n in out.items()}
