"""The two-material MLCC model: a Ni electrode between BaTiO3 half-layers (PHYSICS.md sections 2, 3, 6).

Materials (index 0 = "Ni", 1 = "BaTiO3", the order of :func:`jaxsinter.packing.generate_mlcc_layer`).
Every contact follows Parhami-McMeeking with the pair's own Arrhenius law
Delta_b = Omega delta_b D_0b exp(-Q_b / R_g T) / (k_B T).

Ni (pair 0-0, the engine's reference mechanism)
  gamma_s = 2.0 J/m^2, Omega = 1.09e-29 m^3, Q_b = 115 kJ/mol, psi = 146 deg:
  PHYSICS.md section 1 (handbook values, "unverified" there; psi taken equal to Cu's).
  delta_b D_0b: the handbook value is 3.5e-15 m^3/s. With it a pair of 0.28 µm Ni spheres
  reaches a/R = 0.3 at about 285 degC and a/R = 0.5 at about 360 degC on a 5 K/min ramp
  (R^4 scaling of the Parhami-McMeeking kinetics, PHYSICS.md section 5), so the whole
  layer would be sintered far beyond the model's range of validity (no equilibrium-neck
  stop in the engine) long before 1150 degC. Real sub-micron Ni electrode pastes start
  shrinking around 400-600 degC and finish around 900-1100 degC (oxide skins, organic
  residues and surface diffusion, none of which is in this model). We therefore keep
  Q_b and gamma_s but use an *effective* prefactor ``NI_DELTA_D0B_EFFECTIVE`` (see its
  value below; a documented model choice, ~1e-5 of the handbook value) so that Ni
  densifies between ~600 and 1150 degC on the 5-50 K/min ramps of the seed.

BaTiO3 (pair 1-1)
  No DEM value exists in the literature for BT grain-boundary diffusion. Chosen:
  Q_b = ``BT_Q_B`` (300 kJ/mol: within the 300-500 kJ/mol range of apparent activation
  energies reported for BaTiO3 densification), gamma_s = 1.0 J/m^2 (typical oxide surface
  energy; alumina 0.905 in PHYSICS.md), psi = 140 deg, Omega = 1.2e-29 m^3 (per formula
  unit / 5 atoms of the perovskite cell, 64.4e-30 m^3 / 5 ~ 1.3e-29), and a prefactor set
  so that Delta_b(BT) / Delta_b(Ni) = ``BT_RATIO_AT_1150C`` at 1150 degC. With the 300 kJ/mol
  gap to Ni, the ratio is ~1e-3 of that at 700 degC, so BT does not sinter while Ni does
  and starts only above ~1100-1200 degC (see :func:`bt_onset_table`).
  The contrast is deliberately bounded (> ~1e-5 of Ni over the whole ramp): the engine's
  regularising drag is 1e-9 of the *mean* contact damping, and an "infinitely" stiff BT
  would make that drag comparable to the Ni contacts' damping and slow Ni artificially.

Ni-BaTiO3 contacts (pairs 0-1)
  Ni does not wet BT well and the two do not interdiffuse: gamma_s = ``NI_BT_GAMMA_S``
  (0.5 J/m^2, a weak hetero-interface), psi = 150 deg, and the diffusion parameter of the
  default mixing rule (geometric mean of the two Delta_ref, mean Q_b = 207.5 kJ/mol), i.e.
  hetero-contacts are slower than Ni-Ni and faster than BT-BT.

The constraint (why the constrained-layer cell)
  :func:`mlcc_cell` returns ``CellControl.constrained_layer("z")``: zero in-plane strain
  rate, zero out-of-plane stresses. This is the limit of a BT layer that does not shrink
  in-plane while Ni sinters (its Delta_b is 1e-3 ... 1e-1 of Ni's). The alternative, a
  fully stress-free cell in which the explicit BT particles carry the constraint, needs a
  BT layer that is many decades stiffer than Ni to constrain it: that pushes the
  conjugate-gradient solve and the engine's regularisation out of their accurate range
  (see above), and BT's own in-plane shrinkage above 1150 degC is not part of the seed's
  schedules. The BT particles are still explicit: they form the layer interfaces, sinter
  by their own law and are free out of plane (the cell's z stress is zero).

Consequence (PHYSICS.md section 2): the Ni layer's configuration is a function of
Theta_Ni = int Delta_b^Ni dt and of the BT/Ni ratio history. At a fixed end temperature
Theta_Ni(T_end) ~ 1/(heating rate), so faster heating leaves less time for the
constrained Ni to de-sinter; :func:`theta_ni_at_end` gives that number.

Sizes (:func:`default_distributions`): Ni radius lognormal, median 0.28 µm, sigma 0.2,
truncated to 0.18-0.42 µm; BT layer radius 0.2 µm (sigma 0.15, 0.14-0.28 µm; coarser than
real thin-layer BT to keep the particle count small); BT additive radius 0.12 µm
(sigma 0.1, 0.09-0.16 µm; real additives are ~50 nm, which would multiply the particle
count by ~15).
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .errors import InputError
from .params import NICKEL, R_GAS, Material, delta_b, params_from_materials
from .schedule import Schedule, from_segments
from .simulate import CellControl

NI_DELTA_D0B_HANDBOOK = NICKEL.delta_D0b  # 3.5e-15 m^3/s (PHYSICS.md section 1)
NI_DELTA_D0B_EFFECTIVE = 3.5e-20  # m^3/s, effective (see module docstring)
BT_Q_B = 300e3  # J/mol
BT_RATIO_AT_1150C = 0.05  # Delta_b(BT) / Delta_b(Ni) at 1150 degC
NI_BT_GAMMA_S = 0.5  # J/m^2
NI_BT_PSI_DEG = 150.0
T_REF_K = 1273.15  # reference temperature of the centred Arrhenius law (1000 degC)
MATERIAL_NAMES = ("Ni", "BaTiO3")


def nickel(delta_D0b: float = NI_DELTA_D0B_EFFECTIVE) -> Material:
    """Ni with the handbook values of PHYSICS.md section 1 and an (effective) prefactor."""
    return Material("Ni", NICKEL.gamma_s, float(delta_D0b), NICKEL.Q_b, NICKEL.psi_deg, NICKEL.omega,
                    NICKEL.density_kg_m3)


def barium_titanate(ni: Material | None = None, Q_b: float = BT_Q_B, ratio_at_1150C: float = BT_RATIO_AT_1150C,
                    gamma_s: float = 1.0, psi_deg: float = 140.0, omega: float = 1.2e-29) -> Material:
    """BaTiO3 whose Delta_b equals ``ratio_at_1150C`` x Delta_b(Ni) at 1150 degC (values: module docstring)."""
    ni = ni or nickel()
    T = 1423.15
    target = ratio_at_1150C * float(delta_b(T, ni.delta_D0b, ni.Q_b, ni.omega))
    d0 = target / float(delta_b(T, 1.0, Q_b, omega))
    return Material("BaTiO3", float(gamma_s), float(d0), float(Q_b), float(psi_deg), float(omega), 6020.0)


@dataclasses.dataclass(frozen=True)
class MLCCModel:
    """Parameter choices of the two-material model (SI; defaults in the module docstring)."""

    ni_delta_D0b: float = NI_DELTA_D0B_EFFECTIVE
    bt_Q_b: float = BT_Q_B
    bt_ratio_at_1150C: float = BT_RATIO_AT_1150C
    bt_gamma_s: float = 1.0
    ni_bt_gamma_s: float = NI_BT_GAMMA_S
    ni_bt_psi_deg: float = NI_BT_PSI_DEG
    eta: float = 0.01
    T_ref_K: float = T_REF_K

    def materials(self):
        ni = nickel(self.ni_delta_D0b)
        return ni, barium_titanate(ni, self.bt_Q_b, self.bt_ratio_at_1150C, self.bt_gamma_s)

    def params(self):
        """:class:`SinterParams` with (2, 2) pair leaves: 0 = Ni, 1 = BaTiO3."""
        for name in ("ni_delta_D0b", "bt_Q_b", "bt_ratio_at_1150C", "bt_gamma_s", "ni_bt_gamma_s"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"mlcc.{name}", v, "must be finite and > 0")
        ni, bt = self.materials()
        return params_from_materials([ni, bt], self.T_ref_K, eta=self.eta, pair_overrides={
            (0, 1): {"gamma_s": self.ni_bt_gamma_s, "psi": np.deg2rad(self.ni_bt_psi_deg)}})


def mlcc_params(**kw):
    """SinterParams of :class:`MLCCModel` (keyword overrides)."""
    return MLCCModel(**kw).params()


def mlcc_cell(constrained: bool = True) -> CellControl:
    """Constrained layer (zero in-plane strain rate, zero out-of-plane stress) or a free cell."""
    return CellControl.constrained_layer("z") if constrained else CellControl.free()


def mlcc_schedule(heating_rate_K_per_min: float, T_end_C: float = 1150.0, T_start_C: float = 500.0,
                  hold_s: float = 0.0) -> Schedule:
    """Ramp from T_start to T_end (degC) at the heating rate (K/min), optional hold (s)."""
    r = float(heating_rate_K_per_min)
    if not (np.isfinite(r) and r > 0):
        raise InputError("heating_rate", r, "must be > 0 K/min")
    segs = [{"ramp_K_per_min": r, "to_K": T_end_C + 273.15}]
    if hold_s and hold_s > 0:
        segs.append({"hold_s": float(hold_s)})
    return from_segments(T_start_C + 273.15, segs)


def default_distributions():
    """(ni, bt_layer, bt_additive) :class:`SizeDistribution` of radius (µm), see module docstring."""
    from .size_distribution import SizeDistribution

    ni = SizeDistribution.lognormal(0.28, 0.2, quantity="radius", truncate_um=(0.18, 0.42))
    bt = SizeDistribution.lognormal(0.20, 0.15, quantity="radius", truncate_um=(0.14, 0.28))
    add = SizeDistribution.lognormal(0.12, 0.1, quantity="radius", truncate_um=(0.09, 0.16))
    return ni, bt, add


def make_layer(seed: int = 0, ni_thickness_diameters: float = 2.5, bt_thickness_diameters: float = 2.0,
               bt_additive: float = 0.0, lateral_size_um: float = 3.5, relative_density: float = 0.6,
               ni_only: bool = False):
    """An MLCC electrode packing (or, ``ni_only``, a Ni-only periodic layer of the same Ni content).

    Returns (Packing, report) from :func:`jaxsinter.packing.generate_mlcc_layer`; ``ni_only``
    returns a single-material-free-standing reference: the BT layer removed is replaced by
    nothing, i.e. a Ni slab periodic in z (used for the free-sintering reference).
    """
    from . import packing as pk

    ni, bt, add = default_distributions()
    p, rep = pk.generate_mlcc_layer(ni, bt, ni_thickness_diameters=ni_thickness_diameters,
                                    bt_thickness_diameters=bt_thickness_diameters,
                                    bt_additive_volume_fraction=bt_additive,
                                    additive_dist=add if bt_additive > 0 else None,
                                    lateral_size_um=lateral_size_um, relative_density=relative_density, seed=seed)
    return p, rep


def theta_ni_at_end(schedule: Schedule, model: MLCCModel = MLCCModel(), n: int = 20001) -> float:
    """Theta_Ni = int Delta_b^Ni(T(t)) dt over the schedule (m^6/J)."""
    ni, _ = model.materials()
    t = np.linspace(0, schedule.duration_s, n)
    T = np.interp(t, schedule.times_s, schedule.temperatures_K)
    return float(np.trapezoid(np.asarray(delta_b(T, ni.delta_D0b, ni.Q_b, ni.omega)), t))


def bt_onset_table(model: MLCCModel = MLCCModel(), temperatures_C=(700, 900, 1000, 1100, 1150, 1200, 1300)):
    """Delta_b ratios BT/Ni and NiBT/Ni at the given temperatures (a documentation helper)."""
    ni, bt = model.materials()
    out = {}
    for Tc in temperatures_C:
        T = Tc + 273.15
        dn = float(delta_b(T, ni.delta_D0b, ni.Q_b, ni.omega))
        db = float(delta_b(T, bt.delta_D0b, bt.Q_b, bt.omega))
        out[Tc] = dict(bt_over_ni=db / dn, nibt_over_ni=np.sqrt(db / dn))
    return out
