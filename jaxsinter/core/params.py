"""Physical parameters as a pytree (SI units), so that jit, vmap and grad act on them directly.

Per material pair (i, j) (symmetric (M, M) arrays):
  gamma_s        surface energy (J/m^2)
  log_delta_ref  ln of the grain-boundary diffusion parameter Delta_b at T_ref, in m^6 J^-1 s^-1
  Q_b            activation energy of grain-boundary diffusion (J/mol)
  psi            dihedral angle (rad); cos(psi/2) = gamma_gb / (2 gamma_s)
  eta            tangential viscosity factor (dimensionless), docs/physics.md §1
and the reference temperature T_ref (K).

Delta_b(T) = Delta_ref (T_ref / T) exp(-(Q_b / R_g)(1/T - 1/T_ref))       (docs/physics.md §1),
the centred form of Delta_b = Omega delta_b D_0b exp(-Q_b / R_g T) / (k_B T).
"""
from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from ..errors import InputError, check_keys

R_GAS = 8.314462618  # J mol^-1 K^-1
K_BOLTZMANN = 1.380649e-23  # J K^-1


class PairParams(NamedTuple):
    """Contact-law parameters per material pair; every leaf has shape (M, M)."""

    gamma_s: jnp.ndarray
    log_delta_ref: jnp.ndarray
    Q_b: jnp.ndarray
    psi: jnp.ndarray
    eta: jnp.ndarray


class SinterParams(NamedTuple):
    """All differentiable parameters of a run.

    Attributes:
      pair: :class:`PairParams`, (M, M) leaves.
      T_ref: reference temperature of the centred Arrhenius law (K), scalar.
      grain: :class:`~jaxsinter.core.grain_growth.GrainGrowth` (coarsening rate 1/s and activation
        energy J/mol), or None: no grain growth (the engine's step is then the one without it).
    """

    pair: PairParams
    T_ref: jnp.ndarray
    grain: "GrainGrowth | None" = None  # noqa: F821 (core.grain_growth imports this module)


class Material(NamedTuple):
    """Handbook values of one material (SI). dp3D input keys in brackets."""

    name: str
    gamma_s: float  # J/m^2 [gamma_s]
    delta_D0b: float  # delta_b D_0b, m^3/s [DeltabD0b]
    Q_b: float  # J/mol [Qb, given there in kJ/mol]
    psi_deg: float  # dihedral angle, degrees [chi]
    omega: float  # atomic volume, m^3 [omega]
    density_kg_m3: float  # [ro]


# docs/physics.md §1.1 table (dp3D public examples; Ni from handbooks, unverified there).
COPPER = Material("Cu", 1.72, 5.12e-15, 105e3, 146.0, 1.18e-29, 8706.0)
ALUMINA = Material("Al2O3", 0.905, 1.3e-8, 475e3, 138.0, 2.11e-29, 3950.0)
NICKEL = Material("Ni", 2.0, 3.5e-15, 115e3, 146.0, 1.09e-29, 8900.0)


def delta_b(T_K, delta_D0b_m3_s, Q_b_J_mol, omega_m3):
    """Delta_b = Omega delta_b D_0b exp(-Q_b / R_g T) / (k_B T), in m^6 J^-1 s^-1."""
    T_K = jnp.asarray(T_K)
    return omega_m3 * delta_D0b_m3_s * jnp.exp(-Q_b_J_mol / (R_GAS * T_K)) / (K_BOLTZMANN * T_K)


def delta_D0b_for(delta_ref, T_ref_K, Q_b_J_mol, omega_m3) -> float:
    """delta_b D_0b (m^3/s) whose Delta_b(T_ref) (:func:`delta_b`) is ``delta_ref`` (m^6 J^-1 s^-1):
    the prefactor of a Delta_ref given at T_ref_K (a calibration result, a pair value)."""
    return float(delta_ref / delta_b(T_ref_K, 1.0, Q_b_J_mol, omega_m3))


def delta_b_centred(T_K, log_delta_ref, Q_b_J_mol, T_ref_K):
    """Delta_b(T) = Delta_ref (T_ref/T) exp(-(Q_b/R_g)(1/T - 1/T_ref)) (m^6 J^-1 s^-1), any broadcast."""
    return jnp.exp(log_delta_b_centred(T_K, log_delta_ref, Q_b_J_mol, T_ref_K))


def log_delta_b_centred(T_K, log_delta_ref, Q_b_J_mol, T_ref_K):
    """ln Delta_b(T) = ln Delta_ref + ln(T_ref/T) - (Q_b/R_g)(1/T - 1/T_ref) (ln m^6 J^-1 s^-1): the
    Arrhenius law of every run and fit (engine, master curves), written only here."""
    T_K = jnp.asarray(T_K)
    return log_delta_ref + jnp.log(T_ref_K / T_K) - Q_b_J_mol / R_GAS * (1.0 / T_K - 1.0 / T_ref_K)


def _sym(x, M):
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        return np.full((M, M), float(x))
    if x.shape != (M, M):
        raise InputError("pair parameter", x.shape, f"must be a scalar or an ({M}, {M}) array")
    if not np.allclose(x, x.T):
        raise InputError("pair parameter", x.tolist(), "must be symmetric in the material pair")
    return x


