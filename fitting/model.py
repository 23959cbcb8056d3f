"""Differentiable forward model of a densification curve.

Base model (docs/physics.md §2.4, exact for this engine): with one Arrhenius mechanism and a
constant gamma_s the configuration depends only on Theta(t) = int Delta_b(T(t')) dt'. One
engine run per packing realisation therefore gives the *master curve* rho_sim(Theta), and for
any (Delta_ref, Q_b)

    rho_model(t) = rho_sim(Theta(t; ln Delta_ref, Q_b)),
    Theta(t)     = int_0^t Delta_ref (T_ref/T) exp(-(Q_b/R)(1/T - 1/T_ref)) dt'

(the "Theta-surrogate"), with Theta integrated on the measured temperature column (linear
between samples) by a ``lax.scan`` over the measured intervals (classical Runge-Kutta, N_SUB
substeps each). Everything here is jnp and differentiable.

Effects the base model leaves out (docs/physics.md; thermal expansion, temperature lag, second
mechanism, grain growth, trapped gas, anisotropy) are objects of the registry
:data:`fitting.effects.EFFECTS`; an effect is active when at least one of its parameters is
given, and :func:`observe` applies the hooks of the active effects (sample temperature, factor on
dTheta/dt with the effect's own state in the scan, observation transform) without naming any.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from jaxsinter.errors import InputError
from jaxsinter.core.params import log_delta_b_centred

from . import effects as fx
from .effects import Parameter  # noqa: F401  (the parameter type of every model parameter)


BASE_PARAMETERS = {
    "log_delta_ref": Parameter("ln(m^6 J^-1 s^-1)", 1.0, float("nan"),
                               "ln of the grain-boundary diffusion parameter Delta_b at T_ref", max_rel_se=0.5),
    "Q_b": Parameter("J/mol", 1e5, float("nan"), "activation energy of grain-boundary diffusion", (0.0, 2e6), 0.25,
                     physical=(0.0, float("inf")), unphysical_reason="an activation energy must be positive"),
}
# every parameter by name: the base and those of every registered effect
PARAMETERS = {**BASE_PARAMETERS, **{k: v for e in fx.EFFECTS.values() for k, v in e.parameters.items()}}
N_SUB = 1  # Runge-Kutta-4 substeps per measured interval


# --------------------------------------------------------------------------------------------
# Theta
# --------------------------------------------------------------------------------------------
def sample_temperature(p: dict, T_lin, dTdt, effects):
    """Sample temperature (K): the thermocouple's T_lin through the active effects' transforms."""
    for e in effects:
        if e.temperature is not None:
            T_lin = e.temperature(p, T_lin, dTdt)
    return T_lin


def effective_theta(master, t, T, p: dict, T_ref, effects, n_sub: int = N_SUB, starts=None):
    """Theta(t_i) (m^6/J) at the measured times, Theta(t_0) = 0, with the active effects.

    dTheta/dt = Delta_b(T_s) x prod(rate factors); effects with a state integrate it alongside
    (one ``lax.scan`` over the measured intervals, ``n_sub`` Runge-Kutta-4 substeps each; T is
    linear between samples). ``master`` (arrays) is needed only by density-dependent factors.
    ``starts`` (bool per point): several runs concatenated, True at each run's first point
    (Theta and the states restart from 0 there; one scan serves all runs).
    """
    t = jnp.asarray(t)
    T = jnp.asarray(T)
    new = jnp.zeros(t.size - 1, bool) if starts is None else jnp.asarray(starts)[1:]
    dt = jnp.where(new, 1.0, jnp.diff(t))
    slope = jnp.where(new, 0.0, jnp.diff(T) / dt)
    dt = jnp.where(new, 0.0, dt)
    rated = [e for e in effects if e.rate_factor is not None]
    stateful = [e for e in effects if e.state_rate is not None]
    slot = {e.name: 1 + i for i, e in enumerate(stateful)}
    needs_rho = any(e.uses_density for e in rated)

    def rhs(T_lin, dTdt, y):
        Ts = sample_temperature(p, T_lin, dTdt, effects)
        rate = jnp.exp(log_delta_b_centred(Ts, p["log_delta_ref"], p["Q_b"], T_ref))
        rho = master_at_theta(master, y[0]) if needs_rho else None
        for e in rated:
            rate = rate * e.rate_factor(p, Ts, y[slot[e.name]] if e.name in slot else None, rho, T_ref)
        return jnp.stack([rate] + [e.state_rate(p, Ts, T_ref) for e in stateful])

    def interval(y, inp):
        T0, s, h, restart = inp
        hs = h / n_sub
        for j in range(n_sub):
            a = T0 + s * hs * j
            k1 = rhs(a, s, y)
            k2 = rhs(a + 0.5 * s * hs, s, y + 0.5 * hs * k1)
            k3 = rhs(a + 0.5 * s * hs, s, y + 0.5 * hs * k2)
            k4 = rhs(a + s * hs, s, y + hs * k3)
            y = y + hs / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        y = jnp.where(restart, 0.0, y)
        return y, y[0]

    dtype = jnp.result_type(dt, p["log_delta_ref"], float)
    y0 = jnp.zeros(1 + len(stateful), dtype)
    _, th = jax.lax.scan(interval, y0, (T[:-1], slope, dt, new))
    return jnp.concatenate([jnp.zeros(1, th.dtype), th])


def theta_on_times(t, T, log_delta_ref, Q_b, T_ref, tau=0.0):
    """Theta(t_i) (m^6/J) of the base model (with a temperature lag tau, s), Theta(t_0) = 0."""
    p = dict(log_delta_ref=log_delta_ref, Q_b=Q_b, tau=tau)
    return effective_theta(None, t, T, p, T_ref, fx.active(p))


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
        """The master curve of a free-sintering run of an isotropic powder. Its axial and radial
        strains are both the mean log strain (eps_xx + eps_yy + eps_zz) / 3: such a compact shrinks
        isotropically in expectation, and the shape change of one periodic cell of a few hundred
        particles (a few % of the volumetric strain, i.e. several times a dilatometer's strain
        noise) is finite-size noise of the realisation, not a property of the powder."""
        th = np.asarray(obs["theta"], float)
        rho = np.asarray(obs["relative_density"], float)
        ax = rad = (np.asarray(obs["strain_xx"], float) + np.asarray(obs["strain_yy"], float)
                    + np.asarray(obs["strain_zz"], float)) / 3.0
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


def _extrapolated(lt, grid, y, y0, tail=20, ceiling=None):
    """y(ln Theta): linear inside the grid; below it y0 + (y[0]-y0) (Theta/Theta_0)^(1/3) (Coble
    shrinkage ~ t^(1/3)); above it linear in ln Theta with the slope of the last ``tail`` points,
    or, with a ``ceiling`` (density: 1), ceiling - (ceiling - y_end) exp(-slope x / (ceiling - y_end))
    (same value and slope at the end, never reaching the ceiling). Points beyond the grid are
    outside the simulation: callers flag them (fitting.quality.beyond_master)."""
    inside = jnp.interp(lt, grid, y)
    low = y0 + (y[0] - y0) * jnp.exp((jnp.minimum(lt, grid[0]) - grid[0]) / 3.0)
    slope = (y[-1] - y[-tail]) / (grid[-1] - grid[-tail])
    x = jnp.maximum(lt, grid[-1]) - grid[-1]
    if ceiling is None:
        high = y[-1] + slope * x
    else:
        gap = jnp.maximum(ceiling - y[-1], 1e-9)
        high = jnp.minimum(ceiling - gap * jnp.exp(-jnp.maximum(slope, 0.0) * x / gap), ceiling * (1 - 1e-9))
    return jnp.where(lt < grid[0], low, jnp.where(lt > grid[-1], high, inside))


def master_at_theta(master: dict, theta, name="relative_density"):
    """Interpolate a master-curve quantity at Theta (>= 0); Theta = 0 gives the initial value."""
    pos = theta > 0
    lt = jnp.log(jnp.where(pos, theta, 1.0))
    y0 = master["rho0"] if name == "relative_density" else jnp.zeros((), master["log_theta"].dtype)
    v = _extrapolated(lt, master["log_theta"], master[name], y0,
                      ceiling=1.0 if name == "relative_density" else None)
    return jnp.where(pos, v, y0)


# --------------------------------------------------------------------------------------------
# Observation model
# --------------------------------------------------------------------------------------------
def full_params(values: dict) -> dict:
    """The base parameters (required) and every parameter of the active effects (those with at
    least one parameter in ``values``; the missing ones at their null values)."""
    unknown = sorted(set(values) - set(PARAMETERS))
    if unknown:
        raise InputError("parameters", unknown, f"unknown parameter; use some of {sorted(PARAMETERS)}")
    for k in BASE_PARAMETERS:
        if k not in values:
            raise InputError("parameters", sorted(values), f"missing required parameter {k!r}")
    out = {}
    for e in fx.active(values):
        out.update(e.null_values())
    out.update(values)
    return out


def observe(master: dict, t, T, params: dict, T_ref, with_strains: bool = False) -> dict:
    """Observed quantities at the measured times for physical parameter values ``params``.

    Returns dict with ``relative_density`` (and ``strain_axial``, ``strain_radial`` if asked) and
    ``theta``.
    """
    p = full_params(params)
    effects = fx.active(p)
    theta = effective_theta(master, t, T, p, T_ref, effects)
    T = jnp.asarray(T)
    return observe_at_theta(master, theta, T, T[0], p, effects, with_strains)


def observe_at_theta(master: dict, theta, T, T0, p: dict, effects, with_strains: bool = False) -> dict:
    """Observed quantities at Theta (m^6/J) and thermocouple T (K; T0 = the run's first T):
    the master curve through the observation hooks of the active ``effects``."""
    out = dict(relative_density=master_at_theta(master, theta))
    if with_strains:
        out["strain_axial"] = master_at_theta(master, theta, "strain_axial")
        out["strain_radial"] = master_at_theta(master, theta, "strain_radial")
    for e in effects:
        if e.observation is not None:
            out = e.observation(p, out, T, T0)
    out["theta"] = theta
    return out


# --------------------------------------------------------------------------------------------
# Packings and engine runs for the master curves: fitting/production.py
# --------------------------------------------------------------------------------------------
from .production import (  # noqa: E402,F401  (re-exported for existing callers)
    EngineSettings, default_cache_dir, dist_from_dict, packing_for_sample,
    simulate_master_curves, source_hash,
)
