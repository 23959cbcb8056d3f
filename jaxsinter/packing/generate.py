"""Random packings of spheres for sintering runs (SI units inside, µm only at the edges).

Method (:func:`generate_packing` and the porous / MLCC variants):

1. Draw N radii from the size distribution with ``numpy.random.default_rng(seed)``; the
   cell volume follows from the target relative density (sum of sphere volumes / cell).
2. Place the centres uniformly at random in a cell scaled to ``initial_density`` (0.3).
3. Compress isotropically in ``n_stages`` equal density steps. The box is shrunk
   affinely (positions are fractional coordinates in [0, 1)^3) and after each step the
   energy is minimised with ``jax_md.minimize.fire_descent``, on a Verlet list with a
   per-pair cutoff built by :mod:`jaxsinter.packing.compaction` (which says why it is not jax-md's).
4. The pair energy is a harmonic soft-sphere repulsion with a short cohesive well (a
   "sticky" soft sphere, standing in for the adhesion/pre-sintered necks that keep a real
   loose compact stable below frictionless jamming): with overlap delta = R_i + R_j - d
   and delta0 = target_overlap_fraction * min(R_i, R_j),
       U = (delta - delta0)^2 / 2 - a^2               for delta >= delta0 - a,
       U = -(delta - delta0 + 2a)^2 / 2                for delta0 - 2a <= delta < delta0 - a,
       U = 0 otherwise, a = (delta0 + capture_gap)/2, capture_gap = 0.02 min(R_i, R_j).
   Contacts therefore sit at an overlap close to delta0 when the network carries no load;
   near jamming they carry compression and overlap more. Without the well, frictionless
   spheres below jamming (~0.64) relax to no contacts at all.
5. The last stage is at exactly the target density (the box is set to it); a final FIRE
   relaxation follows, and if the mean contact overlap is off the target by more than
   10 % the well position delta0 is rescaled and the relaxation repeated (<= 3 times).

Minimisation runs in units of the number-mean radius (stiffness 1, mass 1), converted
back to metres at the end. Defaults: ``initial_density`` 0.3, ``target_overlap_fraction``
0.005 (mean overlap of contacting pairs = 0.5 % of the smaller radius), largest overlap
well below ``MAX_OVERLAP_FRACTION`` = 0.2 (typically 2-4 % at 0.62).
"""
from __future__ import annotations

import csv
import dataclasses
import math

import numpy as np

from .compaction import compact
from ..errors import InputError
from ..core.particles import DEFAULT_MAX_OVERLAP_FRACTION, Packing, pair_overlaps, validate_packing_arrays
from ..core.size_distribution import SizeDistribution, jamming_density_estimate

DEFAULT_TARGET_OVERLAP_FRACTION = 0.005
DEFAULT_INITIAL_DENSITY = 0.3
DEFAULT_N_STAGES = 10
MAX_OVERLAP_FRACTION = DEFAULT_MAX_OVERLAP_FRACTION
MIN_RELATIVE_DENSITY = 0.5
JAMMING_MARGIN = 0.01  # soft spheres with ~0.5 % overlaps compress this far past phi_RCP


# --------------------------------------------------------------------------------------
# statistics of a packing


@dataclasses.dataclass(frozen=True)
class PackingStats:
    """Contact statistics of a packing (dimensionless unless stated).

    Attributes:
      n: number of particles.
      relative_density: sum of sphere volumes / cell volume.
      n_contacts: overlapping pairs (R_i + R_j - d > 0).
      coordination: mean contacts per particle, 2 n_contacts / n (rattlers included).
      rattler_fraction: fraction of particles with no contact.
      mean_overlap_fraction, max_overlap_fraction: overlap / smaller radius over contacts.
      fabric_eigenvalues: (3,) ascending eigenvalues of the fabric tensor <n (x) n>.
    """

    n: int
    relative_density: float
    n_contacts: int
    coordination: float
    rattler_fraction: float
    mean_overlap_fraction: float
    max_overlap_fraction: float
    fabric_eigenvalues: tuple[float, float, float]


