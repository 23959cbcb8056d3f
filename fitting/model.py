"""Differentiable forward model of a densification curve.

Base model (PHYSICS.md section 2, exact for this engine): with one Arrhenius mechanism and a
constant gamma_s the configuration depends only on Theta(t) = int Delta_b(T(t')) dt'. One
engine run per packing realisation therefore gives the *master curve* rho_sim(Theta), and for
any (Delta_ref, Q_b)

    rho_model(t) = rho_sim(Theta(t; ln Delta_ref, Q_b)),
    Theta(t)     = int_0^t Delta_ref (T_ref/T) exp(-(Q_b/R)(1/T - 1/T_ref)) dt'

(the "Theta-surrogate"), with Theta computed by Gauss-Legendre quadrature on the measured
temperature column (linear between samples). Everything here is jnp and differentiable.

Observation model (extra physics, off by default; PHYSICS.md section 7):
  * temperature lag tau (s): the sample sees T_s = T - tau dT/dt;
  * thermal expansion alpha (1/K): an additive linear strain alpha (T - T0) (T0 the first
    temperature of the run), so the observed density is rho / (1 + alpha (T - T0))^3 and the
    observed strains are eps + alpha (T - T0).
New effects are added as new entries of ``PARAMETERS`` and a term in :func:`observe`.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib

import jax
import jax.numpy as jnp
import numpy as np

from jaxsinter.errors import InputError
from jaxsinter.params import R_GAS


@dataclasses.dataclass(frozen=True)
class Parameter:
    """A model parameter: physical unit, scale of its internal (fitted) coordinate, default."""

    unit: str
    scale: float
    default: float
    description: str


PARAMETERS = {
    "log_delta_ref": Parameter("ln(m^6 J^-1 s^-1)", 1.0, float("nan"),
                               "ln of the grain-boundary diffusion parameter Delta_b at T_ref"),
    "Q_b": Parameter("J/mol", 1e5, float("nan"), "activation energy of grain-boundary diffusion"),
    "alpha": Parameter("1/K", 1e-5, 0.0, "linear thermal expansion coefficient of the observation"),
    "tau": Parameter("s", 100.0, 0.0, "temperature lag: T_sample = T - tau dT/dt"),
}

_GL_X, _GL_W = np.polynomial.legendre.leggauss(6)
_GL_X = 0.5 * (_GL_X + 1.0)
_GL_W = 0.5 * _GL_W


# --------------------------------------------------------------------------------------------
# Theta
# --------------------------------------------------------------------------------------------
def sample_temperature(t, T, tau=0.0):
    """Nodes (n-1, 6) of the sample temperature inside each interval and the interval lengths."""
    t = jnp.asarray(t)
    T = jnp.asarray(T)
    dt = jnp.diff(t)
    slope = jnp.diff(T) / dt
    Tn = T[:-1, None] + slope[:, None] * (dt[:, None] * _GL_X[None, :]) - tau * slope[:, None]
    return Tn, dt


def theta_on_times(t, T, log_delta_ref, Q_b, T_ref, tau=0.0):
    """Theta(t_i) (m^6/J) at the measured times, Theta(t_0) = 0. T linear between samples."""
    Tn, dt = sample_temperature(t, T, tau)
    lnD = log_delta_ref + jnp.log(T_ref / Tn) - Q_b / R_GAS * (1.0 / Tn - 1.0 / T_ref)
    inc = dt * jnp.sum(_GL_W[None, :] * jnp.exp(lnD), axis=1)
    return jnp.concatenate([jnp.zeros(1, inc.dtype), jnp.cumsum(inc)])


# --------------------------------------------------------------------------------------------
# Master curves
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class MasterCurve:
    """rho(Theta) (and strains) of one packing realisation, on a log-uniform Theta grid.

    Attributes:
      log_theta: (G,) ln Theta (Theta in m^6/J), increasing.
      relative_density, strain_axial, strain_radial: (G,) values on the grid.
      rho0: density at Theta = 0.
      info: provenance (sample, seed, N, steps, wall time).
    """

    log_theta: np.ndarray
    relative_density: np.ndarray
    strain_axial: np.ndarray
    strain_radial: np.ndarray
    rho0: float
    info: dict

    @staticmethod
    def from_observables(obs: dict, info: dict | None = None, n_grid: int = 400) -> "MasterCurve":
        th = np.asarray(obs["theta"], float)
        rho = np.asarray(obs["relative_density"], float)
        ax = np.asarray(obs["strain_zz"], float)
        rad = 0.5 * (np.asarray(obs["strain_xx"], float) + np.asarray(obs["strain_yy"], float))
        pos = th > 0
        lt = np.log(th[pos])
        keep = np.concatenate([[True], np.diff(lt) > 0])
        lt = lt[keep]
        grid = np.linspace(lt[0], lt[-1], n_grid)
        f = lambda y: np.interp(grid, lt, y[pos][keep])
        return MasterCurve(grid, f(rho), f(ax), f(rad), float(rho[0]), dict(info or {}))

    @staticmethod
    def mean(curves) -> "MasterCurve":
        """Seed average on a common grid (the overlap of the curves' Theta ranges)."""
        curves = list(curves)
        lo = max(c.log_theta[0] for c in curves)
        hi = min(c.log_theta[-1] for c in curves)
        grid = np.linspace(lo, hi, curves[0].log_theta.size)
        avg = lambda name: np.mean([np.interp(grid, c.log_theta, getattr(c, name)) for c in curves], axis=0)
        return MasterCurve(grid, avg("relative_density"), avg("strain_axial"), avg("strain_radial"),
                           float(np.mean([c.rho0 for c in curves])),
                           dict(mean_of=[c.info for c in curves]))

    def arrays(self):
        return dict(log_theta=jnp.asarray(self.log_theta), relative_density=jnp.asarray(self.relative_density),
                    strain_axial=jnp.asarray(self.strain_axial), strain_radial=jnp.asarray(self.strain_radial),
                    rho0=jnp.asarray(self.rho0))

    def to_json(self) -> dict:
        return dict(log_theta=self.log_theta.tolist(), relative_density=self.relative_density.tolist(),
                    strain_axial=self.strain_axial.tolist(), strain_radial=self.strain_radial.tolist(),
                    rho0=self.rho0, info=self.info)

    @staticmethod
    def from_json(d: dict) -> "MasterCurve":
        return MasterCurve(np.asarray(d["log_theta"]), np.asarray(d["relative_density"]),
                           np.asarray(d["strain_axial"]), np.asarray(d["strain_radial"]), float(d["rho0"]),
                           d.get("info", {}))


def _extrapolated(lt, grid, y, y0, tail=20):
    """y(ln Theta): linear inside the grid; below it y0 + (y[0]-y0) (Theta/Theta_0)^(1/3) (Coble
    shrinkage ~ t^(1/3)); above it linear in ln Theta with the slope of the last ``tail`` points."""
    inside = jnp.interp(lt, grid, y)
    low = y0 + (y[0] - y0) * jnp.exp((jnp.minimum(lt, grid[0]) - grid[0]) / 3.0)
    slope = (y[-1] - y[-tail]) / (grid[-1] - grid[-tail])
    high = y[-1] + slope * (jnp.maximum(lt, grid[-1]) - grid[-1])
    return jnp.where(lt < grid[0], low, jnp.where(lt > grid[-1], high, inside))


def master_at_theta(master: dict, theta, name="relative_density"):
    """Interpolate a master-curve quantity at Theta (>= 0); Theta = 0 gives the initial value."""
    pos = theta > 0
    lt = jnp.log(jnp.where(pos, theta, 1.0))
    y0 = master["rho0"] if name == "relative_density" else jnp.zeros((), master["log_theta"].dtype)
    v = _extrapolated(lt, master["log_theta"], master[name], y0)
    return jnp.where(pos, v, y0)


# --------------------------------------------------------------------------------------------
# Observation model
# --------------------------------------------------------------------------------------------
def full_params(values: dict) -> dict:
    """Fill missing optional parameters (alpha, tau) with their defaults (off)."""
    out = {k: values[k] for k in values}
    for k, p in PARAMETERS.items():
        if k not in out:
            if not np.isfinite(p.default):
                raise InputError("parameters", sorted(values), f"missing required parameter {k!r}")
            out[k] = p.default
    return out


def observe(master: dict, t, T, params: dict, T_ref, with_strains: bool = False) -> dict:
    """Observed quantities at the measured times for physical parameter values ``params``.

    Returns dict with ``relative_density`` (and ``strain_axial``, ``strain_radial`` if asked) and
    ``theta``.
    """
    p = full_params(params)
    theta = theta_on_times(t, T, p["log_delta_ref"], p["Q_b"], T_ref, p["tau"])
    T = jnp.asarray(T)
    thermal = p["alpha"] * (T - T[0])
    rho = master_at_theta(master, theta) / (1.0 + thermal) ** 3
    out = dict(relative_density=rho, theta=theta)
    if with_strains:
        out["strain_axial"] = master_at_theta(master, theta, "strain_axial") + thermal
        out["strain_radial"] = master_at_theta(master, theta, "strain_radial") + thermal
    return out


# --------------------------------------------------------------------------------------------
# Packings and engine runs for the master curves
# --------------------------------------------------------------------------------------------
def dist_from_dict(d: dict):
    """SizeDistribution from a JSON description (kinds: lognormal, uniform, histogram, tabulated_cdf)."""
    from jaxsinter.size_distribution import SizeDistribution

    d = dict(d)
    kind = d.pop("kind", None)
    q = d.get("quantity", "diameter")
    try:
        if kind == "lognormal":
            return SizeDistribution.lognormal(d["median_um"], d["sigma"], quantity=q, truncate_um=d.get("truncate_um"))
        if kind == "uniform":
            return SizeDistribution.uniform(d["low_um"], d["high_um"], quantity=q)
        if kind == "histogram":
            return SizeDistribution.histogram(d["edges_um"], d["weights"], basis=d.get("basis", "number"),
                                              quantity=q, truncate_um=d.get("truncate_um"))
        if kind == "tabulated_cdf":
            return SizeDistribution.tabulated_cdf(d["sizes_um"], d["cdf"], basis=d.get("basis", "volume"),
                                                  quantity=q, truncate_um=d.get("truncate_um"))
    except KeyError as e:
        raise InputError(f"size_distribution.{e.args[0]}", None, f"missing key for kind {kind!r}") from None
    raise InputError("size_distribution.kind", kind, "use lognormal, uniform, histogram or tabulated_cdf")


def packing_for_sample(meta: dict, seed: int, n: int | None = None):
    """A packing realisation of a sample description (JSON sidecar) with the fitter's own seed."""
    from jaxsinter.packing import generate_packing, generate_porous_packing

    n = int(n or meta["n_particles"])
    dist = dist_from_dict(meta["size_distribution"])
    f = meta.get("formers")
    if not f:
        return generate_packing(dist, n=n, relative_density=float(meta["initial_relative_density"]), seed=int(seed))
    pk, _ = generate_porous_packing(dist, dist_from_dict(f["size_distribution"]), float(f["volume_fraction"]),
                                    n_powder=n, relative_density=float(f["green_density_with_formers"]),
                                    seed=int(seed))
    return pk


@dataclasses.dataclass(frozen=True)
class EngineSettings:
    """How the fitter simulates its master curves.

    Attributes:
      gamma_s, psi_deg, eta: fixed contact parameters (J/m^2, deg, 1).
      T_ref_K: reference temperature (K).
      n_particles: particles per realisation (None: the sample's N).
      max_delta_fraction: engine step control (StepOptions).
      stop_density: run each realisation (isothermal at T_ref) to this density.
      cache_dir: on-disk cache of master curves ('' = no cache).
    """

    gamma_s: float = 1.72
    psi_deg: float = 146.0
    eta: float = 0.01
    T_ref_K: float = 1323.0
    n_particles: int | None = None
    max_delta_fraction: float = 0.05
    stop_density: float = 0.92
    cache_dir: str = ""

    def key(self, meta: dict, seed: int) -> str:
        d = dataclasses.asdict(self)
        d.pop("cache_dir")
        d["n_particles"] = int(self.n_particles or meta["n_particles"])  # None and the sample's N agree
        f = meta.get("formers") or None
        d["meta"] = dict(size_distribution=meta.get("size_distribution"),
                         n=int(self.n_particles or meta["n_particles"]),
                         rho0=None if f else round(float(meta["initial_relative_density"]), 6),
                         formers=None if not f else dict(size_distribution=f["size_distribution"],
                                                         volume_fraction=round(float(f["volume_fraction"]), 6),
                                                         green=round(float(f["green_density_with_formers"]), 6)))
        d["seed"] = int(seed)
        d["engine_sources"] = engine_source_hash()
        return hashlib.sha256(json.dumps(d, sort_keys=True).encode()).hexdigest()[:20]


ENGINE_SOURCES = ("engine", "rate_problem", "contact", "simulate", "packing", "size_distribution", "params")


def engine_source_hash() -> str:
    """sha256 of the engine's source files (jaxsinter/{engine,rate_problem,...}.py), part of
    every cache key so that an engine change never serves a stale master curve."""
    import jaxsinter

    root = pathlib.Path(list(jaxsinter.__path__)[0]).resolve()
    h = hashlib.sha256()
    for name in ENGINE_SOURCES:
        f = root / f"{name}.py"
        h.update(name.encode() + b"\0" + (f.read_bytes() if f.is_file() else b"<missing>") + b"\0")
    return h.hexdigest()[:16]


def default_cache_dir() -> str:
    return os.environ.get("JAXSINTER_FITTING_CACHE", str(pathlib.Path.home() / ".cache" / "jaxsinter" / "fitting"))


def simulate_master_curves(meta: dict, seeds, settings: EngineSettings, log=print) -> list[MasterCurve]:
    """One engine run per seed (batched), isothermal at T_ref up to ``settings.stop_density``.

    The parameters used for the run only rescale Theta -> t; the recorded ``theta`` is exact.
    Results are cached on disk under ``settings.cache_dir`` (keyed by sample, seed and settings).
    """
    import time

    from jaxsinter.engine import StepOptions
    from jaxsinter.params import make_params
    from jaxsinter.schedule import isothermal
    from jaxsinter.simulate import StopCondition, simulate_batch

    seeds = [int(s) for s in seeds]
    out = {}
    cache = pathlib.Path(settings.cache_dir) if settings.cache_dir else None
    todo = []
    for s in seeds:
        f = cache / f"master_{settings.key(meta, s)}.json" if cache else None
        if f is not None and f.is_file():
            out[s] = MasterCurve.from_json(json.loads(f.read_text()))
        else:
            todo.append(s)
    if todo:
        t0 = time.time()
        packs = [packing_for_sample(meta, s, settings.n_particles) for s in todo]
        t1 = time.time()
        T = settings.T_ref_K
        params = make_params(gamma_s=settings.gamma_s, log_delta_ref=np.log(1e-27), Q_b=1e5,
                             psi_rad=np.deg2rad(settings.psi_deg), eta=settings.eta, T_ref_K=T)
        res = simulate_batch(packs, [params] * len(packs), [isothermal(T, 1e12)] * len(packs),
                             stop=StopCondition(density=settings.stop_density),
                             options=StepOptions(max_delta_fraction=settings.max_delta_fraction))
        wall = time.time() - t0
        for s, pk, r in zip(todo, packs, res):
            mc = MasterCurve.from_observables(r.observables, dict(
                sample=meta.get("sample"), seed=s, n_particles=pk.n, rho0=pk.relative_density, n_steps=r.n_steps,
                wall_s_batch=wall, packing_s=t1 - t0))
            out[s] = mc
            if cache is not None:
                cache.mkdir(parents=True, exist_ok=True)
                # write then rename: parallel processes (pytest -n) may compute the same entry
                dest = cache / f"master_{settings.key(meta, s)}.json"
                tmp = dest.with_suffix(f".{os.getpid()}.tmp")
                tmp.write_text(json.dumps(mc.to_json()))
                os.replace(tmp, dest)
        if log:
            log(f"simulated {len(todo)} realisation(s) of {meta.get('sample')!r} (N={packs[0].n}): "
                f"steps {[r.n_steps for r in res]}, {wall:.0f} s")
    return [out[s] for s in seeds]
