"""Effects the base model leaves out (docs/physics.md, "Effects the base model leaves out").

An :class:`Effect` is one small frozen object, in the spirit of optax's transformations: its
parameters (each a :class:`Parameter`: unit, internal scale, the null value that recovers the
base model exactly, bounds, identifiability threshold, config key) and up to four pure hooks
used by :func:`fitting.model.observe`:

  temperature(p, T, dTdt)            -> sample temperature (K) seen by the powder
  rate_factor(p, T_s, state, rho, T_ref) -> factor (1) on dTheta/dt
  state_rate(p, T_s, T_ref)          -> d(state)/dt of the effect's own scalar state (zero at t0),
                                        carried by ``lax.scan`` over the measured times
  observation(p, obs, T, T0)         -> the observed quantities (density, strains)

``p`` is the dict of physical parameter values (base and effects). ``EFFECTS`` is the registry
(name -> Effect, in application order); callers iterate over the active effects and never test
a name. A new effect is one ``register(Effect(...))``.

Base model: rho_obs(t) = rho_master(Theta(t)), dTheta/dt = Delta_b(T(t)) with
Delta_b(T) = Delta_ref (T_ref/T) exp(-(Q_b/R)(1/T - 1/T_ref)) (m^6 J^-1 s^-1).
"""
from __future__ import annotations

import dataclasses
from typing import Callable

import jax.numpy as jnp

from jaxsinter.core import grain_growth as engine_growth
from jaxsinter.core.params import R_GAS

_INF = float("inf")


@dataclasses.dataclass(frozen=True)
class Parameter:
    """A model parameter.

    Attributes:
      unit: physical unit.
      scale: the fitted (internal) coordinate is value / scale.
      default: the null value (an effect at its null values is the base model exactly); NaN for
        a required base parameter.
      description: what it is.
      bounds: (low, high) physical range used by the fitter (inclusive).
      max_rel_se: identifiability threshold on the relative standard error; None when the value
        may legitimately be ~0 (then only the rank/correlation checks apply).
      config_key: key in the TOML [initial] table (unit in the name); '' for none.
      starts: values the discovery fit starts from (besides nothing else: the null value gives a
        zero gradient for some effects).
      physical: (low, high) physically admissible range (inclusive), flagged by
        :func:`fitting.quality.unphysical`; None = the fitter's ``bounds``.
      unphysical_reason: why a value outside ``physical`` is unphysical ('' = "outside [low, high]").
    """

    unit: str
    scale: float
    default: float
    description: str
    bounds: tuple = (-float("inf"), float("inf"))
    max_rel_se: float | None = 1.0
    config_key: str = ""
    starts: tuple = ()
    physical: tuple | None = None
    unphysical_reason: str = ""

    @property
    def physical_range(self) -> tuple:
        return self.bounds if self.physical is None else self.physical


@dataclasses.dataclass(frozen=True)
class Effect:
    """One effect: its parameters and hooks (see the module docstring); None = hook unused."""

    name: str
    parameters: dict
    temperature: Callable | None = None
    rate_factor: Callable | None = None
    state_rate: Callable | None = None
    observation: Callable | None = None
    uses_density: bool = False  # rate_factor needs the current master-curve density
    needs_strains: bool = False  # only observable through the strain columns
    summary: str = ""

    def null_values(self) -> dict:
        return {k: v.default for k, v in self.parameters.items()}

    def start_points(self) -> list:
        """Start vectors (dicts) for a fit: the i-th start of every parameter (cycled)."""
        n = max((len(p.starts) for p in self.parameters.values()), default=0)
        return [{k: (p.starts[i % len(p.starts)] if p.starts else p.default) for k, p in self.parameters.items()}
                for i in range(max(n, 1))]


EFFECTS: dict = {}


def register(effect: Effect) -> Effect:
    clash = {k for e in EFFECTS.values() for k in e.parameters} & set(effect.parameters)
    if clash:
        raise ValueError(f"parameter names {sorted(clash)} already used by another effect")
    EFFECTS[effect.name] = effect
    return effect


def arrhenius(Q, T, T_ref):
    """exp(-(Q/R)(1/T - 1/T_ref)) (1); Q in J/mol, T in K."""
    return jnp.exp(-Q / R_GAS * (1.0 / T - 1.0 / T_ref))


# --------------------------------------------------------------------------------------------
# the library
# --------------------------------------------------------------------------------------------
def _lag_temperature(p, T, dTdt):
    """T_s = T - tau dT/dt (K): a first-order lag of the sample behind the thermocouple on a
    steady ramp (docs/physics.md §7). tau in s."""
    return T - p["tau"] * dTdt


register(Effect(
    "temperature_lag",
    {"tau": Parameter("s", 100.0, 0.0, "temperature lag: T_sample = T - tau dT/dt", (0.0, 3600.0), None, "tau_s",
                      (120.0, 400.0), physical=(0.0, _INF), unphysical_reason=(
                          "a negative temperature lag (the sample ahead of the thermocouple) is unphysical"))},
    temperature=_lag_temperature,
    summary="T_sample = T - tau dT/dt; mimics a wrong Q_b on ramps, separable with a hold. Source: "
            "docs/physics.md (effects left out); unit of tau: s."))


