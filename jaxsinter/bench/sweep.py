"""Benchmark: B variants in one vmapped ``simulate_batch`` call against the same B run one after another.

Each measurement runs in its own subprocess (so that the peak resident memory, VmHWM
from /proc/self/status, belongs to that mode alone). Every variant runs exactly
``steps`` steps (``StopCondition(max_steps=steps)`` with ``chunk_steps=steps``), after a
warm-up call that compiles; the variants differ in heating rate so their schedules differ.
Throughput = B * steps / wall time of the timed call(s), including each call's host set-up
(neighbour-list allocation, padding: a sequential sweep pays it once per variant); the marginal
throughput (``marginal_steps_per_s``, ``marginal_ratio``) is that of the steps alone, from the
same call(s) repeated for three times the steps.

``run(batch_sizes=(8, 32), n_particles=...)`` returns a dict with, per B: batched and
sequential seconds, steps/s, the ratio batched/sequential, and VmHWM (MiB) of each mode.
The MLCC film of ``n_particles`` (default ~2 000, the issue's layer; ``--quick`` ~230) is
approximated through the in-plane cell size, generated once in the parent process and passed
to the subprocesses as an HDF5 packing file.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time


def _vmhwm_mib() -> float:
    """Peak resident memory of this process (MiB), as in the engine benchmark."""
    from .engine import peak_rss_mb

    return peak_rss_mb()


def _lateral_for(n_particles: int) -> float:
    # the default MLCC film (mlcc.make_film, 3 Ni diameters) holds ~230 particles at 5 µm lateral size
    return 5.0 * (max(n_particles, 150) / 230.0) ** 0.5


def _one(mode: str, B: int, packing_path: str, steps: int) -> dict:
    import jax

    jax.config.update("jax_enable_x64", True)
    import numpy as np

    from ..mlcc import model as mlcc
    from ..core.engine import StepOptions
    from ..run.simulate import StopCondition, simulate_batch

    from ..io.packing_file import load_packing

    p = load_packing(packing_path)
    pr = mlcc.mlcc_params()
    rates = np.linspace(5.0, 50.0, B)
    scheds = [mlcc.mlcc_schedule(r, 1150.0, 1000.0) for r in rates]
    # a fixed number of CG iterations: batched and sequential runs do exactly the same work
    opts = StepOptions(chunk_steps=steps, cg_fixed_iterations=60, neck_bending=True)
    stop = StopCondition(max_steps=steps)
    cells = [mlcc.film_cell("bt", s) for s in scheds]

    def batched(stop):
        return simulate_batch([p] * B, [pr] * B, scheds, cells, stop, opts)

    def sequential(stop):
        return [simulate_batch([p], [pr], [s], c, stop, opts)[0] for s, c in zip(scheds, cells)]

    fn = batched if mode == "batched" else sequential
    # warm-up (compilation): one variant of the same batch shape
    if mode == "batched":
        simulate_batch([p] * B, [pr] * B, scheds, cells, StopCondition(max_steps=steps), opts)
    else:
        simulate_batch([p], [pr], [scheds[0]], cells[0], StopCondition(max_steps=steps), opts)
    t0 = time.perf_counter()
    res = fn(stop)
    wall = time.perf_counter() - t0
    n_steps = int(sum(r.n_steps for r in res))
    # the same call for three times the steps: the difference is the cost of the steps alone,
    # without each call's host set-up (neighbour lists, padding), which a sequential sweep pays B times
    t0 = time.perf_counter()
    res3 = fn(StopCondition(max_steps=3 * steps))
    wall3 = time.perf_counter() - t0
    n3 = int(sum(r.n_steps for r in res3))
    return dict(mode=mode, B=B, n_particles=p.n, wall_s=wall, steps=n_steps, steps_per_s=n_steps / wall,
                wall_3x_s=wall3, marginal_steps_per_s=(n3 - n_steps) / (wall3 - wall), vmhwm_mib=_vmhwm_mib())


def run(batch_sizes=(8, 32), n_particles: int = 2000, steps: int = 10, timeout_s: float = 3000.0,
        packing_path: str | None = None) -> dict:
    """Throughput and peak memory of batched vs sequential runs (each mode in a subprocess).

    Default: a ~2 000-particle film (3 Ni diameters), 60 CG iterations per step, 10 steps.
    ``packing_path``: use this saved film (HDF5, e.g. from an earlier ``--save-packing``)
    instead of generating one (generating the ~2 000-particle film takes minutes).
    """
    import tempfile

    from ..mlcc import model as mlcc
    from ..io.packing_file import load_packing, save_packing

    t0 = time.perf_counter()
    tmp = tempfile.TemporaryDirectory()
    if packing_path is not None:
        p = load_packing(packing_path)
        path = str(packing_path)
    else:
        p = mlcc.make_film(seed=0, lateral_size_um=_lateral_for(n_particles))
        path = os.path.join(tmp.name, "film.h5")
        save_packing(path, p)
    out = {"n_particles_requested": n_particles, "n_particles": p.n, "packing_s": time.perf_counter() - t0,
           "steps_per_variant": steps, "results": {}}
    for B in batch_sizes:
        row = {}
        for mode in ("batched", "sequential"):
            code = (f"import json; from jaxsinter.bench.sweep import _one; "
                    f"print('JSON'+json.dumps(_one({mode!r}, {int(B)}, {path!r}, {int(steps)})))")
            env = dict(os.environ)
            cp = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout_s,
                                env=env)
            line = [ln for ln in cp.stdout.splitlines() if ln.startswith("JSON")]
            if cp.returncode != 0 or not line:
                raise RuntimeError(f"bench subprocess failed ({mode}, B={B}): {cp.stderr[-2000:]}")
            row[mode] = json.loads(line[-1][4:])
        row["throughput_ratio"] = row["batched"]["steps_per_s"] / row["sequential"]["steps_per_s"]
        row["marginal_ratio"] = row["batched"]["marginal_steps_per_s"] / row["sequential"]["marginal_steps_per_s"]
        out["results"][int(B)] = row
    return out


def main(argv=None) -> int:
    import argparse

    ap = argparse.ArgumentParser(prog="python -m jaxsinter.bench sweep")
    ap.add_argument("--batch-sizes", default="8,32")
    ap.add_argument("--n-particles", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--packing", default=None, help="saved film (HDF5) to use instead of generating one")
    ap.add_argument("--save-packing", default=None, help="generate the film, save it here and exit")
    a = ap.parse_args(argv)
    if a.save_packing:
        from ..mlcc import model as mlcc
        from ..io.packing_file import save_packing

        p = mlcc.make_film(seed=0, lateral_size_um=_lateral_for(a.n_particles))
        save_packing(a.save_packing, p)
        print(f"{p.n} particles -> {a.save_packing}")
        return 0
    res = run(tuple(int(x) for x in a.batch_sizes.split(",")), a.n_particles, a.steps, packing_path=a.packing)
    print(json.dumps(res, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