def packing_stats(packing: Packing) -> PackingStats:
    """Contacts, overlaps, coordination and fabric of a packing (minimum image)."""
    i, j, ov = pair_overlaps(packing.positions_m, packing.radii_m, packing.cell_m)
    n = packing.n
    if i.size == 0:
        return PackingStats(n, packing.relative_density, 0, 0.0, 1.0, 0.0, 0.0, (0.0, 0.0, 0.0))
    rel = ov / np.minimum(packing.radii_m[i], packing.radii_m[j])
    s = np.linalg.solve(packing.cell_m, packing.positions_m.T).T
    ds = s[j] - s[i]
    ds -= np.round(ds)
    dv = ds @ packing.cell_m.T
    nv = dv / np.linalg.norm(dv, axis=1)[:, None]
    fabric = nv.T @ nv / len(nv)
    deg = np.bincount(np.concatenate([i, j]), minlength=n)
    return PackingStats(n=n, relative_density=packing.relative_density, n_contacts=int(i.size),
                        coordination=2.0 * i.size / n, rattler_fraction=float(np.mean(deg == 0)),
                        mean_overlap_fraction=float(rel.mean()), max_overlap_fraction=float(rel.max()),
                        fabric_eigenvalues=tuple(float(x) for x in np.linalg.eigvalsh(fabric)))


# --------------------------------------------------------------------------------------
# input checks


def _check_density(relative_density, radii_m, field="relative_density"):
    phi = float(relative_density)
    if not np.isfinite(phi) or phi < MIN_RELATIVE_DENSITY:
        raise InputError(field, phi, f"relative density must be in [{MIN_RELATIVE_DENSITY}, jamming limit]")
    limit = jamming_density_estimate(radii_m) + JAMMING_MARGIN
    if phi > limit:
        raise InputError(field, phi, f"above what this size distribution can jam at: estimated limit {limit:.3f} "
                         "(random close packing 0.634 + 0.0658 delta + 0.0857 S delta^2, Desmond & Weeks 2014, "
                         f"plus {JAMMING_MARGIN} for the soft overlaps)")
    return phi


def _check_overlap(target_overlap_fraction):
    f = float(target_overlap_fraction)
    if not (np.isfinite(f) and 0.0 <= f <= 0.05):
        raise InputError("target_overlap_fraction", f, "mean contact overlap / smaller radius must be in [0, 0.05]")
    return f


def _check_volume_fraction(value, field, why=""):
    """A volume fraction in [0, 0.5) (a fraction, not percent), else InputError naming ``field``."""
    f = float(value)
    if not (np.isfinite(f) and 0.0 <= f < 0.5):
        raise InputError(field, f, f"must be in [0, 0.5) (a fraction, not percent{why})")
    return f


def _check_seed(seed):
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise InputError("seed", seed, "seed must be a non-negative integer")
    return int(seed)


def _check_dist(dist, field):
    if not isinstance(dist, SizeDistribution):
        raise InputError(field, type(dist).__name__, "must be a jaxsinter.core.size_distribution.SizeDistribution")
    return dist


def _n_from_cell(dist, n, cell_size_um, relative_density, field_n="n"):
    if (n is None) == (cell_size_um is None):
        raise InputError(f"{field_n} / cell_size_um", (n, cell_size_um), "give exactly one of them")
    if n is not None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError(field_n, n, "number of particles must be an integer >= 2")
        return int(n)
    L = float(cell_size_um)
    if not (np.isfinite(L) and L > 0):
        raise InputError("cell_size_um", L, "cell edge must be > 0 µm")
    n_est = int(round(relative_density * L**3 / dist.mean_volume_um3()))
    if n_est < 2:
        raise InputError("cell_size_um", L, f"holds only {n_est} particles at this density")
    return n_est


def _pick_count(volumes, target):
    """Smallest prefix of ``volumes`` whose sum is closest to ``target``."""
    c = np.cumsum(volumes)
    k = int(np.argmin(np.abs(c - target)))
    return k + 1 if abs(c[k] - target) < target else 0


