"""Benchmark: segmentation wall time and peak memory of ``jaxsinter.tomo.segment`` (``python -m
jaxsinter.bench tomo``; sizes 256^3 and 512^3, ``--quick``: 128^3 and 256^3).

Test stacks: spheres of mean radius 8 voxels (10 % spread) on a jittered simple-cubic lattice of
spacing 1.9 R (overlaps up to ~10 % of R, relative density ~0.55), blur 1 voxel, noise 0.05 --
the detection conditions of the tests at benchmark size. Each size runs in a fresh subprocess so
the peak resident memory (``ru_maxrss``) is that of one segmentation (plus the stack itself);
``tracemalloc_peak_mb`` is the peak of numpy/Python allocations during ``segment`` alone;
``segment_cpu_s`` (process CPU time, all threads) is the number to compare on a shared machine.
"""
from __future__ import annotations

import json
import subprocess
import sys
import time

R_MEAN = 8.0


def make_stack(n: int, seed: int = 0):
    import numpy as np

    from ..tomo.render import render_spheres

    rng = np.random.default_rng(seed)
    step = 1.9 * R_MEAN
    g = np.arange(R_MEAN, n - R_MEAN, step)
    c = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    c += rng.uniform(-0.1, 0.1, c.shape) * R_MEAN
    r = R_MEAN * (1 + 0.1 * rng.uniform(-1, 1, c.shape[0])) * 0.97
    return render_spheres(c, r, 1.0, (n, n, n), blur_vox=1.0, noise=0.05, seed=seed), int(c.shape[0])


def _one(n: int) -> dict:
    import resource
    import tracemalloc

    from ..tomo.segment import segment

    t0 = time.perf_counter()
    stack, n_spheres = make_stack(n)
    t_render = time.perf_counter() - t0
    tracemalloc.start()
    t0, c0 = time.perf_counter(), time.process_time()
    seg = segment(stack, 1.0, radius_um=R_MEAN)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    return {"size": n, "voxels": n**3, "spheres": n_spheres, "found": seg.meta["n_particles"],
            "render_s": t_render, "segment_wall_s": wall, "segment_cpu_s": cpu, "tracemalloc_peak_mb": peak / 2**20,
            "max_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}


def run(sizes=(256, 512)) -> dict:
    rows = []
    for n in sizes:
        out = subprocess.run([sys.executable, "-m", "jaxsinter.bench.tomo", str(n)], capture_output=True, text=True)
        if out.returncode != 0:
            rows.append({"size": n, "error": out.stderr.strip().splitlines()[-1:]})
        else:
            rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
    return {"segmentation": rows, "target": "512^3 in under 60 s on 2 cores"}


if __name__ == "__main__":
    print(json.dumps(_one(int(sys.argv[1]))))
