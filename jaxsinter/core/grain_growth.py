"""Grain growth as a time-dependent length scale of the packing (pure functions, SI units).

Law (docs/physics.md, "Grain growth in the engine"). The mean grain size G(t) coarsens by

    G^m - G0^m = int_0^t k_g(T(t')) dt' G0^m,    k_g(T) = k_ref exp(-(Q_g / R_g)(1/T - 1/T_ref)),

m = :data:`EXPONENT` = 3 (grain-boundary-controlled coarsening), k_ref (1/s) the rate of
(G/G0)^m at the reference temperature. The engine carries the dimensionless state
s = (G/G0)^m - 1 (``State.coarsening``; ds/dt = k_g).

Self-similar coarsening scales every length of the microstructure by lambda = G/G0 at the same
relative geometry. In the rate problem, sintering forces scale as lambda (gamma_s R), drags as
lambda^4 (c_n = pi a^4 / 8 Delta_b), so velocities scale as lambda^-3 and strain rates as
lambda^-4: the packing, kept in the units of G0, sinters as if every Delta_b were divided by
lambda^4 (time to a given neck ~ R^4). The engine applies exactly that factor,
(G0/G)^4 = (1 + s)^(-4/m) (:func:`rate_factor`), to its reduced time, dTheta/dt = Delta_ref(T)
(1 + s)^(-4/m): the configuration path in Theta is the one without growth, and the schedule and
the growth law only map Theta to time. What this leaves out: growth that is not self-similar
(a widening size distribution, pores left behind by moving boundaries), and grains growing
through contacts (the particles here keep their number).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..errors import InputError
from .params import R_GAS

EXPONENT = 3.0  # m of G^m - G0^m = k_g t
NECK_TIME_EXPONENT = 4.0  # time to a given neck a/R scales as R^4 (every drag ~ length^4)


class GrainGrowth(NamedTuple):
    """Differentiable coarsening parameters (a leaf of :class:`~jaxsinter.core.params.SinterParams`).

    k_ref: rate of (G/G0)^m at the reference temperature T_ref (1/s); 0 = no growth.
    Q_g: activation energy of grain growth (J/mol).
    """

    k_ref: jnp.ndarray
    Q_g: jnp.ndarray


def make_grain_growth(k_ref_per_s: float, Q_g_J_mol: float, dtype=jnp.float64,
                      fields=("grain_growth.k_ref_per_s", "grain_growth.Q_g_J_mol")) -> GrainGrowth:
    """Validated :class:`GrainGrowth` (k_ref in 1/s at T_ref, Q_g in J/mol); ``fields`` name the two
    values in an error (e.g. the configuration keys they came from)."""
    def number(v, field, what):
        try:
            x = float(v)
        except (TypeError, ValueError):
            x = float("nan")
        if not (np.isfinite(x) and x >= 0):
            raise InputError(field, v, f"{what} must be a finite number >= 0")
        return x

    k = number(k_ref_per_s, fields[0], "coarsening rate (1/s)")
    Q = number(Q_g_J_mol, fields[1], "activation energy (J/mol)")
    return GrainGrowth(jnp.asarray(k, dtype), jnp.asarray(Q, dtype))


def coarsening_rate(T_K, grain: GrainGrowth, T_ref_K):
    """ds/dt = k_g(T) = k_ref exp(-(Q_g / R_g)(1/T - 1/T_ref)) (1/s), s = (G/G0)^m - 1."""
    return grain.k_ref * jnp.exp(-grain.Q_g / R_GAS * (1.0 / T_K - 1.0 / T_ref_K))


def rate_factor(coarsening):
    """(G0/G)^4 = (1 + s)^(-4/m) (1): the factor on every contact rate, s = ``coarsening``."""
    return (1.0 + coarsening) ** (-NECK_TIME_EXPONENT / EXPONENT)


def size_ratio(coarsening):
    """G/G0 = (1 + s)^(1/m) (1)."""
    return (1.0 + coarsening) ** (1.0 / EXPONENT)
