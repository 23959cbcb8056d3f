"""Master-curve production: packings of a sample description, engine runs, and the disk cache.

One engine run per packing realisation (isothermal at T_ref, to a stop density) gives the master
curve rho(Theta) that the Theta-surrogate of :mod:`fitting.model` maps onto any schedule
(docs/physics.md, master sintering curve). The cache never serves a curve made with other
settings: its key holds every input that changes a master curve (contact parameters, the full
:class:`jaxsinter.core.engine.StepOptions`, stop density, particle count, packing description, seed)
and a hash of every installed source file of ``jaxsinter`` and ``fitting`` (found through the
imported modules' ``__file__``, never through the working directory) plus the jax and jax-md
versions. A cache file also stores its key material and is ignored when that differs.
"""
from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.metadata
import json
import math
import os
import pathlib
import time
import warnings

import numpy as np

try:
    import fcntl
except ImportError:  # Windows
    fcntl = None

from jaxsinter.core.engine import StepOptions
from jaxsinter.core.integrators import INTEGRATORS
from jaxsinter.errors import InputError

DEFAULT_N_PARTICLES = 120  # fitter N when neither the config nor an old sample file gives one
# fitter packing seeds when a config names none: the standard errors add the seed-to-seed spread,
# which six seeds estimate with 5 degrees of freedom (three gave 2, and on one CPU a triple of
# seeds agreed by chance to a twentieth of the spread of twelve: tests/test_discover.py)
DEFAULT_SEEDS = (11, 12, 13, 14, 15, 16)


def dist_from_dict(d: dict):
    """SizeDistribution of a sample file's ``size_distribution`` (the one description schema,
    :func:`jaxsinter.core.size_distribution.distribution_from_description`)."""
    from jaxsinter.core.size_distribution import distribution_from_description

    return distribution_from_description(d, "size_distribution")


def resolve_n_particles(n, meta: dict) -> int:
    """The fitter's particle count: the configured one, else (deprecated) the sample file's.

    ``n_particles`` is a simulation setting, not a property of a measured sample; sample files
    that still carry it are read with a DeprecationWarning.
    """
    if n:
        return int(n)
    if meta.get("n_particles"):
        warnings.warn("n_particles in the sample description is deprecated (a simulation setting, not a property "
                      "of the measured sample): set [simulation].n_particles in the fitter's configuration",
                      DeprecationWarning, stacklevel=3)
        return int(meta["n_particles"])
    return DEFAULT_N_PARTICLES


def packing_for_sample(meta: dict, seed: int, n: int | None = None, progress: bool = False):
    """A packing realisation of a sample description (JSON sidecar) with the fitter's own seed
    and particle count ``n`` (see :func:`resolve_n_particles`); ``progress``: the packer's bar."""
    from jaxsinter.packing.generate import generate_packing, generate_porous_packing

    n = resolve_n_particles(n, meta)
    dist = dist_from_dict(meta["size_distribution"])
    f = meta.get("formers")
    if not f:
        return generate_packing(dist, n=n, relative_density=float(meta["initial_relative_density"]), seed=int(seed),
                                progress=progress)
    pk, _ = generate_porous_packing(dist, dist_from_dict(f["size_distribution"]), float(f["volume_fraction"]),
                                    n_powder=n, relative_density=float(f["green_density_with_formers"]),
                                    seed=int(seed), progress=progress)
    return pk


