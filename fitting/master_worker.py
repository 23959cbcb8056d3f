"""Master-curve runs in worker processes: one packing realisation per process, one process per CPU core.

A realisation's engine run is single-threaded for most of its work, and a vmapped batch of
realisations costs as much as running them one after the other (its CG iterates until the slowest
member converges), so separate processes are what uses several cores. The workers are started as
``python -m fitting.master_worker IN OUT`` rather than through :mod:`multiprocessing`: a spawned
``multiprocessing`` child re-imports the caller's main script, which breaks a user's script that
calls the fitter at top level without an ``if __name__ == "__main__"`` guard.

Protocol: IN is a pickle of ``(meta, seed, settings)``; the worker prints ``PROGRESS <fraction>``
lines while it runs and writes to OUT a pickle of ``("ok", MasterCurve)`` or ``("error",
exception)``. The parent re-raises a worker's exception as it was raised there (SolverError,
StallError, InputError keep their type and message).
"""
from __future__ import annotations

import os
import pickle
import selectors
import subprocess
import sys
import tempfile
import time


def run_realisation(meta: dict, seed: int, settings, report=None, packing_progress: bool = False):
    """One realisation alone (its own neighbour geometry): the fitter's packing of ``meta`` with
    ``seed`` and the isothermal run at ``settings.T_ref_K`` to ``settings.stop_density``, as a
    MasterCurve. ``report(fraction)``: called after the packing and after each chunk (0..1);
    ``packing_progress``: the packer's own bar (in the calling process only)."""
    import numpy as np

    from jaxsinter.core.params import make_params
    from jaxsinter.core.schedule import isothermal
    from jaxsinter.run.control import StopCondition
    from jaxsinter.run.simulate import simulate_batch

    from .model import MasterCurve
    from .production import packing_for_sample, resolve_n_particles

    t0 = time.time()
    pk = packing_for_sample(meta, seed, resolve_n_particles(settings.n_particles, meta), progress=packing_progress)
    t1 = time.time()
    on_chunk = None
    if report is not None:
        span = max(settings.stop_density - pk.relative_density, 1e-12)
        report(0.0)
        on_chunk = lambda b, rows, st, ever: report(  # noqa: E731
            min(1.0, max(0.0, (float(rows["relative_density"][-1]) - pk.relative_density) / span)))
    T = settings.T_ref_K
    params = make_params(gamma_s=settings.gamma_s, log_delta_ref=np.log(1e-27), Q_b=1e5,
                         psi_rad=np.deg2rad(settings.psi_deg), eta=settings.eta, T_ref_K=T)
    # the parameters only rescale Theta -> t; the recorded theta is exact
    r = simulate_batch([pk], [params], [isothermal(T, 1e12)], stop=StopCondition(density=settings.stop_density),
                       options=settings.options, on_chunk=on_chunk)[0]
    return MasterCurve.from_observables(r.observables, dict(
        sample=meta.get("sample"), seed=int(seed), n_particles=pk.n, rho0=pk.relative_density, n_steps=r.n_steps,
        wall_s=time.time() - t0, packing_s=t1 - t0, stop_density=settings.stop_density))


def worker_count(requested: int, n_runs: int) -> int:
    """Processes for ``n_runs`` realisations: ``requested`` (``[simulation] workers``), where 0
    means one per CPU core available to this process; never more than one per run."""
    if requested <= 0:
        try:
            requested = len(os.sched_getaffinity(0))
        except AttributeError:  # not on Linux
            requested = os.cpu_count() or 1
    return max(1, min(n_runs, requested))


def run_realisations(meta: dict, seeds, settings, workers: int, progress: bool = False) -> list:
    """MasterCurves of ``seeds`` (in that order), each run alone, on ``workers`` processes
    (1, and always on Windows: in this process, one after the other). ``progress``: one bar over
    all realisations."""
    seeds = [int(s) for s in seeds]
    bar = _Bar(seeds) if progress else None
    try:
        if workers <= 1 or len(seeds) == 1 or os.name == "nt":  # (selectors cannot wait on pipes on Windows)
            curves = []
            for s in seeds:
                if bar is not None:
                    bar.started(s)
                curves.append(run_realisation(meta, s, settings, (lambda f, s=s: bar.update(s, f)) if bar else None,
                                              packing_progress=bar is not None))
            return curves
        return _in_processes(meta, seeds, settings, workers, bar)
    finally:
        if bar is not None:
            bar.close()