def make_params(*, gamma_s, log_delta_ref, Q_b, psi_rad, eta, T_ref_K, n_materials: int = 1,
                dtype=jnp.float64, grain=None) -> SinterParams:
    """Build :class:`SinterParams` from scalars or (M, M) arrays (SI, psi in rad), validated;
    ``grain``: a :class:`~jaxsinter.core.grain_growth.GrainGrowth` (make_grain_growth) or None."""
    M = int(n_materials)
    leaves = {}
    for name, v in dict(gamma_s=gamma_s, log_delta_ref=log_delta_ref, Q_b=Q_b, psi=psi_rad, eta=eta).items():
        a = _sym(v, M)
        if not np.isfinite(a).all():
            raise InputError(name, a.tolist(), "must be finite")
        leaves[name] = a
    if (leaves["gamma_s"] < 0).any():
        raise InputError("gamma_s", leaves["gamma_s"].tolist(), "surface energy must be >= 0 J/m^2")
    if (leaves["Q_b"] < 0).any():
        raise InputError("Q_b", leaves["Q_b"].tolist(), "activation energy must be >= 0 J/mol")
    if ((leaves["psi"] <= 0) | (leaves["psi"] > np.pi)).any():
        raise InputError("psi_rad", leaves["psi"].tolist(), "dihedral angle must be in (0, pi] rad")
    if (leaves["eta"] < 0).any():
        raise InputError("eta", leaves["eta"].tolist(), "tangential viscosity factor must be >= 0")
    T_ref = float(T_ref_K)
    if not (np.isfinite(T_ref) and T_ref > 0):
        raise InputError("T_ref_K", T_ref, "reference temperature must be > 0 K")
    pair = PairParams(**{k: jnp.asarray(v, dtype=dtype) for k, v in leaves.items()})
    return SinterParams(pair=pair, T_ref=jnp.asarray(T_ref, dtype=dtype), grain=grain)


def params_from_materials(materials, T_ref_K: float, eta: float = 0.01, pair_overrides=None,
                          dtype=jnp.float64) -> SinterParams:
    """Pair parameters from per-material handbook values.

    Like pairs take the material's values. Unlike pairs (i != j) take the arithmetic mean
    of gamma_s and psi, the geometric mean of Delta_ref and the mean of Q_b, unless
    ``pair_overrides`` maps (i, j) to a dict of values for that pair (keys of
    :class:`PairParams`, psi in rad, log_delta_ref in ln(m^6 J^-1 s^-1); :func:`pair_values`
    makes one from a pair's own values).
    """
    mats = list(materials)
    M = len(mats)
    g = np.zeros((M, M)); L = np.zeros((M, M)); Q = np.zeros((M, M)); P = np.zeros((M, M))
    for i, a in enumerate(mats):
        for j, b in enumerate(mats):
            La = float(np.log(delta_b(T_ref_K, a.delta_D0b, a.Q_b, a.omega)))
            Lb = float(np.log(delta_b(T_ref_K, b.delta_D0b, b.Q_b, b.omega)))
            g[i, j] = 0.5 * (a.gamma_s + b.gamma_s)
            L[i, j] = 0.5 * (La + Lb)
            Q[i, j] = 0.5 * (a.Q_b + b.Q_b)
            P[i, j] = np.deg2rad(0.5 * (a.psi_deg + b.psi_deg))
    E = np.full((M, M), float(eta))
    table = dict(gamma_s=g, log_delta_ref=L, Q_b=Q, psi=P, eta=E)
    for (i, j), vals in (pair_overrides or {}).items():
        check_keys(vals, table, f"pair_overrides[{i},{j}]")
        for k, v in vals.items():
            table[k][i, j] = table[k][j, i] = float(v)
    return make_params(gamma_s=table["gamma_s"], log_delta_ref=table["log_delta_ref"], Q_b=table["Q_b"],
                       psi_rad=table["psi"], eta=table["eta"], T_ref_K=T_ref_K, n_materials=M, dtype=dtype)


def pair_values(materials, i: int, j: int, T_ref_K: float, *, gamma_s=None, delta_D0b=None, delta_ref=None,
                Q_b=None, psi_deg=None, field: str = "pair") -> dict:
    """The ``pair_overrides`` entry of an unlike pair (i, j) given by its own values (SI; psi in
    degrees): gamma_s (J/m^2), delta_b D_0b (m^3/s) or Delta_ref = Delta_b(T_ref) (m^6 J^-1 s^-1),
    Q_b (J/mol), psi. A prefactor becomes Delta_b(T_ref) with the pair's Q_b (given, else the mean)
    and the geometric mean of the two atomic volumes. Values not given keep the default rule."""
    a, b = materials[i], materials[j]
    given = dict(gamma_s=gamma_s, delta_D0b=delta_D0b, delta_ref=delta_ref, Q_b=Q_b, psi_deg=psi_deg)
    for k, v in given.items():
        if v is not None and not (np.isfinite(float(v)) and float(v) > 0):
            raise InputError(f"{field}.{k}", v, "must be a finite value > 0")
    if delta_D0b is not None and delta_ref is not None:
        raise InputError(field, sorted(k for k, v in given.items() if v is not None),
                         "give delta_D0b or delta_ref, not both")
    out = {}
    if gamma_s is not None:
        out["gamma_s"] = float(gamma_s)
    if psi_deg is not None:
        out["psi"] = float(np.deg2rad(float(psi_deg)))
    if Q_b is not None:
        out["Q_b"] = float(Q_b)
    Q = float(Q_b) if Q_b is not None else 0.5 * (a.Q_b + b.Q_b)
    if delta_ref is not None:
        out["log_delta_ref"] = float(np.log(float(delta_ref)))
    elif delta_D0b is not None:
        out["log_delta_ref"] = float(np.log(delta_b(T_ref_K, float(delta_D0b), Q, float(np.sqrt(a.omega * b.omega)))))
    return out