@dataclasses.dataclass(frozen=True)
class EngineSettings:
    """How the fitter simulates its master curves.

    Attributes:
      gamma_s, psi_deg, eta: fixed contact parameters (J/m^2, deg, 1).
      T_ref_K: reference temperature (K) of the runs and of the centred Arrhenius law.
      n_particles: particles per realisation (None: the deprecated sample-file value, else
        ``DEFAULT_N_PARTICLES``).
      options: the engine's full step options (every field is part of the cache key).
      stop_density: run each realisation (isothermal at T_ref) to this relative density.
      cache_dir: on-disk cache of master curves ('' = no cache).
      workers: processes that run realisations at once (0 = one per CPU core, at most one per
        seed; 1 = one after the other in this process). Not part of the cache key: every
        realisation runs alone, so the count changes the wall time only.
    """

    gamma_s: float = 1.72
    psi_deg: float = 146.0
    eta: float = 0.01
    T_ref_K: float = 1323.0
    n_particles: int | None = None
    options: StepOptions = StepOptions()
    stop_density: float = 0.92
    cache_dir: str = ""
    workers: int = 0

    @property
    def max_delta_fraction(self) -> float:
        return self.options.max_delta_fraction

    def to_json(self) -> dict:
        d = {f.name: getattr(self, f.name) for f in dataclasses.fields(self)}
        # strict JSON: an unbounded option (dt_max_s = inf) is written as null, "no limit"
        d["options"] = {k: None if isinstance(v, float) and not math.isfinite(v) else v
                        for k, v in self.options._asdict().items()}
        return d

    def key_material(self, meta: dict, seed: int) -> dict:
        """Everything a master curve depends on (JSON-serialisable)."""
        d = self.to_json()
        d.pop("cache_dir")
        d.pop("workers")
        d["n_particles"] = resolve_n_particles(self.n_particles, meta)
        f = meta.get("formers") or None
        d["meta"] = dict(size_distribution=meta.get("size_distribution"),
                         rho0=None if f else round(float(meta["initial_relative_density"]), 6),
                         formers=None if not f else dict(size_distribution=f["size_distribution"],
                                                         volume_fraction=round(float(f["volume_fraction"]), 6),
                                                         green=round(float(f["green_density_with_formers"]), 6)))
        d["seed"] = int(seed)
        d["sources"] = source_hash()
        return json.loads(json.dumps(d, sort_keys=True))  # canonical (inf -> Infinity round-trips)

    def key(self, meta: dict, seed: int) -> str:
        return hashlib.sha256(json.dumps(self.key_material(meta, seed), sort_keys=True).encode()).hexdigest()[:24]


def source_files() -> list[tuple[str, pathlib.Path]]:
    """(name, path) of every .py file of the imported ``jaxsinter`` and ``fitting`` packages,
    located through ``__file__`` of modules the fitter imports (never the working directory)."""
    import jaxsinter.core.engine

    # the package folder from a module that has a file: a folder named jaxsinter in the working
    # directory can make ``jaxsinter`` itself a namespace package without ``__file__``
    jaxsinter_root = pathlib.Path(jaxsinter.core.engine.__file__).resolve().parents[1]
    out = []
    for root in (jaxsinter_root, pathlib.Path(__file__).resolve().parent):
        out += [(f"{root.name}/{f.relative_to(root).as_posix()}", f) for f in sorted(root.rglob("*.py"))]
    return out


@functools.lru_cache(maxsize=1)
def source_hash() -> str:
    """sha256 over every file of :func:`source_files` and the jax / jax-md versions, so that a
    folder named ``jaxsinter`` in the working directory changes nothing and any change of the
    code does."""
    h = hashlib.sha256()
    for name, f in source_files():
        h.update(name.encode() + b"\0" + f.read_bytes() + b"\0")
    for dist in ("jax", "jax-md"):
        try:
            v = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            v = "<not installed>"
        h.update(f"{dist}=={v}\0".encode())
    return h.hexdigest()[:16]


def default_cache_dir() -> str:
    return os.environ.get("JAXSINTER_FITTING_CACHE", str(pathlib.Path.home() / ".cache" / "jaxsinter" / "fitting"))


def _cached(path: pathlib.Path, material: dict):
    """The cached master curve at ``path`` if it was made from exactly ``material``, else None."""
    from .model import MasterCurve

    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
    except json.JSONDecodeError:
        return None
    if d.get("key_material") != material:
        return None
    return MasterCurve.from_json(d)