# --------------------------------------------------------------------------------------
# public generators


def generate_packing(dist: SizeDistribution, n: int | None = None, cell_size_um: float | None = None,
                     relative_density: float = 0.62, seed: int = 0,
                     target_overlap_fraction: float = DEFAULT_TARGET_OVERLAP_FRACTION,
                     material_name: str = "Cu", initial_density: float = DEFAULT_INITIAL_DENSITY,
                     n_stages: int = DEFAULT_N_STAGES, progress: bool = False) -> Packing:
    """A random packing in a periodic cubic cell at exactly ``relative_density``.

    Args:
      dist: the particle size distribution (µm).
      n: number of particles, or ``cell_size_um``: cube edge (µm) -- exactly one; with
        the cell size, N = density * L^3 / <particle volume> (the edge is then adjusted
        to hit the density with the sampled radii).
      relative_density: target, in [0.5, phi_RCP(distribution) + 0.01]; default 0.62.
      seed: integer seed (radii and initial positions); same seed -> identical packing.
      target_overlap_fraction: mean contact overlap / smaller radius (default 0.005).
      material_name: the single material's name (index 0).
      initial_density: density of the random start (default 0.3).
      n_stages: compression stages from ``initial_density`` to the target (default 10).
      progress: show a progress bar over the compression stages.
    Returns:
      :class:`Packing` (SI) with max overlap < 0.2 of the smaller radius (validated).
    """
    dist = _check_dist(dist, "dist")
    seed = _check_seed(seed)
    f = _check_overlap(target_overlap_fraction)
    phi_probe = float(relative_density)
    n = _n_from_cell(dist, n, cell_size_um, phi_probe if np.isfinite(phi_probe) else 0.6)
    rng = np.random.default_rng(seed)
    radii = dist.sample_radii_m(n, rng)
    phi = _check_density(relative_density, radii)
    s0 = rng.random((n, 3))
    s, cell, *_ = compact(radii, (1.0, 1.0, 1.0), s0, phi, f, initial_density, n_stages, progress)
    return Packing(positions_m=s @ cell.T, radii_m=radii, cell_m=cell, materials=np.zeros(n, np.int32),
                   material_names=(str(material_name),)).validate(MAX_OVERLAP_FRACTION)


@dataclasses.dataclass(frozen=True)
class PorousReport:
    """What :func:`generate_porous_packing` removed (SI).

    Attributes:
      total_relative_density: density of metal + formers before leaching.
      former_volume_fraction: achieved former volume / all solids.
      metal_relative_density: metal volume / cell volume after leaching.
      predicted_metal_relative_density: total * (1 - former_volume_fraction).
      former_centres_m: (K, 3) former (pore) centres (m).
      former_radii_m: (K,) former (pore) radii (m).
    """

    total_relative_density: float
    former_volume_fraction: float
    metal_relative_density: float
    predicted_metal_relative_density: float
    former_centres_m: np.ndarray
    former_radii_m: np.ndarray