class _Bar:
    """tqdm bar in percent of all realisations (each from its green density to the stop density),
    with how many are being packed, sintered and done."""

    def __init__(self, seeds):
        from tqdm import tqdm

        self.done = dict.fromkeys(seeds, 0.0)
        self.phase = dict.fromkeys(seeds, "waiting")
        self.bar = tqdm(total=100, unit="%", desc=f"master curves ({len(seeds)} realisations)")

    def started(self, seed):
        self.phase[seed] = "packing"
        self._show()

    def update(self, seed, fraction):
        self.done[seed] = max(self.done[seed], float(fraction))
        self.phase[seed] = "done" if self.done[seed] >= 1.0 else "sintering"
        now = int(100 * sum(self.done.values()) / len(self.done))
        self.bar.update(max(0, now - self.bar.n))
        self._show()

    def _show(self):
        counts = {p: sum(v == p for v in self.phase.values()) for p in ("packing", "sintering", "done")}
        self.bar.set_postfix(counts)

    def close(self):
        self.bar.close()


def _in_processes(meta, seeds, settings, workers, bar):
    with tempfile.TemporaryDirectory(prefix="jaxsinter-masters-") as tmp:
        # the worker imports what this process imports (a checkout on sys.path, not only an install)
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in sys.path if p), **_compilation_cache_env())
        pending, running, out = list(seeds), {}, {}
        try:
            while pending or running:
                while pending and len(running) < workers:
                    s = pending.pop(0)
                    src, dst = os.path.join(tmp, f"{s}.in"), os.path.join(tmp, f"{s}.out")
                    with open(src, "wb") as f:
                        pickle.dump((meta, s, settings), f)
                    running[s] = (subprocess.Popen([sys.executable, "-m", "fitting.master_worker", src, dst],
                                                   stdout=subprocess.PIPE, text=True, env=env), dst)
                    if bar is not None:
                        bar.started(s)
                _collect(running, out, bar)
        finally:
            for proc, _ in running.values():  # a worker failed (its error is being raised): stop the others
                proc.kill()
                proc.wait()
        return [out[s] for s in seeds]


def _collect(running, out, bar):
    """Wait for the next worker to finish, forwarding progress lines; keep its curve or raise its error."""
    sel = selectors.DefaultSelector()
    for s, (proc, _) in running.items():
        sel.register(proc.stdout, selectors.EVENT_READ, s)
    try:
        while True:
            for key, _ in sel.select():
                s = key.data
                proc, dst = running[s]
                line = proc.stdout.readline()
                if line.startswith("PROGRESS ") and bar is not None:
                    bar.update(s, float(line.split()[1]))
                if line:
                    continue
                proc.wait()  # end of its output: the worker has exited
                del running[s]
                status, value = _read_result(dst, proc.returncode, s)
                if status == "error":
                    raise value
                out[s] = value
                if bar is not None:
                    bar.update(s, 1.0)
                return
    finally:
        sel.close()


def _read_result(path, returncode, seed):
    try:
        with open(path, "rb") as f:
            return pickle.load(f)
    except (OSError, EOFError, pickle.UnpicklingError):
        raise RuntimeError(f"the master-curve worker for seed {seed} exited with status {returncode} "
                           "without a result (killed, or out of memory?)") from None


def _compilation_cache_env() -> dict:
    """The workers cache compiled programs where their parent does (``jaxsinter.run.
    compilation_cache``), and not at all when it does not."""
    import jax

    from jaxsinter.run.compilation_cache import ENV

    folder = jax.config.values.get("jax_compilation_cache_dir")
    return {ENV: str(folder) if folder else "off"}


def _main(src: str, dst: str) -> int:
    import jax

    from jaxsinter.run.compilation_cache import enable_compilation_cache

    jax.config.update("jax_enable_x64", True)  # as every entry point does: the physics runs in float64
    enable_compilation_cache()  # the parent's folder, or off (_compilation_cache_env)
    with open(src, "rb") as f:
        meta, seed, settings = pickle.load(f)
    report = lambda fr: print(f"PROGRESS {fr:.4f}", flush=True)  # noqa: E731
    try:
        result = ("ok", run_realisation(meta, seed, settings, report))
    except Exception as e:  # handed to the parent, which raises it
        result = ("error", e)
    with open(dst + ".tmp", "wb") as f:
        pickle.dump(result, f)
    os.replace(dst + ".tmp", dst)
    return 0 if result[0] == "ok" else 1


if __name__ == "__main__":
    raise SystemExit(_main(*sys.argv[1:3]))