def _second_mechanism(p, T_s, state, rho, T_ref):
    """Delta_eff = Delta_b + Delta_2 with Delta_2 = r Delta_ref (T_ref/T) exp(-(Q_2/R)(1/T - 1/T_ref)):
    factor 1 + r exp(-((Q_2 - Q_b)/R)(1/T - 1/T_ref)). Exact in Theta (every velocity scales with
    Delta_eff). r = Delta_2/Delta_b at T_ref (1), Q_2 in J/mol."""
    return 1.0 + p["delta2_ratio"] * arrhenius(p["Q_2"] - p["Q_b"], T_s, T_ref)


register(Effect(
    "second_mechanism",
    {"delta2_ratio": Parameter("1", 1.0, 0.0, "Delta_2 / Delta_b at T_ref of a parallel diffusion path",
                               (0.0, 100.0), None, "delta2_ratio", (0.3, 1.0, 0.3), physical=(0.0, _INF)),
     "Q_2": Parameter("J/mol", 1e5, 200e3, "activation energy of the second mechanism", (20e3, 1000e3), 0.5,
                      "Q_2_J_per_mol", (200e3, 300e3, 60e3), physical=(0.0, _INF),
                      unphysical_reason="an activation energy must be positive")},
    rate_factor=_second_mechanism,
    summary="Delta_eff = Delta_b + Delta_2 (own Q_2): no single Q collapses the curves. Source: "
            "docs/physics.md (effects left out); units: ratio 1, Q_2 J/mol."))


def _grain_growth_factor(p, T_s, state, rho, T_ref):
    """(G0/G)^4 = (1 + s)^(-4/m), s = (G^m - G0^m)/G0^m = int k_g(T) dt (the effect's state): the
    engine's law (jaxsinter.core.grain_growth), which a DEM run with ``SinterParams.grain`` follows."""
    return engine_growth.rate_factor(state)


def _grain_growth_rate(p, T_s, T_ref):
    """ds/dt = k_g(T) = k_g_ref exp(-(Q_g/R)(1/T - 1/T_ref)) (1/s; k_g in units of G0^m)."""
    return engine_growth.coarsening_rate(T_s, engine_growth.GrainGrowth(p["k_g_ref"], p["Q_g"]), T_ref)


register(Effect(
    "grain_growth",
    {"k_g_ref": Parameter("1/s", 1e-4, 0.0, "coarsening rate k_g(T_ref) / G0^m (G^m - G0^m = k_g t, m = 3)",
                          (0.0, 1.0), None, "k_g_ref_per_s", (2e-4, 5e-4, 1e-4), physical=(0.0, _INF),
                          unphysical_reason="grains do not shrink on average (negative coarsening rate)"),
     "Q_g": Parameter("J/mol", 1e5, 200e3, "activation energy of grain growth", (20e3, 1000e3), 0.5,
                      "Q_g_J_per_mol", (150e3, 250e3, 100e3), physical=(0.0, _INF),
                      unphysical_reason="an activation energy must be positive")},
    rate_factor=_grain_growth_factor, state_rate=_grain_growth_rate,
    summary="G^m - G0^m = k_g(T) t (Arrhenius k_g, m = 3); every contact rate x (G0/G)^4 (time to a neck "
            "~ R^4, docs/physics.md checks): exact in Theta for self-similar growth; late-stage slowdown. "
            "Units: k_g_ref 1/s, Q_g J/mol."))


GAS_CLOSURE_WIDTH = 0.008  # density range (1) over which the gas switches on, centred on rho_c


def _trapped_gas(p, T_s, state, rho, T_ref):
    """Closed pores from rho_c hold gas at Boyle's pressure p_gas = p_c x(rho)/x(rho_c),
    x = rho/(1 - rho) (jaxsinter.core.gas, docs/physics.md 7.1). The engine's rate problem is
    linear, so at a fixed configuration the volumetric rate is affine in the applied tension:
    rate(p) = rate(0) (1 - p/Sigma_s). With Sigma_s constant over the short closure range the
    factor on dTheta/dt is 1 below rho_c and f_B = 1 - x(rho)/x(rho_inf) above (a drop to
    1 - p_c/Sigma_s at rho_c, 0 at rho_inf = rho_c + gap, where p_gas = Sigma_s); clipped at 0
    (the plateau).

    The drop at rho_c is spread over GAS_CLOSURE_WIDTH so that the fitted curve and its
    derivative in rho_c are smooth on the measured grid (one RK4 step per interval: a jump
    would make the output step in rho_c and leave d/d rho_c blind to the knee). What is spread
    is the time per unit density, 1/f = 1 + S (1/f_B - 1) with S a C1 smoothstep antisymmetric
    about rho_c, so that crossing the width takes the time of the sharp drop (smoothing f itself
    crosses it faster and pulls the fitted rho_c down by ~width/4: 0.0013 measured on the hidden
    data with a width of 0.005, 2.8 se). The width 0.008: at 0.005 the surrogate's one RK4 step per
    interval misses a fine integration by 2.2e-3 in Theta at one point (test_effects asks 2e-3).
    Exactly 1 below rho_c - width/2 (the null rho_c = 1). Units: 1."""
    rc = p["rho_closure"]
    rho_inf = jnp.minimum(rc + jnp.maximum(p["rho_inf_gap"], 1e-6), 0.999)
    u = jnp.clip((rho - rc) / GAS_CLOSURE_WIDTH + 0.5, 0.0, 1.0)
    S = u * u * (3.0 - 2.0 * u)
    x = rho / jnp.maximum(1.0 - rho, 1e-9)
    f_b = 1.0 - jnp.minimum(x / (rho_inf / (1.0 - rho_inf)), 1.0)
    den = f_b + S * (1.0 - f_b)  # > 0 wherever S > 0
    return jnp.where(S > 0.0, f_b / jnp.where(den > 0.0, den, 1.0), 1.0)