def generate_porous_packing(powder_dist: SizeDistribution, former_dist: SizeDistribution,
                            former_volume_fraction: float, n_powder: int | None = None,
                            cell_size_um: float | None = None, relative_density: float = 0.62, seed: int = 0,
                            target_overlap_fraction: float = DEFAULT_TARGET_OVERLAP_FRACTION,
                            material_name: str = "Cu", n_stages: int = DEFAULT_N_STAGES,
                            progress: bool = False) -> tuple[Packing, PorousReport]:
    """Powder compacted with pore formers (e.g. NaCl), formers then removed (leached).

    Args:
      powder_dist, former_dist: size distributions (µm).
      former_volume_fraction: formers' share of the solid volume, in [0, 0.5) (0.1 = 10 vol %).
        The count of formers is the one whose total volume is closest to it.
      n_powder: number of powder particles, or ``cell_size_um`` (cube edge, µm).
      relative_density: of the green compact with the formers (metal + formers).
      progress: show a progress bar over the compression stages.
    Returns:
      (metal-only :class:`Packing`, :class:`PorousReport`); the metal's relative density
      is total * (1 - achieved former fraction) exactly (sphere volumes).
    """
    powder_dist = _check_dist(powder_dist, "powder_dist")
    former_dist = _check_dist(former_dist, "former_dist")
    seed = _check_seed(seed)
    ov = _check_overlap(target_overlap_fraction)
    fv = _check_volume_fraction(former_volume_fraction, "former_volume_fraction",
                                "; above 100 % is impossible and above 50 % the metal does not percolate reliably")
    rng = np.random.default_rng(seed)
    if n_powder is None and cell_size_um is not None:
        L = float(cell_size_um)
        if not (np.isfinite(L) and L > 0):
            raise InputError("cell_size_um", L, "cell edge must be > 0 µm")
        n_powder = max(int(round(relative_density * (1 - fv) * L**3 / powder_dist.mean_volume_um3())), 2)
        cell_size_um = None
    n_p = _n_from_cell(powder_dist, n_powder, cell_size_um, 0.6, field_n="n_powder")
    r_p = powder_dist.sample_radii_m(n_p, rng)
    v_p = np.sum(4 / 3 * np.pi * r_p**3)
    target_vf = fv / (1 - fv) * v_p
    if fv > 0:
        v1 = former_dist.mean_volume_um3() * 1e-18
        n_max = int(3 * target_vf / v1) + 10
        r_f_all = former_dist.sample_radii_m(n_max, rng)
        k = _pick_count(4 / 3 * np.pi * r_f_all**3, target_vf)
        r_f = r_f_all[:k]
    else:
        r_f = np.zeros(0)
    radii = np.concatenate([r_p, r_f])
    mats = np.concatenate([np.zeros(n_p, np.int32), np.ones(r_f.size, np.int32)])
    phi = _check_density(relative_density, radii)
    s0 = rng.random((radii.size, 3))
    s, cell, *_ = compact(radii, (1.0, 1.0, 1.0), s0, phi, ov, DEFAULT_INITIAL_DENSITY, n_stages, progress)
    pos = s @ cell.T
    full = Packing(pos, radii, cell, mats, (str(material_name), "former")).validate(MAX_OVERLAP_FRACTION)
    metal = Packing(pos[:n_p], r_p, cell, np.zeros(n_p, np.int32), (str(material_name),))
    v_f = np.sum(4 / 3 * np.pi * r_f**3)
    fv_got = float(v_f / (v_f + v_p))
    report = PorousReport(total_relative_density=full.relative_density, former_volume_fraction=fv_got,
                          metal_relative_density=metal.relative_density,
                          predicted_metal_relative_density=full.relative_density * (1 - fv_got),
                          former_centres_m=pos[n_p:], former_radii_m=r_f)
    return metal, report


@dataclasses.dataclass(frozen=True)
class MLCCReport:
    """Achieved MLCC layer geometry (SI; z is the stacking direction).

    Attributes:
      ni_thickness_m: Ni-layer solids (Ni + additive) / (cell area * relative density): the
        thickness the layer has at the compact's density.
      bt_thickness_m: the same for the BaTiO3 layer (both half-layers together).
      ni_z_extent_m: z range covered by the Ni particles (min(z - r) to max(z + r)).
      additive_volume_fraction: BT additive volume / solid volume of the Ni layer.
      relative_density: of the whole cell.
      n_ni, n_bt_layer, n_additive: particle counts.
      layer_index: (N,) 0 = BaTiO3 layer, 1 = Ni layer (Ni or additive).
    """

    ni_thickness_m: float
    bt_thickness_m: float
    ni_z_extent_m: float
    additive_volume_fraction: float
    relative_density: float
    n_ni: int
    n_bt_layer: int
    n_additive: int
    layer_index: np.ndarray


