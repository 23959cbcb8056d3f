"""How well a fit describes its data, and where its numbers cannot be trusted.

* Lack of fit: the residuals are weighted by the sample's stated ``density_uncertainty``
  sigma; the reduced chi^2 = sum (r / sigma)^2 / (n - p) is ~1 when the model describes the
  data to within the noise. Far above 1 (beyond ``chi2_limit``: 1 + max(1, 4 sqrt(2 / dof)),
  i.e. at least twice the stated variance and four standard deviations of chi^2_red) the model
  misses physics, and the Gauss-Newton standard errors (which assume the residual is noise)
  do not include that model error.
* Unphysical values: a parameter outside its physical range (a negative temperature lag, a
  thermal expansion of the wrong sign) is flagged.
* Extrapolation: a measured point whose Theta lies beyond the end of the simulated master curve
  is outside what the engine computed (docs/physics.md, master sintering curve).
"""
from __future__ import annotations

import math

import numpy as np

LACK_OF_FIT = "the model does not describe these data; run `fitting discover`"
MODEL_ERROR_NOTE = ("the standard errors assume the residual is measurement noise; they do not include the "
                    "model error of a poor fit")


def _parameters() -> dict:
    from .model import PARAMETERS  # the base parameters and every registered effect's

    return PARAMETERS


def physical_range(name: str) -> tuple:
    """(low, high), inclusive, of a model parameter, from its :class:`fitting.effects.Parameter`
    (the effect registry for effect parameters); unconstrained for names that are not parameters."""
    p = _parameters().get(name)
    return (-math.inf, math.inf) if p is None else tuple(p.physical_range)


def chi2_limit(dof: int) -> float:
    """Reduced chi^2 above which the fit is declared poor (see the module docstring)."""
    return 1.0 + max(1.0, 4.0 * math.sqrt(2.0 / max(dof, 1)))


def lack_of_fit(weighted_residual, n_params: int, stated_sigma) -> dict:
    """Reduced chi^2 of residuals already divided by the stated sigma (None: not stated)."""
    r = np.asarray(weighted_residual, float)
    dof = max(r.size - n_params, 1)
    if stated_sigma is None:
        return dict(chi2_reduced=None, dof=dof, chi2_limit=chi2_limit(dof), stated_sigma=None, poor_fit=False,
                    note="no density_uncertainty stated for these runs: chi^2 not available")
    chi2 = float(r @ r) / dof
    poor = chi2 > chi2_limit(dof)
    out = dict(chi2_reduced=chi2, dof=dof, chi2_limit=chi2_limit(dof), stated_sigma=stated_sigma, poor_fit=bool(poor))
    if poor:
        out["warning"] = (f"{LACK_OF_FIT} (reduced chi^2 = {chi2:.3g} > {chi2_limit(dof):.3g} against the stated "
                          f"density_uncertainty {_fmt_sigma(stated_sigma)})")
        out["note"] = MODEL_ERROR_NOTE
    return out


def _fmt_sigma(s):
    s = np.atleast_1d(np.asarray(s, float))
    return f"{s[0]:g}" if np.all(s == s[0]) else f"{s.min():g}-{s.max():g}"


def unphysical(values: dict, names) -> list[str]:
    """Flags for fitted parameters outside their physical range."""
    flags = []
    for n in names:
        lo, hi = physical_range(n)
        v = float(values[n])
        if not (lo <= v <= hi):
            p = _parameters().get(n)
            why = (p.unphysical_reason if p is not None else "") or f"outside [{lo:g}, {hi:g}]"
            flags.append(f"{n} = {v:.4g} is unphysical: {why}")
    return flags


def beyond_master(theta, master_log_theta_end: float) -> np.ndarray:
    """Mask of the points whose Theta (m^6/J) lies beyond the end of the simulated master curve."""
    th = np.asarray(theta, float)
    return th > math.exp(float(master_log_theta_end)) * (1 + 1e-12)


def extrapolation_report(run_names, thetas, masters_log_theta_end: float) -> dict:
    """Per run: number of points beyond the simulated Theta range and the first such index."""
    out = {}
    for name, th in zip(run_names, thetas):
        m = beyond_master(th, masters_log_theta_end)
        out[name] = dict(n_beyond=int(m.sum()), n=int(m.size), first_index=int(np.argmax(m)) if m.any() else None)
    return out


def extrapolation_warning(rep: dict, what: str = "fit points") -> str | None:
    bad = {k: v["n_beyond"] for k, v in rep.items() if v["n_beyond"]}
    if not bad:
        return None
    return (f"{what} beyond the end of the simulated master curve (Theta outside the engine run; raise "
            f"[simulation].stop_density): " + ", ".join(f"{k}: {n}" for k, n in bad.items()))
