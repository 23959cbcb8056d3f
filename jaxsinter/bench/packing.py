"""Timing of packing builds (``python -m jaxsinter.bench packing``).

Powder: lognormal by number, median diameter 20 µm, sigma 0.25, truncated to 8-50 µm.
Wall times include jit compilation (once per (N, pair-list capacity class) and precision,
see jaxsinter.packing.compaction). ``cpu_s`` is the process CPU time (all threads) over the same
span: on a shared machine wall time measures the load, CPU time the work.
"""
from __future__ import annotations

import time

from ..packing.generate import generate_packing, packing_stats
from ..core.size_distribution import SizeDistribution


def run(sizes=(4000, 32000), density=0.62) -> dict:
    """Build one packing per N in ``sizes`` at ``density``; return timings and statistics.

    Returns {"case": "packing", "density": density, "results": [{"n", "wall_s", "cpu_s",
    "relative_density", "max_overlap_fraction", "mean_overlap_fraction", "coordination"}, ...]}.
    """
    dist = SizeDistribution.lognormal(20.0, 0.25, quantity="diameter", truncate_um=(8.0, 50.0))
    results = []
    for n in sizes:
        t0, c0 = time.perf_counter(), time.process_time()
        p = generate_packing(dist, n=int(n), relative_density=float(density), seed=0)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        st = packing_stats(p)
        results.append({"n": p.n, "wall_s": wall, "cpu_s": cpu, "relative_density": p.relative_density,
                        "max_overlap_fraction": st.max_overlap_fraction,
                        "mean_overlap_fraction": st.mean_overlap_fraction, "coordination": st.coordination})
    return {"case": "packing", "density": float(density), "results": results}