def _thickness_um(value_um, value_diam, dist, field):
    if (value_um is None) == (value_diam is None):
        raise InputError(f"{field}_um / {field}_diameters", (value_um, value_diam), "give exactly one of them")
    if value_um is not None:
        t = float(value_um)
        name = f"{field}_um"
    else:
        t = float(value_diam) * 2.0 * dist.mean_radius_um()
        name = f"{field}_diameters"
    if not (np.isfinite(t) and t > 0):
        raise InputError(name, value_um if value_um is not None else value_diam, "layer thickness must be > 0")
    return t


def _fill(dist, volume_m3, rng, field):
    """Radii (m) drawn from ``dist`` whose total volume is closest to ``volume_m3``."""
    if volume_m3 <= 0:
        return np.zeros(0)
    v1 = dist.mean_volume_um3() * 1e-18
    n_max = int(2 * volume_m3 / v1) + 20
    if n_max > 2_000_000:
        raise InputError(field, n_max, "too many particles (> 2e6) for this layer; reduce the cell")
    r = dist.sample_radii_m(n_max, rng)
    return r[:_pick_count(4 / 3 * np.pi * r**3, volume_m3)]


def generate_mlcc_layer(ni_dist: SizeDistribution, bt_dist: SizeDistribution,
                        ni_thickness_um: float | None = None, ni_thickness_diameters: float | None = None,
                        bt_thickness_um: float | None = None, bt_thickness_diameters: float | None = None,
                        bt_additive_volume_fraction: float = 0.0, additive_dist: SizeDistribution | None = None,
                        lateral_size_um: float | None = None, n: int | None = None,
                        relative_density: float = 0.6, seed: int = 0,
                        target_overlap_fraction: float = DEFAULT_TARGET_OVERLAP_FRACTION,
                        n_stages: int = DEFAULT_N_STAGES, progress: bool = False) -> tuple[Packing, MLCCReport]:
    """One MLCC electrode: BT bottom half-layer | Ni layer | BT top half-layer, periodic in x, y, z.

    The z-periodic image is BT|Ni|BT: the two BaTiO3 half-layers (each bt_thickness / 2)
    join across the z boundary into one BT layer of ``bt_thickness``. Materials:
    0 = "Ni", 1 = "BaTiO3" (layer particles and the optional additive).

    Args:
      ni_dist, bt_dist: size distributions (µm) of Ni and of the BT layer powder.
      ni_thickness_um or ni_thickness_diameters: Ni-layer thickness, in µm or in number-mean
        Ni diameters (exactly one). Same for bt_thickness_* (BT diameters, whole BT layer).
      bt_additive_volume_fraction: BT nanoparticle volume / solid volume of the Ni layer,
        in [0, 0.5); ``additive_dist`` their size distribution (required if > 0).
      lateral_size_um: in-plane cell edge (µm), or ``n``: approximate total particle count.
      relative_density: of the whole cell (default 0.6), equal in both layers.
      progress: show a progress bar over the compression stages.
    Returns:
      (:class:`Packing`, :class:`MLCCReport`).
    """
    ni_dist = _check_dist(ni_dist, "ni_dist")
    bt_dist = _check_dist(bt_dist, "bt_dist")
    seed = _check_seed(seed)
    ov = _check_overlap(target_overlap_fraction)
    fa = _check_volume_fraction(bt_additive_volume_fraction, "bt_additive_volume_fraction")
    if fa > 0:
        additive_dist = _check_dist(additive_dist, "additive_dist")
    t_ni = _thickness_um(ni_thickness_um, ni_thickness_diameters, ni_dist, "ni_thickness")
    t_bt = _thickness_um(bt_thickness_um, bt_thickness_diameters, bt_dist, "bt_thickness")
    phi_probe = float(relative_density)
    if not np.isfinite(phi_probe) or phi_probe <= 0:
        raise InputError("relative_density", phi_probe, "must be in [0.5, jamming limit]")
    if (lateral_size_um is None) == (n is None):
        raise InputError("lateral_size_um / n", (lateral_size_um, n), "give exactly one of them")
    # particles per unit area of the cell (µm^-2), at the target density
    v_ni, v_bt = ni_dist.mean_volume_um3(), bt_dist.mean_volume_um3()
    v_add = additive_dist.mean_volume_um3() if fa > 0 else 1.0
    per_area = phi_probe * (t_ni * ((1 - fa) / v_ni + fa / v_add) + t_bt / v_bt)
    if lateral_size_um is not None:
        Lxy = float(lateral_size_um)
        if not (np.isfinite(Lxy) and Lxy > 0):
            raise InputError("lateral_size_um", Lxy, "in-plane cell edge must be > 0 µm")
    else:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
            raise InputError("n", n, "number of particles must be an integer >= 2")
        Lxy = math.sqrt(n / per_area)
    area = (Lxy * 1e-6) ** 2
    rng = np.random.default_rng(seed)
    r_ni = _fill(ni_dist, phi_probe * area * t_ni * 1e-6 * (1 - fa), rng, "ni_thickness")
    r_add = _fill(additive_dist, phi_probe * area * t_ni * 1e-6 * fa, rng, "bt_additive_volume_fraction") \
        if fa > 0 else np.zeros(0)
    r_bt = _fill(bt_dist, phi_probe * area * t_bt * 1e-6, rng, "bt_thickness")
    if r_ni.size == 0:
        raise InputError("ni_thickness", t_ni, "the Ni layer holds no particle; make it thicker or wider")
    if r_bt.size == 0:
        raise InputError("bt_thickness", t_bt, "the BT layer holds no particle; make it thicker or wider")
    radii = np.concatenate([r_ni, r_add, r_bt])
    phi = _check_density(relative_density, radii)
    vol = lambda r: float(np.sum(4 / 3 * np.pi * r**3))  # noqa: E731
    V_layer, V_bt = vol(r_ni) + vol(r_add), vol(r_bt)
    Lz = (V_layer + V_bt) / (phi * area)  # m, so that the density is exact
    z_lo = 0.5 * V_bt / (V_layer + V_bt)  # fractional z where the Ni layer starts
    z_hi = z_lo + V_layer / (V_layer + V_bt)
    n_layer, n_bt = r_ni.size + r_add.size, r_bt.size
    s0 = rng.random((radii.size, 3))
    s0[:n_layer, 2] = z_lo + (z_hi - z_lo) * s0[:n_layer, 2]
    zb = rng.random(n_bt) * (1 - (z_hi - z_lo))  # BT in [z_hi, 1) U [0, z_lo), wrapped
    s0[n_layer:, 2] = np.mod(z_hi + zb, 1.0)
    s, cell, *_ = compact(radii, (Lxy * 1e-6, Lxy * 1e-6, Lz), s0, phi, ov, DEFAULT_INITIAL_DENSITY, n_stages,
                          progress)
    mats = np.concatenate([np.zeros(r_ni.size, np.int32), np.ones(r_add.size + n_bt, np.int32)])
    pos = s @ cell.T
    pk = Packing(pos, radii, cell, mats, ("Ni", "BaTiO3")).validate(MAX_OVERLAP_FRACTION)
    a_cell = cell[0, 0] * cell[1, 1]
    z = pos[:r_ni.size, 2]
    report = MLCCReport(ni_thickness_m=V_layer / (a_cell * pk.relative_density),
                        bt_thickness_m=V_bt / (a_cell * pk.relative_density),
                        ni_z_extent_m=float(np.max(z + r_ni) - np.min(z - r_ni)),
                        additive_volume_fraction=vol(r_add) / V_layer, relative_density=pk.relative_density,
                        n_ni=int(r_ni.size), n_bt_layer=int(n_bt), n_additive=int(r_add.size),
                        layer_index=np.concatenate([np.ones(n_layer, np.int32), np.zeros(n_bt, np.int32)]))
    return pk, report