register(Effect(
    "trapped_gas",
    {"rho_closure": Parameter("1", 0.1, 1.0, "relative density at which pores close", (0.5, 1.0), None,
                              "rho_closure", (0.74, 0.78, 0.82), physical=(0.0, 1.0)),
     "rho_inf_gap": Parameter("1", 0.01, 0.05, "rho_inf - rho_closure: densification stops at rho_inf",
                              (1e-3, 0.3), None, "rho_inf_gap", (0.04, 0.06, 0.03), physical=(0.0, 1.0))},
    rate_factor=_trapped_gas, uses_density=True,
    summary="Gas in closed pores (from rho_closure, Boyle's law) opposes the sintering stress: dTheta/dt x "
            "(1 - x(rho)/x(rho_inf)) above rho_closure, x = rho/(1 - rho) (the rate is affine in the gas "
            "pressure), a plateau at rho_inf. Source: docs/physics.md 7.1 "
            "(effects left out). Units: densities relative (1)."))


def _anisotropy(p, obs, T, T0):
    """Axial and radial strains redistributed at constant volume eps_v = eps_ax + 2 eps_rad:
    eps_ax + 2 beta eps_v/3, eps_rad - beta eps_v/3 (isotropic: eps_ax/eps_rad = (1+2b)/(1-b))."""
    if "strain_axial" not in obs:
        return obs
    ev = obs["strain_axial"] + 2.0 * obs["strain_radial"]
    b = p["beta"]
    return dict(obs, strain_axial=obs["strain_axial"] + 2.0 * b * ev / 3.0,
                strain_radial=obs["strain_radial"] - b * ev / 3.0)


register(Effect(
    "anisotropy",
    {"beta": Parameter("1", 0.1, 0.0, "axial excess of the sintering strain (ratio (1+2b)/(1-b) to radial)",
                       (-0.45, 0.9), None, "anisotropy_beta", (0.1, -0.1), physical=(-0.5, 1.0),
                       unphysical_reason="a negative ratio of axial to radial strain (1+2b)/(1-b)")},
    observation=_anisotropy, needs_strains=True,
    summary="Axial and radial shrinkage differ (gravity, friction, push rod) at the same volume change; "
            "needs strain columns. Source: docs/physics.md (effects left out). Unit: beta 1."))


def _thermal_expansion(p, obs, T, T0):
    """The dilatometer sees the thermal strain alpha (T - T0) on top of sintering: rho /
    (1 + alpha (T - T0))^3 and eps + alpha (T - T0) (alpha in 1/K, T0 the run's first T)."""
    th = p["alpha"] * (T - T0)
    out = dict(obs, relative_density=obs["relative_density"] / (1.0 + th) ** 3)
    if "strain_axial" in obs:
        out.update(strain_axial=obs["strain_axial"] + th, strain_radial=obs["strain_radial"] + th)
    return out


register(Effect(
    "thermal_expansion",
    {"alpha": Parameter("1/K", 1e-5, 0.0, "linear thermal expansion coefficient of the observation",
                        (-1e-4, 1e-4), None, "alpha_per_K", (1e-5,), physical=(0.0, _INF),
                        unphysical_reason="thermal expansion of the wrong sign (a solid expands on heating)")},
    observation=_thermal_expansion,
    summary="Additive thermal strain alpha (T - T0) that follows T, not Theta. Source: docs/physics.md "
            "(effects left out). Unit: 1/K."))


def active(names) -> list:
    """The registered effects with at least one parameter among ``names`` (registry order)."""
    names = set(names)
    return [e for e in EFFECTS.values() if names & set(e.parameters)]


def by_name(names) -> list:
    from jaxsinter.errors import InputError

    out = []
    for n in names:
        if n not in EFFECTS:
            raise InputError("effects", n, f"unknown effect; use some of {sorted(EFFECTS)}")
        out.append(EFFECTS[n])
    return out
