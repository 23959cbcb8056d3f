"""Master-sintering-curve baseline (Su & Johnson 1996, docs/physics.md "master sintering curve").

The classic, engine-free model the discrepancy workflow is compared with:

    work of sintering   Theta_MSC(t; Q) = int_0^t exp(-Q / (R T)) / T dt'     (s/K)
    master curve        rho = rho0 + (1 - rho0) / (1 + exp(-(ln Theta_MSC - a) / b))

with T linear between the measured samples (Theta integrated by the trapezoid rule on
``N_SUB`` substeps per interval, in scaled form so that exp(-Q/RT) ~ 1e-15 does not lose
precision). Q (J/mol) is the activation energy that collapses every schedule onto one curve:
for each Q the sigmoid (a, b) is fitted to all points by least squares in density, and Q is the
minimiser of that residual (bounded Brent search after a coarse grid). rho0 is the sample's green
density (stated, not fitted), as in Su & Johnson's sigmoid. Points with Theta = 0 (the first
sample of a run that starts the integral) carry no information on ln Theta and are left out of
the fit and of every RMS.

:func:`held_out` is the leave-one-schedule-out prediction: Q and (a, b) from the other runs, the
held-out run predicted from its own temperature history.
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
from scipy.optimize import least_squares, minimize_scalar

from jaxsinter.core.params import R_GAS

N_SUB = 16  # trapezoid substeps per measured interval (T linear between samples)
Q_RANGE_J_PER_MOL = (50e3, 2000e3)


def log_work_of_sintering(t, T, Q: float) -> np.ndarray:
    """ln Theta_MSC (ln(s/K)) at the measured times t (s) of temperatures T (K), Theta(t_0) = 0
    (-inf there)."""
    t, T = np.asarray(t, float), np.asarray(T, float)
    u = np.linspace(0.0, 1.0, N_SUB + 1)
    Ts = T[:-1, None] + (T[1:] - T[:-1])[:, None] * u  # (intervals, substeps)
    expo = -Q / (R_GAS * Ts) - np.log(Ts)
    c = float(expo.max())
    f = np.exp(expo - c)
    inc = 0.5 * (f[:, 1:] + f[:, :-1]).sum(axis=1) / N_SUB * np.diff(t)
    theta = np.concatenate([[0.0], np.cumsum(inc)])
    with np.errstate(divide="ignore"):
        return np.log(theta) + c


def sigmoid(x, a: float, b: float, rho0: float):
    """Su & Johnson's master curve rho(ln Theta) (1)."""
    return rho0 + (1.0 - rho0) / (1.0 + np.exp(-(np.asarray(x) - a) / b))


@dataclasses.dataclass(frozen=True)
class MSCFit:
    """Fitted master sintering curve.

    Attributes:
      Q: activation energy (J/mol). a, b: sigmoid centre and width in ln Theta (ln(s/K), 1).
      rho0: green density (1). rms: RMS density residual over the fitted points (1).
      runs: names of the runs fitted.
    """

    Q: float
    a: float
    b: float
    rho0: float
    rms: float
    runs: tuple

    def predict(self, t, T) -> np.ndarray:
        """Density (1) at the times t (s) of temperatures T (K); rho0 where Theta = 0."""
        x = log_work_of_sintering(t, T, self.Q)
        return np.where(np.isfinite(x), sigmoid(np.where(np.isfinite(x), x, 0.0), self.a, self.b, self.rho0),
                        self.rho0)


def _points(runs, Q):
    xs, ys = [], []
    for r in runs:
        x = log_work_of_sintering(r.time_s, r.temperature_K, Q)
        ok = np.isfinite(x)
        xs.append(x[ok])
        ys.append(np.asarray(r.relative_density, float)[ok])
    return np.concatenate(xs), np.concatenate(ys)


def _fit_curve(x, y, rho0, start=None):
    """(a, b, sum of squares) of the sigmoid on points (x, y)."""
    if start is None:  # centre: where the data pass halfway to 1; width: a tenth of the x range
        half = rho0 + 0.5 * (1.0 - rho0)
        a0 = float(x[np.argmin(np.abs(y - half))]) if np.any(y > half) else float(x.max())
        start = (a0, max(0.1 * float(np.ptp(x)), 0.1))
    r = least_squares(lambda p: sigmoid(x, p[0], p[1], rho0) - y, start,
                      bounds=([-np.inf, 1e-3], [np.inf, np.inf]), x_scale=[1.0, 0.1])
    return float(r.x[0]), float(r.x[1]), float(2.0 * r.cost)


def fit_msc(runs, rho0: float, q_range=Q_RANGE_J_PER_MOL, n_grid: int = 40) -> MSCFit:
    """Q (J/mol) that collapses ``runs`` onto one sigmoid, and the sigmoid (see the module
    docstring). ``rho0``: the stated green density (1)."""
    runs = list(runs)
    if len(runs) < 2:
        from jaxsinter.errors import InputError

        raise InputError("runs", [r.name for r in runs], "the master sintering curve needs >= 2 schedules for Q")
    ssr = lambda q: _fit_curve(*_points(runs, q), rho0)[2]
    grid = np.geomspace(*q_range, n_grid)
    vals = [ssr(q) for q in grid]
    i = int(np.argmin(vals))
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, n_grid - 1)]
    q = float(minimize_scalar(ssr, bounds=(lo, hi), method="bounded", options=dict(xatol=1.0)).x)
    x, y = _points(runs, q)
    a, b, s = _fit_curve(x, y, rho0)
    return MSCFit(q, a, b, float(rho0), math.sqrt(s / y.size), tuple(r.name for r in runs))


def held_out(runs, rho0: float, **kw) -> dict:
    """Leave-one-schedule-out: per held-out run, the MSC fitted on the others and the RMS
    density error (1) of its prediction (points with Theta > 0)."""
    runs = list(runs)
    out = {}
    for k, r in enumerate(runs):
        f = fit_msc(runs[:k] + runs[k + 1:], rho0, **kw)
        ok = np.isfinite(log_work_of_sintering(r.time_s, r.temperature_K, f.Q))
        err = f.predict(r.time_s, r.temperature_K)[ok] - np.asarray(r.relative_density, float)[ok]
        out[r.name] = dict(rms=float(np.sqrt(np.mean(err**2))), max=float(np.max(np.abs(err))),
                           Q_J_per_mol=f.Q, a=f.a, b=f.b, n=int(ok.sum()))
    return out