# --------------------------------------------------------------------------------------
# from a list of particles


def _cell_from_um(cell_um):
    c = np.asarray(cell_um, dtype=np.float64)
    if c.ndim == 0:
        c = np.eye(3) * float(c)
    elif c.shape == (3,):
        c = np.diag(c)
    elif c.shape != (3, 3):
        raise InputError("cell_um", c.tolist(), "give an edge, (3,) lengths or a (3, 3) matrix (columns = vectors)")
    if not np.isfinite(c).all() or (np.diag(c) <= 0).any():
        raise InputError("cell_um", c.tolist(), "cell lengths must be finite and > 0 µm")
    return c


def read_particle_csv(path, cell_um=None, material_name: str = "Cu",
                      max_overlap_fraction: float = MAX_OVERLAP_FRACTION, inside_tolerance_um: float = 1e-6
                      ) -> Packing:
    """Read a CSV with header ``x,y,z,r`` (centres and radii in µm) into a :class:`Packing` (m).

    Args:
      path: the CSV file (e.g. a tomography segmentation).
      cell_um: the periodic cell: a cube edge, (3,) edge lengths or a (3, 3) upper-triangular
        matrix (columns are the vectors), all in µm, origin at 0; None: the spheres'
        bounding box (centres shifted so that its lower corner is the origin).
      max_overlap_fraction: largest allowed overlap / smaller radius (default 0.2).
      inside_tolerance_um: how far outside the given cell a centre may lie (µm).
    Raises:
      InputError naming the row (1 = first data row) and value for a bad header, a
      non-numeric or non-finite entry, a radius <= 0, a centre outside the cell, or an
      overlap beyond ``max_overlap_fraction``.
    """
    rows = []
    with open(path, newline="") as fh:
        reader = csv.reader(fh)
        header = next(reader, None)
        if header is None:
            raise InputError(str(path), "", "empty file; expected a header x,y,z,r")
        if [h.strip().lower() for h in header] != ["x", "y", "z", "r"]:
            raise InputError("header", ",".join(header), "expected exactly x,y,z,r (µm)")
        for k, line in enumerate(reader, start=1):
            if not line or all(not c.strip() for c in line):
                continue
            if len(line) != 4:
                raise InputError(f"row {k}", ",".join(line), "expected 4 values x,y,z,r")
            vals = []
            for name, c in zip("xyzr", line):
                try:
                    v = float(c)
                except ValueError:
                    raise InputError(f"row {k} {name}", c, "not a number") from None
                if not np.isfinite(v):
                    raise InputError(f"row {k} {name}", c, "must be finite")
                vals.append(v)
            if vals[3] <= 0:
                raise InputError(f"row {k} r", vals[3], "radius must be > 0 µm")
            rows.append(vals)
    if not rows:
        raise InputError(str(path), 0, "no particle rows after the header")
    a = np.asarray(rows)
    x, r = a[:, :3], a[:, 3]
    if cell_um is None:
        lo, hi = (x - r[:, None]).min(axis=0), (x + r[:, None]).max(axis=0)
        cell = np.diag(hi - lo)
        x = x - lo
    else:
        cell = _cell_from_um(cell_um)
        s = np.linalg.solve(cell, x.T).T
        tol = inside_tolerance_um / np.diag(cell)
        bad = ((s < -tol) | (s >= 1 + tol)).any(axis=1)
        if bad.any():
            k = int(np.argmax(bad))
            raise InputError(f"row {k + 1} x,y,z", x[k].tolist(), "centre outside the cell (µm)")
    try:
        validate_packing_arrays(x * 1e-6, r * 1e-6, cell * 1e-6, np.zeros(r.size, np.int32), 1,
                                max_overlap_fraction)
    except InputError as e:
        if e.field.startswith("overlap of particles"):
            i, j = (int(t) for t in e.field[e.field.index("(") + 1:e.field.index(")")].split(","))
            raise InputError(f"rows ({i + 1}, {j + 1}) overlap", e.value,
                             f"overlap beyond {max_overlap_fraction:g} of the smaller radius") from None
        raise
    return Packing(x * 1e-6, r * 1e-6, cell * 1e-6, np.zeros(r.size, np.int32), (str(material_name),))
