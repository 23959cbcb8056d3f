"""The MLCC electrode model: a free-standing Ni film whose in-plane strain follows the BaTiO3 shrinkage.

Design (docs/physics.md §2, §3, §6.2; the issue allows "the in-plane cell strain follows a
prescribed BT shrinkage; the out-of-plane direction is stress-free"):

Geometry (:func:`make_film`)
  The Ni electrode (Ni particles plus the optional BaTiO3 nanoparticle additive) is built with
  :func:`jaxsinter.packing.generate.generate_mlcc_layer` (so that it is compacted between flat BT
  interfaces), the BT-layer particles are then dropped and the cell is enlarged in z so that no
  contact (nor neighbour-list pair) crosses the z boundary: the film has free top and bottom
  surfaces, hence zero out-of-plane stress, and is periodic in-plane.

Constraint by the BT layers (:func:`film_cell`)
  The explicit BT layer is replaced by its kinematics: the in-plane cell strain rates xx = yy
  follow the free linear shrinkage rate of the BT dielectric, xy = 0; zz, yz, xz are prescribed
  0 (no affine z motion: with free surfaces the film is stress-free in z and thins by particle
  motion; a stress-controlled zz would be a zero-stiffness mode of the solve). The "free
  monolayer" reference has xx, yy, xy stress-controlled (zero stress). Explicit BT particles
  that barely sinter made the conjugate-gradient solve extremely stiff (2000 iterations per
  step at Delta_BT / Delta_Ni = 3e-7); this formulation avoids them.

BaTiO3 shrinkage law (:class:`BTShrinkage`; no DEM value in the literature - a chosen,
  plausible law). Linear (logarithmic) strain
      eps_BT(t) = -eps_max [1 - exp(-Theta_BT(t) / Theta_0)],  Theta_BT = int exp(-Q_BT / R T) dt
  with Q_BT = 400 kJ/mol (apparent activation energies of BaTiO3 densification are reported in
  300-500 kJ/mol), eps_max = 0.15, and Theta_0 set so that on a 5 K/min ramp BT reaches half of
  its final shrinkage at ``T_half_C`` = 1250 degC, i.e. BT shrinks mostly above ~1100 degC
  (at 1150 degC it has shrunk ~1.6 % at 5 K/min, ~0.2 % at 50 K/min). It is integrated on the
  host on the schedule and passed to the engine as a piecewise-linear strain-rate history
  (``CellControl.strain_rate_history_per_s``).

Ni (material 0, pair 0-0 is the engine's reference mechanism)
  gamma_s = 2.0 J/m^2, Omega = 1.09e-29 m^3, Q_b = 115 kJ/mol, psi = 146 deg (docs/physics.md §1.1,
  handbook values "unverified" there; psi equal to Cu's). delta_b D_0b: the handbook 3.5e-15
  m^3/s makes 0.28 µm particles finish sintering below 400 degC (R^4 scaling of the kinetics),
  far below the range where real sub-micron Ni pastes densify (~600-1100 degC; oxide skins,
  organics and surface diffusion are not in the model). We use an *effective* prefactor
  ``NI_DELTA_D0B_EFFECTIVE`` = 3.5e-19 m^3/s (1e-4 of the handbook value), chosen so that the
  free 3-diameter film heated at 5 K/min from 700 to 1150 degC densifies over the whole ramp
  (slab density 0.37 -> 0.76, measured) instead of before it; with 3.5e-20 a constrained
  2-diameter film densified only 0.31 -> 0.35 by 1150 degC and the discontinuity hardly
  depended on the heating rate.

BaTiO3 additive as explicit particles (material 1 inside the film; the sweep's
  ``additive_model = "particles"``)
  Its own Arrhenius law with a higher activation energy than Ni, but floored for the solver:
  Delta_b(BT-BT) / Delta_b(Ni) = ``additive_ratio_floor`` (1e-2) at ``T_floor_C`` (700 degC) and
  ``additive_ratio_hot`` (0.1) at 1150 degC, i.e. Q_b(BT-BT) = Q_Ni + 59 kJ/mol = 174 kJ/mol
  (the real contrast, with Q ~ 300-500 kJ/mol, would be 1e-5..1e-7 at 700 degC and is not
  tractable for CG; the floor keeps the ratio >= 1e-2 over the whole run). Ni-BT contacts:
  gamma_s = 0.5 J/m^2 (weak hetero-interface), psi = 150 deg, Delta_b the geometric mean of the
  Ni-Ni and BT-BT laws (the default mixing rule). gamma_s(BT-BT) = 1.0 J/m^2, psi = 140 deg.

BaTiO3 additive below the particle scale (``neck_additive_volume_fraction``; the sweep's
  ``[packing] additive_model = "neck"``, its default)
  Real additives are ~50 nm, five times smaller than the Ni particles, and cannot be resolved
  (the time to a neck scales as R^4; see Sizes below). The seed's mechanism is that they retard
  Ni sintering while BT does not sinter: nanoparticles caught in a Ni-Ni grain boundary block
  grain-boundary diffusion there. The model, with no fitted number:
  - area fraction of a Ni-Ni grain boundary occupied by BT = the additive's volume fraction f of
    the Ni-layer solids (Delesse's principle for a random dispersion: A_A = V_V; the standard
    no-segregation estimate of Zener-pinning analyses; segregation to the boundaries would give
    more);
  - the grain-boundary diffusion flux around those non-diffusing discs: the two-dimensional
    Maxwell(-Garnett) effective diffusivity of a plane with insulating circular inclusions,
    D_eff / D = (1 - f) / (1 + f) (:func:`neck_additive_factor`; 0.818 at f = 0.1);
  - hence Delta_b(Ni-Ni) -> Delta_b(Ni-Ni) (1 - f) / (1 + f), at every temperature: the inclusions
    are taken as inert over the whole ramp, as BT hardly sinters below 1150 degC (its free
    shrinkage at 1150 degC is 1.6 % at 5 K/min in :class:`BTShrinkage`). The sintering force and
    the packing are unchanged (the nanoparticles sit in the pore space of the Ni packing).

Consequence (docs/physics.md §2.4): with the BT kinematics as a function of time, the Ni film's
configuration depends on Theta_Ni and on the path eps_BT(Theta_Ni). On a ramp, a given Theta_Ni is
reached at a higher temperature at a faster rate, where BT is relatively faster (higher Q), and
Theta_Ni(T_end) ~ 1/(heating rate); both reduce the in-plane mismatch at fast heating.

Numerics: neck moments on (``StepOptions(neck_bending=True)``, the sweep default). Without
  them an additive particle hanging on one small Ni-BT neck, or a chain of two, rolls against the
  regularising drag alone (1e-9 of its damping): explicit Euler then chatters on that mode and
  the step fell from 0.5 s to 0.01 s (seed 1 with additive at 890 degC), and a Ni pair 1 nm apart
  chattered at 0.0016 s (seed 4 at 754 degC). With the moments both run at ~1 s steps.

Sizes (:func:`default_distributions`): Ni radius lognormal, median 0.28 µm, sigma 0.2,
truncated 0.18-0.42 µm; explicit BT additive particles median radius 0.2 µm (sigma 0.1; real
additives are ~50 nm, which would multiply the particle count by ~60: hence the sub-grid
model). With 0.12 µm additive particles (N = 542 for the 5 µm film) a 5 K/min run had not reached its first neighbour-list rebuild after 20 min:
the time to a given neck scales as R^4, so the smallest contacts set the step.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from ..errors import InputError
from ..core.params import NICKEL, R_GAS, Material, delta_b, params_from_materials
from ..core.schedule import Schedule, from_segments
from ..run.control import CellControl

NI_DELTA_D0B_HANDBOOK = NICKEL.delta_D0b  # 3.5e-15 m^3/s (docs/physics.md §1.1)
NI_DELTA_D0B_EFFECTIVE = 3.5e-19  # m^3/s, effective (module docstring)
BT_Q_B = 400e3  # J/mol, BT shrinkage law
BT_EPS_MAX = 0.15
BT_T_HALF_C = 1250.0
ADDITIVE_RATIO_FLOOR = 1e-2
ADDITIVE_RATIO_HOT = 0.1
T_FLOOR_C = 700.0
NI_BT_GAMMA_S = 0.5  # J/m^2
NI_BT_PSI_DEG = 150.0
T_REF_K = 1273.15  # reference temperature of the centred Arrhenius law (1000 degC)
MATERIAL_NAMES = ("Ni", "BaTiO3")


def nickel(delta_D0b: float = NI_DELTA_D0B_EFFECTIVE) -> Material:
    """Ni with the handbook values of docs/physics.md §1.1 and an (effective) prefactor."""
    return Material("Ni", NICKEL.gamma_s, float(delta_D0b), NICKEL.Q_b, NICKEL.psi_deg, NICKEL.omega,
                    NICKEL.density_kg_m3)


def neck_additive_factor(volume_fraction: float) -> float:
    """Delta_b(Ni-Ni) multiplier of sub-grid BaTiO3 nanoparticles at volume fraction f of the solids.

    (1 - f) / (1 + f): the 2-D Maxwell-Garnett effective diffusivity of a grain-boundary plane
    whose area fraction f (Delesse, A_A = V_V) is occupied by non-diffusing circular inclusions
    (module docstring). f must be in [0, 0.5).
    """
    f = float(volume_fraction)
    if not (np.isfinite(f) and 0.0 <= f < 0.5):
        raise InputError("neck_additive_volume_fraction", f, "must be in [0, 0.5) (a fraction, not percent)")
    return (1.0 - f) / (1.0 + f)


ADDITIVE_MODELS = ("neck", "particles")


def additive_fractions(volume_fraction: float, additive_model: str,
                       field: str = "additive_model") -> tuple[float, float]:
    """(explicit additive particles in the film, sub-grid additive at the Ni-Ni necks): the BT
    volume fraction of the Ni-layer solids goes to one of them, by ``additive_model``
    ("neck": :func:`neck_additive_factor`; "particles": :func:`make_film`'s ``bt_additive``).
    ``field`` names the setting in the error for an unknown model."""
    if additive_model not in ADDITIVE_MODELS:
        raise InputError(field, additive_model, f"use one of {list(ADDITIVE_MODELS)}")
    f = float(volume_fraction)
    return (f, 0.0) if additive_model == "particles" else (0.0, f)


def _ramp_theta(Q, T_end_K, rate_K_s, T0_K=300.0, n=4001):
    T = np.linspace(T0_K, T_end_K, n)
    return float(np.trapezoid(np.exp(-Q / (R_GAS * T)), T) / rate_K_s)


@dataclasses.dataclass(frozen=True)
class BTShrinkage:
    """Free linear shrinkage of the BaTiO3 dielectric: eps = -eps_max [1 - exp(-Theta_BT / Theta_0)].

    Theta_BT = int exp(-Q / R T) dt (s); Theta_0 such that on a 5 K/min ramp eps reaches
    eps_max / 2 at T_half_C.
    """

    Q_J_mol: float = BT_Q_B
    eps_max: float = BT_EPS_MAX
    T_half_C: float = BT_T_HALF_C

    @property
    def theta_0(self) -> float:
        return _ramp_theta(self.Q_J_mol, self.T_half_C + 273.15, 5.0 / 60.0) / np.log(2.0)

    def strain(self, schedule: Schedule, times_s):
        """eps_BT (log strain, negative = shrinkage) at the given times, from t = 0 of the schedule."""
        t = np.asarray(times_s, float)
        tf = np.linspace(0.0, schedule.duration_s, 20001)
        T = np.asarray(schedule.temperature(tf))
        f = np.exp(-self.Q_J_mol / (R_GAS * T))
        th = np.concatenate([[0.0], np.cumsum(0.5 * (f[1:] + f[:-1]) * np.diff(tf))])
        return -self.eps_max * (1.0 - np.exp(-np.interp(t, tf, th) / self.theta_0))

    def rate_history(self, schedule: Schedule, n: int = 60):
        """(times (n,), rates (n,)) piecewise-linear d eps_BT / dt (1/s) on the schedule."""
        tk = np.linspace(0.0, schedule.duration_s, n)
        tf = np.linspace(0.0, schedule.duration_s, 40 * (n - 1) + 1)
        e = self.strain(schedule, tf)
        de = np.gradient(e, tf)
        # rates at the knots whose piecewise-linear interpolant integrates to the same strain
        r = np.interp(tk, tf, de)
        return tk, r


@dataclasses.dataclass(frozen=True)
class MLCCModel:
    """Parameter choices of the film model (SI; defaults in the module docstring)."""

    ni_delta_D0b: float = NI_DELTA_D0B_EFFECTIVE
    additive_ratio_floor: float = ADDITIVE_RATIO_FLOOR
    additive_ratio_hot: float = ADDITIVE_RATIO_HOT
    T_floor_C: float = T_FLOOR_C
    bt_gamma_s: float = 1.0
    ni_bt_gamma_s: float = NI_BT_GAMMA_S
    ni_bt_psi_deg: float = NI_BT_PSI_DEG
    eta: float = 0.01
    T_ref_K: float = T_REF_K
    bt_Q_b: float = BT_Q_B
    bt_eps_max: float = BT_EPS_MAX
    bt_T_half_C: float = BT_T_HALF_C
    neck_additive_volume_fraction: float = 0.0

    def shrinkage(self) -> BTShrinkage:
        return BTShrinkage(self.bt_Q_b, self.bt_eps_max, self.bt_T_half_C)

    def additive_Q_b(self) -> float:
        """Q_b of BT-BT contacts: the ratio to Ni goes from the floor at T_floor to the hot value at 1150 degC."""
        T1, T2 = self.T_floor_C + 273.15, 1423.15
        return NICKEL.Q_b + R_GAS * np.log(self.additive_ratio_hot / self.additive_ratio_floor) / (1 / T1 - 1 / T2)

    def params(self):
        """:class:`SinterParams` with (2, 2) pair leaves: 0 = Ni, 1 = BaTiO3 additive.

        Pair 0-0 carries the sub-grid additive factor (:func:`neck_additive_factor`); the pairs
        with explicit additive particles (0-1, 1-1) keep the bare Ni law in their mixing.
        """
        for name in ("ni_delta_D0b", "additive_ratio_floor", "additive_ratio_hot", "bt_gamma_s", "ni_bt_gamma_s"):
            v = float(getattr(self, name))
            if not (np.isfinite(v) and v > 0):
                raise InputError(f"mlcc.{name}", v, "must be finite and > 0")
        if self.additive_ratio_hot < self.additive_ratio_floor:
            raise InputError("mlcc.additive_ratio_hot", self.additive_ratio_hot,
                             "must be >= additive_ratio_floor (BT has the higher activation energy)")
        ni = nickel(self.ni_delta_D0b)
        Tr = self.T_ref_K
        L_ni = float(np.log(delta_b(Tr, ni.delta_D0b, ni.Q_b, ni.omega)))
        Q_bt = self.additive_Q_b()
        T1 = self.T_floor_C + 273.15
        # ln ratio(T) = ln r_ref - (Q_bt - Q_ni)/R (1/T - 1/T_ref); ratio(T1) = floor
        ln_r_ref = np.log(self.additive_ratio_floor) + (Q_bt - ni.Q_b) / R_GAS * (1 / T1 - 1 / Tr)
        L_bt = L_ni + ln_r_ref
        L_nini = L_ni + float(np.log(neck_additive_factor(self.neck_additive_volume_fraction)))
        return params_from_materials([ni, ni], Tr, eta=self.eta, pair_overrides={
            (0, 0): {"log_delta_ref": L_nini},
            (1, 1): {"gamma_s": self.bt_gamma_s, "psi": np.deg2rad(140.0), "log_delta_ref": L_bt, "Q_b": Q_bt},
            (0, 1): {"gamma_s": self.ni_bt_gamma_s, "psi": np.deg2rad(self.ni_bt_psi_deg),
                     "log_delta_ref": 0.5 * (L_ni + L_bt), "Q_b": 0.5 * (ni.Q_b + Q_bt)}})


def mlcc_params(**kw):
    """SinterParams of :class:`MLCCModel` (keyword overrides)."""
    return MLCCModel(**kw).params()


FREE_FILM = (True, True, False, False, False, True)


def film_cell(mode: str = "bt", schedule: Schedule | None = None, model: MLCCModel = MLCCModel(),
              n_knots: int = 60) -> CellControl:
    """Cell control of the film.

    mode "free": xx, yy, xy stress-free (free monolayer); "rigid": zero in-plane strain rate;
    "bt": xx = yy follow the BT shrinkage rate on ``schedule``. zz, yz, xz are always prescribed 0.
    """
    if mode == "free":
        return CellControl(FREE_FILM, (0.0,) * 6, (0.0,) * 6)
    if mode == "rigid":
        return CellControl((False,) * 6, (0.0,) * 6, (0.0,) * 6)
    if mode == "bt":
        if schedule is None:
            raise InputError("film_cell.schedule", None, "mode 'bt' needs the schedule")
        t, r = model.shrinkage().rate_history(schedule, n_knots)
        rates = np.zeros((t.size, 6))
        rates[:, 0] = rates[:, 1] = r
        return CellControl((False,) * 6, (0.0,) * 6, (0.0,) * 6, tuple(t.tolist()),
                           tuple(map(tuple, rates.tolist())))
    raise InputError("film_cell.mode", mode, "use 'free', 'rigid' or 'bt'")


def mlcc_schedule(heating_rate_K_per_min: float, T_end_C: float = 1150.0, T_start_C: float = 700.0,
                  hold_s: float = 0.0) -> Schedule:
    """Ramp from T_start to T_end (degC) at the heating rate (K/min), optional hold (s)."""
    r = float(heating_rate_K_per_min)
    if not (np.isfinite(r) and r > 0):
        raise InputError("heating_rate", r, "must be > 0 K/min")
    segs = [{"ramp_K_per_min": r, "to_K": T_end_C + 273.15}]
    if hold_s and hold_s > 0:
        segs.append({"hold_s": float(hold_s)})
    return from_segments(T_start_C + 273.15, segs)


ADDITIVE_MEDIAN_RADIUS_UM = 0.2


def default_distributions(additive_median_radius_um: float = ADDITIVE_MEDIAN_RADIUS_UM):
    """(ni, bt_layer, bt_additive) :class:`SizeDistribution` of radius (µm), see module docstring."""
    from ..core.size_distribution import SizeDistribution

    ni = SizeDistribution.lognormal(0.28, 0.2, quantity="radius", truncate_um=(0.18, 0.42))
    bt = SizeDistribution.lognormal(0.20, 0.15, quantity="radius", truncate_um=(0.14, 0.28))
    r = float(additive_median_radius_um)
    if not (np.isfinite(r) and r > 0):
        raise InputError("additive_median_radius_um", r, "must be > 0 (µm)")
    add = SizeDistribution.lognormal(r, 0.1, quantity="radius", truncate_um=(0.75 * r, 1.33 * r))
    return ni, bt, add


def make_film(seed: int = 0, ni_thickness_diameters: float = 3.0, bt_additive: float = 0.0,
              lateral_size_um: float = 5.0, relative_density: float = 0.6, n_target: int | None = None,
              additive_median_radius_um: float = ADDITIVE_MEDIAN_RADIUS_UM):
    """The Ni electrode film (Ni + optional BT additive), free surfaces in z.

    Returns a :class:`Packing` (materials 0 = "Ni", 1 = "BaTiO3" additive). ``n_target``
    removes the particles farthest from the film mid-plane until that count (to equalise seeds).
    """
    from ..packing import generate as pk
    from ..core.particles import Packing

    ni, bt, add = default_distributions(additive_median_radius_um)
    p, rep = pk.generate_mlcc_layer(ni, bt, ni_thickness_diameters=ni_thickness_diameters,
                                    bt_thickness_diameters=3.0, bt_additive_volume_fraction=bt_additive,
                                    additive_dist=add if bt_additive > 0 else None,
                                    lateral_size_um=lateral_size_um, relative_density=relative_density, seed=seed)
    keep = rep.layer_index == 1
    s = p.fractional_positions()
    H = p.cell_m
    x = (s[keep] @ H.T)
    x[:, 2] = _unwrapped_z_fraction(s[keep, 2]) * H[2, 2]
    r = p.radii_m[keep]
    mats = p.materials[keep]
    if n_target is not None and int(n_target) < r.size:
        order = np.argsort(-np.abs(x[:, 2]), kind="stable")
        drop = order[: r.size - int(n_target)]
        m = np.ones(r.size, bool)
        m[drop] = False
        x, r, mats = x[m], r[m], mats[m]
    rmax = float(r.max())
    span = float(x[:, 2].max() - x[:, 2].min())
    # a cubic cell when the film fits (see report: the neighbour list misses pairs in some
    # non-cubic cells), else taller
    Lz = max(span + 8.0 * rmax, float(H[0, 0]))
    x[:, 2] += 0.5 * Lz - 0.5 * (x[:, 2].max() + x[:, 2].min())
    Hn = np.array(H, float)
    Hn[:, 2] = [0.0, 0.0, Lz]
    return Packing(x, r, Hn, mats, MATERIAL_NAMES).validate(0.25)


def study_step_options(**overrides):
    """``StepOptions`` of the MLCC study (notebooks/mlcc_results): ``max_delta_fraction`` 0.1,
    ``delta_floor_fraction`` 0.05, ``gaps_close_freely``, neck moments, chunks of 500 steps;
    keyword overrides of any other field (e.g. ``coarse_bins``).

    The two step relaxations (the engine's defaults are a floor of 0.01 R and approaching gaps held
    like indentations): in a wide film nearly every step is held by a neck just formed or a gap
    about to close (at 20 um, 94 % of the first 150 steps at the floor, 41 % by gaps), and a wider
    film always has one. The 20 um film's 50 K/min ramp took 1 830 steps instead of about 19 000;
    on the 4 um films of tests/test_mlcc_trends.py they take 2.8x fewer steps and end with the
    same discontinuity to a few hundredths of a point (that test asserts < 1/4 of the heating-rate
    drop against the engine's default rule).
    """
    from ..core.engine import StepOptions

    return StepOptions(**{"max_delta_fraction": 0.1, "delta_floor_fraction": 0.05, "gaps_close_freely": True,
                          "chunk_steps": 500, "neck_bending": True, **overrides})


COARSE_BOX_DIAMETERS = 3.0


def film_coarse_bins(packing, box_diameters: float = COARSE_BOX_DIAMETERS) -> tuple:
    """``StepOptions.coarse_bins`` of a film: in-plane boxes about ``box_diameters`` mean particle
    diameters wide (at least 1 per axis), one box through the thickness.

    On the 20 um film (3 918 particles) the boxes of 3 diameters (12 x 12) take CG from 555 to 255
    iterations per step and the wall per step from 1.30 to 0.62 s (``python -m jaxsinter.bench
    film``; tests/test_mlcc.py asserts < 0.7 of the iterations on another seed); on films of
    5-10 um the count is about unchanged (122 -> 121 at 5 um, 278 -> 269 at 10 um, 40 and 5 steps of
    seed 0): the coarse level removes the iterations that grow with the film's width, not those
    within a box. Off by default (``StepOptions.coarse_bins = ()``).
    """
    d = 2.0 * float(np.mean(packing.radii_m)) * float(box_diameters)
    if not (np.isfinite(d) and d > 0):
        raise InputError("box_diameters", box_diameters, "must be > 0")
    H = np.asarray(packing.cell_m)
    return (max(1, int(round(float(np.linalg.norm(H[:, 0])) / d))),
            max(1, int(round(float(np.linalg.norm(H[:, 1])) / d))), 1)


def theta_ni_at_end(schedule: Schedule, model: MLCCModel = MLCCModel(), n: int = 20001) -> float:
    """Theta_Ni = int Delta_b^Ni(T(t)) dt over the schedule (m^6/J)."""
    ni = nickel(model.ni_delta_D0b)
    t = np.linspace(0, schedule.duration_s, n)
    T = np.asarray(schedule.temperature(t))
    return float(np.trapezoid(np.asarray(delta_b(T, ni.delta_D0b, ni.Q_b, ni.omega)), t))


def _unwrapped_z_fraction(sz):
    """Fractional z of a film (N,) unwrapped into (-1/2, 1/2] about its circular mean, so that a
    film straddling the periodic z boundary comes out whole and centred on 0."""
    zc = np.angle(np.mean(np.exp(2j * np.pi * sz))) / (2 * np.pi)
    return np.mod(sz - zc + 0.5, 1.0) - 0.5


def film_density(packing) -> float:
    """Solid fraction of the film slab: particle volume / (in-plane area x z extent of the particles).

    z is unwrapped about the film's circular mean in the periodic z direction, so a film that
    has drifted across the z boundary of its cell is measured whole (the cell is upper triangular).
    """
    z = _unwrapped_z_fraction(packing.fractional_positions()[:, 2]) * packing.cell_m[2, 2]
    r = packing.radii_m
    h = float(np.max(z + r) - np.min(z - r))
    A = abs(np.linalg.det(packing.cell_m[:2, :2]))
    return float(np.sum(4 / 3 * np.pi * r**3) / (A * h))
