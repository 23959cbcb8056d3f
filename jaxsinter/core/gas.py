"""Gas trapped in closed pores: its pressure on the cell (pure functions, SI units).

Law (docs/physics.md, "Trapped gas in the engine"). From the closure density rho_c on, the
pores are closed and hold a fixed amount of gas at the closure pressure p_c (Pa). The solid
volume V_s is constant, so the pore volume is V_p = V_s (1 - rho) / rho, and Boyle's law at the
(isothermal) sintering temperature, p V_p = p_c V_p(rho_c), gives

    p_gas(rho) = p_c (1 - rho_c) rho / (rho_c (1 - rho))     for rho > rho_c,   0 below,

which is continuous at rho_c (p_c) and diverges at full density. The gas pushes the pore walls
apart: on the cell it acts as a hydrostatic tension p_gas added to the prescribed stress of the
stress-controlled diagonal components (tension positive, :func:`gas_stress_voigt`). It opposes
the sintering stress Sigma_s (the hydrostatic tension that stops densification of a given
configuration), so densification stops where p_gas equals the Sigma_s of the configuration
reached on the gas path. Measured (tests/test_engine_gas.py): that Sigma_s falls behind the
gas-free path's Sigma_s(rho), so the limit lies below the free-path prediction

    p_gas(rho_inf) = Sigma_s_free(rho_inf)                    (an upper bound on the limit)

(:func:`limit_density` solves it for a tabulated Sigma_s), and after the maximum Sigma_s keeps
falling: the compact swells back towards closure. The temperature dependence of p (p ~ T at
fixed volume) is left out: the law is for the hold, where the limit is reached.
"""
from __future__ import annotations

import jax.numpy as jnp
import numpy as np


def pressure(rho, closure_density, closure_pressure_Pa):
    """Gas pressure (Pa) in the closed pores at relative density ``rho`` (module docstring).

    Zero (exactly) at rho <= closure_density or closure_pressure_Pa = 0; the denominator is
    guarded (double where) so that rho -> 1 and gradients stay finite below closure.
    """
    closed = rho > closure_density
    safe_rho = jnp.where(closed, rho, 0.5)
    safe_rc = jnp.where(closed, closure_density, 0.5)
    ratio = (1.0 - safe_rc) * safe_rho / (safe_rc * jnp.maximum(1.0 - safe_rho, 1e-12))
    return jnp.where(closed, closure_pressure_Pa * ratio, 0.0 * closure_pressure_Pa)


def gas_stress_voigt(rho, closure_density, closure_pressure_Pa, free_mask):
    """(6,) Voigt stress (Pa, tension positive) the gas adds on the stress-controlled diagonal
    components (xx, yy, zz); zero on shears and on strain-controlled components."""
    p = pressure(rho, closure_density, closure_pressure_Pa)
    diag = jnp.array([1.0, 1.0, 1.0, 0.0, 0.0, 0.0], dtype=free_mask.dtype)
    return p * diag * free_mask


def limit_density(rho_grid, sintering_stress_Pa, closure_density, closure_pressure_Pa):
    """rho_inf: the first density above closure where p_gas reaches the sintering stress
    Sigma_s(rho) tabulated on ``rho_grid`` (increasing); linear interpolation of the difference.
    nan when the gas never catches up within the grid (numpy, host side)."""
    rho = np.asarray(rho_grid, float)
    diff = np.asarray(pressure(rho, closure_density, closure_pressure_Pa)) - np.asarray(sintering_stress_Pa, float)
    up = np.nonzero((diff[:-1] < 0) & (diff[1:] >= 0))[0]
    if up.size == 0:
        return float("nan")
    k = up[0]
    return float(rho[k] - diff[k] * (rho[k + 1] - rho[k]) / (diff[k + 1] - diff[k]))


def closure_pressure_for_limit(rho_inf, sintering_stress_Pa, closure_density):
    """p_c (Pa) for which the gas balances a sintering stress ``sintering_stress_Pa`` (Pa) at
    ``rho_inf``: the inverse of the limit condition p_gas(rho_inf) = Sigma_s."""
    return float(sintering_stress_Pa) * closure_density * (1.0 - rho_inf) / ((1.0 - closure_density) * rho_inf)
