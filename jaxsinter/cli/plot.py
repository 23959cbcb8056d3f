"""Plots of run files (matplotlib, Agg backend)."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from ..io.hdf5 import read_run  # noqa: E402


def plot_densification(run_path, png_path=None) -> Path:
    """Relative density against time (s), with temperature (K) on a second axis; returns the PNG path."""
    run = read_run(run_path)
    o = run.observables
    png = Path(png_path) if png_path else Path(run_path).with_suffix(".png")
    fig, ax = plt.subplots(figsize=(6, 4), dpi=120)
    ax.plot(o["time_s"], o["relative_density"], color="C0")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("relative density", color="C0")
    ax2 = ax.twinx()
    ax2.plot(o["time_s"], o["temperature_K"], color="C3", lw=0.8)
    ax2.set_ylabel("temperature (K)", color="C3")
    ax.set_title(Path(run_path).name)
    fig.tight_layout()
    fig.savefig(png)
    plt.close(fig)
    return png
