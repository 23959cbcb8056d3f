"""Figures of a calibration and a prediction (matplotlib, Agg)."""
from __future__ import annotations

import matplotlib  # noqa: F401

import jax.numpy as jnp
import matplotlib.pyplot as plt
import numpy as np

from . import model as mdl


def plot_calibration(res, axes=None):
    """(a) measured vs fitted densification per run; (b) data collapsed on the master curves."""
    if axes is None:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    else:
        fig = axes[0].figure
    ax, bx = axes
    vals = res.fit.values
    marr = res.mean_master.arrays()
    data_theta = []
    for k, r in enumerate(res.runs):
        c = f"C{k}"
        ax.plot(r.time_s / 3600, r.relative_density, "o", ms=3, color=c, label=f"{r.name} measured")
        o = mdl.observe(marr, jnp.asarray(r.time_s), jnp.asarray(r.temperature_K), vals, res.T_ref)
        ax.plot(r.time_s / 3600, np.asarray(o["relative_density"]), "-", color=c, label=f"{r.name} fit")
        th = np.asarray(o["theta"])
        data_theta.append(th[th > 0])
        bx.semilogx(th[th > 0], r.relative_density[th > 0], "o", ms=3, color=c, label=r.name)
    for m in res.masters:
        bx.semilogx(np.exp(m.log_theta), m.relative_density, "-", color="0.6", lw=0.8)
    bx.semilogx(np.exp(res.mean_master.log_theta), res.mean_master.relative_density, "k-", lw=1.5, label="engine, seed mean")
    summ = res.summary()
    s = summ["parameters"]
    lof = summ["lack_of_fit"] or {}
    note = (f"\nreduced chi^2 {lof['chi2_reduced']:.3g}: the model does not describe these data" if lof.get("poor_fit")
            else "")
    ax.set_title((f"fit: Delta_ref = {np.exp(vals['log_delta_ref']):.3g} m^6/J/s (+-{100 * s['log_delta_ref']['se_total']:.1f} %),\n"
                  f"Q_b = {vals['Q_b'] / 1e3:.1f} +- {s['Q_b']['se_total'] / 1e3:.1f} kJ/mol" if "Q_b" in s else "fit") + note,
                 fontsize=9, color="C3" if note else "k")
    ax.set_xlabel("time (h)")
    ax.set_ylabel("relative density")
    ax.legend(fontsize=7)
    bx.set_xlabel("Theta = int Delta_b dt (m^6/J)")
    bx.set_ylabel("relative density")
    bx.set_title("master-curve collapse with the fitted (Delta_ref, Q_b)", fontsize=9)
    end = np.exp(res.mean_master.log_theta[-1])
    bx.axvline(end, color="0.3", ls=":", lw=1, label="end of the simulated master curve")
    bx.set_xlim(*theta_limits(np.concatenate(data_theta), end))
    bx.legend(fontsize=7)
    return fig


def theta_limits(data_theta, master_end, margin: float = 2.0):
    """Theta-axis limits (m^6/J) from the data: its positive range widened by ``margin`` on a log
    scale, extended to the end of the master curve when that lies within a decade of the data."""
    th = np.asarray(data_theta, float)
    th = th[th > 0]
    lo, hi = th.min() / margin, th.max() * margin
    if master_end > hi and master_end < 10 * th.max():
        hi = master_end * margin
    return lo, hi


def plot_prediction(pred, ax=None, title="prediction without refit"):
    if ax is None:
        fig, ax = plt.subplots(figsize=(5.5, 4.2))
    else:
        fig = ax.figure
    for k, (r, m, lo, hi) in enumerate(zip(pred.runs, pred.predicted, pred.band_lo, pred.band_hi)):
        c = f"C{k}"
        ax.fill_between(r.time_s / 3600, lo, hi, color=c, alpha=0.25, lw=0)
        ax.plot(r.time_s / 3600, r.relative_density, "o", ms=3, color=c, label=f"{r.name} measured")
        ax.plot(r.time_s / 3600, m, "-", color=c, label=f"{r.name} predicted (RMS {pred.rms[r.name]:.4f})")
    ax.set_xlabel("time (h)")
    ax.set_ylabel("relative density")
    ax.set_title(f"{title}; band {int(pred.level * 100)} %", fontsize=9)
    ax.legend(fontsize=7)
    return fig


def plot_demo(res, pred, path=None, pred_alt=None):
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.6))
    plot_calibration(res, axes[:2])
    plot_prediction(pred, axes[2], "porous sample, predicted without refit")
    if pred_alt is not None:
        for r, m in zip(pred_alt.runs, pred_alt.predicted):
            axes[2].plot(r.time_s / 3600, m, "--", color="0.4", lw=1)
        axes[2].plot([], [], "--", color="0.4", label=f"Delta_ref x2 (RMS {pred_alt.rms['all']:.4f})")
        axes[2].legend(fontsize=7)
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        plt.close(fig)
    return fig