def simulate_master_curves(meta: dict, seeds, settings: EngineSettings, log=print) -> list:
    """One engine run per seed, isothermal at T_ref up to ``settings.stop_density``.

    Each realisation runs alone, with its own neighbour geometry, so a master curve depends on its
    own seed and settings only, never on which other seeds were simulated with it (the cache key
    holds those). The runs not in the cache go to ``settings.workers`` processes
    (:mod:`fitting.master_worker`). Results are cached on disk under ``settings.cache_dir`` (see
    the module docstring); an entry that another process is computing (two fits at once, two test
    workers) is waited for, not computed twice. With a ``log`` a progress bar covers every
    realisation.
    """
    seeds = [int(s) for s in seeds]
    cache = pathlib.Path(settings.cache_dir) if settings.cache_dir else None
    if cache is None:
        return _simulate(meta, seeds, settings, log)
    cache.mkdir(parents=True, exist_ok=True)
    entry = {s: cache / f"master_{settings.key(meta, s)}" for s in seeds}
    material = {s: settings.key_material(meta, s) for s in seeds}
    out, mine, held, elsewhere = {}, [], [], []
    try:
        for s in seeds:
            mc = _cached(entry[s].with_suffix(".json"), material[s])
            if mc is None:
                lock = _try_lock(entry[s].with_suffix(".lock"))
                if lock is None:
                    elsewhere.append(s)
                    continue
                held.append(lock)
                # written by another process between the two looks?
                mc = _cached(entry[s].with_suffix(".json"), material[s])
            if mc is not None:
                out[s] = mc
            else:
                mine.append(s)
        for s, mc in zip(mine, _simulate(meta, mine, settings, log)):
            out[s] = mc
            # write then rename: a reader never sees half a file
            dest = entry[s].with_suffix(".json")
            tmp = dest.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps(dict(mc.to_json(), key_material=material[s])))
            os.replace(tmp, dest)
    finally:
        for lock in held:
            lock.close()
    if elsewhere:
        if log:
            log(f"waiting for another process simulating seeds {elsewhere} of {meta.get('sample')!r}")
        for s in elsewhere:
            _wait_for_lock(entry[s].with_suffix(".lock"))
        # served from the cache now, or (that process failed) simulated here
        out.update(zip(elsewhere, simulate_master_curves(meta, elsewhere, settings, log)))
    return [out[s] for s in seeds]


def _simulate(meta: dict, seeds: list, settings: EngineSettings, log) -> list:
    """The master curves of ``seeds``, simulated now (no cache)."""
    if not seeds:
        return []
    from .master_worker import run_realisations, worker_count

    t0 = time.time()
    n = resolve_n_particles(settings.n_particles, meta)
    workers = worker_count(settings.workers, len(seeds))
    if log:
        log(f"simulating {len(seeds)} realisation(s) of {meta.get('sample')!r} (N={n}, seeds {seeds}) "
            f"to density {settings.stop_density:g} at {settings.T_ref_K:g} K, "
            f"{workers} at a time ({'worker processes' if workers > 1 else 'in this process'})")
    curves = run_realisations(meta, seeds, settings, workers, progress=bool(log))
    if log:
        log(f"simulated {len(seeds)} realisation(s) of {meta.get('sample')!r} (N={n}): "
            f"steps {[mc.info['n_steps'] for mc in curves]}, final density "
            f"{[round(float(mc.relative_density[-1]), 4) for mc in curves]}, {time.time() - t0:.0f} s")
    return curves


def _try_lock(path: pathlib.Path):
    """An exclusive lock on a cache entry: the open lock file (closing it releases the lock), or None
    when another process holds it. Without ``fcntl`` (Windows) entries are not locked: two processes
    may then compute one entry twice, with the same result."""
    f = open(path, "a")
    if fcntl is not None:
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            return None
    return f


def _wait_for_lock(path: pathlib.Path) -> None:
    """Return once no other process holds the lock on this cache entry."""
    with open(path, "a") as f:
        if fcntl is not None:
            fcntl.flock(f, fcntl.LOCK_EX)  # released when the file closes


STEP_OPTION_KEYS = tuple(StepOptions._fields)


def step_options_from_config(table: dict, field: str = "[simulation].step_options") -> StepOptions:
    """StepOptions from a TOML table; unknown keys raise InputError naming them."""
    from jaxsinter.io.toml import check_keys

    table = dict(table or {})
    check_keys(table, STEP_OPTION_KEYS, field, "step option")
    base = StepOptions()
    typed = {k: type(getattr(base, k))(v) for k, v in table.items()}
    opts = base._replace(**typed)
    if opts.integrator not in INTEGRATORS:
        raise InputError(f"{field}.integrator", opts.integrator, f"must be one of {sorted(INTEGRATORS)}")
    return opts
