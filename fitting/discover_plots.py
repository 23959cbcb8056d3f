"""Figure of a discovery report: data with the base and extended fits, residuals before and
after, and the probe shapes (matplotlib, Agg)."""
from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np

from .discover import curves


def plot_discovery(report: dict, runs, masters):
    c = curves(report, runs, masters)
    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5))
    a, b, d, e = ax.ravel()
    label = "+".join(report["final"]["effects"]) or "base"
    for k, r in enumerate(runs):
        col = f"C{k}"
        h = r.time_s / 3600
        a.plot(h, r.relative_density, "o", ms=2.5, color=col, label=f"{r.name} data")
        a.plot(h, c["base"][k], "--", color=col, lw=1)
        a.plot(h, c["final"][k], "-", color=col, lw=1.2)
        b.plot(h, r.relative_density - c["base"][k], "o", ms=2.5, color=col, label=r.name)
        d.plot(h, r.relative_density - c["final"][k], "o", ms=2.5, color=col, label=r.name)
    a.plot([], [], "k--", lw=1, label="base fit")
    a.plot([], [], "k-", lw=1.2, label=f"extended: {label}")
    a.set(xlabel="time (h)", ylabel="relative density", title=f"verdict: {report['verdict']}")
    a.legend(fontsize=7)
    sig = report["noise"]["density"]
    for axx, key, ttl in ((b, "gap_before", "residual, base"), (d, "gap_after", f"residual, {label}")):
        axx.axhspan(-2 * sig, 2 * sig, color="0.9")
        axx.set(xlabel="time (h)", ylabel="data - model", title=f"{ttl}: RMS {report[key]['rms']:.4f}, "
                f"held-out {report[key]['held_out_rms']:.4f}")
        axx.legend(fontsize=7)
    lim = max(np.max(np.abs(b.get_ylim())), 4 * sig)
    b.set_ylim(-lim, lim)
    d.set_ylim(-lim, lim)
    for kind, pr in report["probes"].items():
        if kind == "points_at":
            continue
        u = np.asarray(pr["knots"])
        x = (u - u[0]) / max(u[-1] - u[0], 1e-300)
        e.plot(x, pr["multiplier"], "o-", ms=3, label=f"vs {kind} ({u[0]:.3g}-{u[-1]:.3g} {pr['unit']}; "
               f"chi^2 drop {pr['chi2_drop']:.0f})")
    e.axhline(1.0, color="0.5", lw=0.8)
    e.set(xlabel="probe variable (scaled to its range)", ylabel="multiplier on dTheta/dt",
          title="probes: smooth multiplier on dTheta/dt")
    e.text(0.02, 0.98, "\n".join(report["probes"]["points_at"]) or "no clear shape", transform=e.transAxes,
           va="top", fontsize=7)
    e.legend(fontsize=7)
    fig.tight_layout()
    return fig
