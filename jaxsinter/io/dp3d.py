"""Read and write dp3D files: coordinate files and sintering input files (``input_dp3D``).

dp3D (the DEM code of Martin's group) works in mm, degrees Celsius, kJ/mol and degrees; this module
converts everything to SI at the edge: lengths in m, temperatures in K, energies in J/mol, angles in rad,
densities in kg/m^3.

Coordinate file (one particle a line after three header lines)::

    particles: N objects: 0 bonded_contacts: 0 mean_radius: R_mm
    x0 y0 z0 x1 y1 z1                     (box corners, mm)
    mat type xcenter_mm ... ux_mmps ...   (column titles)
    1  cu  x y z radius_mm temp_degC ux uy uz
    ...
      list of objects:                    (optional trailer, written by dp3D)
       bonded contacts (i,j):         0

dp3D material numbers start at 1; material k maps to index k - 1 unless a ``material_map`` is given.

Input file: sections separated by lines of underscores. In each section the ``#`` lines are
comments: the first one ending in ``:`` is the section title (it tells what the values mean), the others
list the possible keywords and are never read as values. The other lines hold the values.
"""
from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

from ..errors import InputError
from ..core.params import Material
from ..core.particles import DEFAULT_MAX_OVERLAP_FRACTION, Packing
from ..core.schedule import Schedule, check_kelvin

MM = 1e-3  # m per mm
CELSIUS_ZERO_K = 273.15
G_PER_MM3_TO_KG_PER_M3 = 1e6  # 1 g/mm^3 = 1e-3 kg / 1e-9 m^3
KJ = 1e3  # J per kJ

N_COORDINATE_COLUMNS = 10
COORDINATE_TITLES = ("mat type  xcenter_mm          ycenter_mm          zcenter_mm          radius_mm"
                     "           Temp_degC   ux_mmps     uy_mmps     uz_mmps")
TAG_MARK = "*"  # dp3D appends it to the label of tagged particles ('cu*')
TRAILER_PREFIXES = ("list of objects", "bonded contacts")

# ---------------------------------------------------------------------------------------------
# material labels
# ---------------------------------------------------------------------------------------------

_ELEMENTS = frozenset((
    "H He Li Be B C N O F Ne Na Mg Al Si P S Cl Ar K Ca Sc Ti V Cr Mn Fe Co Ni Cu Zn Ga Ge As Se Br Kr "
    "Rb Sr Y Zr Nb Mo Tc Ru Rh Pd Ag Cd In Sn Sb Te I Xe Cs Ba La Ce Pr Nd Pm Sm Eu Gd Tb Dy Ho Er Tm Yb "
    "Lu Hf Ta W Re Os Ir Pt Au Hg Tl Pb Bi Po At Rn Fr Ra Ac Th Pa U Np Pu Am Cm Bk Cf Es Fm Md No Lr"
).split())


def _formula_case(label: str) -> str | None:
    """Chemical-formula capitalisation of a lower-case label ('batio3' -> 'BaTiO3'), or None."""
    if not label:
        return ""
    m = re.match(r"\d+", label)
    if m:
        rest = _formula_case(label[m.end():])
        return None if rest is None else m.group() + rest
    for width in (2, 1):  # prefer two-letter symbols ('cu' is Cu, not C + u)
        symbol = label[:width].capitalize()
        if len(label) >= width and symbol in _ELEMENTS:
            rest = _formula_case(label[width:])
            if rest is not None:
                return symbol + rest
    return None


def material_name_from_label(label: str) -> str:
    """Material name from a dp3D label: chemical formulae capitalised ('cu' -> 'Cu', 'al2o3' -> 'Al2O3').

    Labels that are already mixed-case are kept; other labels get their first letter upper-cased.
    """
    if label != label.lower():
        return label
    formula = _formula_case(label)
    return formula if formula else label.capitalize()


# ---------------------------------------------------------------------------------------------
# numbers
# ---------------------------------------------------------------------------------------------

def parse_number(text: str, field: str, line_no: int) -> float:
    """A Fortran-style real ('0.1000E+12', '0.', '1.0D-3') as a finite float; InputError otherwise."""
    try:
        value = float(text.replace("D", "E").replace("d", "e"))
    except ValueError:
        raise InputError(f"{field} (line {line_no})", text, "not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{field} (line {line_no})", text, "must be finite")
    return value


def parse_int(text: str, field: str, line_no: int) -> int:
    """An integer field; InputError naming field, line and value otherwise."""
    try:
        return int(text)
    except ValueError:
        raise InputError(f"{field} (line {line_no})", text, "not an integer") from None


def map_material(number: int, material_map: Mapping[int, int] | None, field: str, line_no: int) -> int:
    """0-based material index of dp3D material ``number`` (k -> k - 1 unless ``material_map`` is given)."""
    if material_map is not None:
        if number not in material_map:
            raise InputError(f"{field} (line {line_no})", number,
                             f"dp3D material number not in material_map {dict(material_map)}")
        return int(material_map[number])
    if number < 1:
        raise InputError(f"{field} (line {line_no})", number,
                         "dp3D material numbers start at 1 here; pass material_map to use others")
    return number - 1


# ---------------------------------------------------------------------------------------------
# coordinate files
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class CoordinateTable:
    """Everything a dp3D coordinate file holds, in SI units.

    Attributes:
      packing: the :class:`Packing` (positions shifted so the box starts at the origin, m).
      temperatures_K: (N,) particle temperatures (K), from the Temp_degC column.
      velocities_m_s: (N, 3) particle velocities (m/s), from the ux/uy/uz mm/s columns.
      labels: (N,) the label column as written (e.g. 'cu', or 'cu*' for a tagged particle).
      tagged: (N,) True where the label ends in '*' (dp3D's mark for tagged/selected particles).
      box_origin_m: (3,) the lower box corner of the file (m), subtracted from the positions.
      mean_radius_m: the header's mean radius (m).
    """

    packing: Packing
    temperatures_K: np.ndarray
    velocities_m_s: np.ndarray
    labels: tuple[str, ...]
    tagged: np.ndarray
    box_origin_m: np.ndarray
    mean_radius_m: float


def _parse_header(line: str, line_no: int) -> dict[str, float]:
    """Line 1 ``particles: N objects: 0 bonded_contacts: 0 mean_radius: R`` as a dict."""
    tokens = line.split()
    keys = ("particles:", "objects:", "bonded_contacts:", "mean_radius:")
    if len(tokens) != 8 or tuple(tokens[0::2]) != keys:
        raise InputError(f"coordinate header (line {line_no})", line.strip(),
                         "expected 'particles: N objects: 0 bonded_contacts: 0 mean_radius: R_mm'")
    header = {"particles": parse_int(tokens[1], "particles", line_no),
              "objects": parse_int(tokens[3], "objects", line_no),
              "bonded_contacts": parse_int(tokens[5], "bonded_contacts", line_no),
              "mean_radius": parse_number(tokens[7], "mean_radius", line_no)}
    if header["particles"] < 1:
        raise InputError(f"particles (line {line_no})", header["particles"], "need at least one particle")
    for key in ("objects", "bonded_contacts"):
        if header[key] != 0:
            raise InputError(f"{key} (line {line_no})", header[key],
                             "dp3D objects and bonded contacts are not supported (must be 0)")
    return header


def _parse_box(line: str, line_no: int) -> tuple[np.ndarray, np.ndarray]:
    """Line 2: box corners x0 y0 z0 x1 y1 z1 (mm) -> (lower, upper) in m."""
    tokens = line.split()
    if len(tokens) != 6:
        raise InputError(f"box corners (line {line_no})", line.strip(),
                         f"expected 6 numbers x0 y0 z0 x1 y1 z1 (mm), got {len(tokens)}")
    values = np.array([parse_number(t, "box corner", line_no) for t in tokens]) * MM
    lower, upper = values[:3], values[3:]
    if (upper <= lower).any():
        raise InputError(f"box corners (line {line_no})", line.strip(), "need x1 > x0, y1 > y0, z1 > z0")
    return lower, upper


def _parse_particle(line: str, line_no: int) -> tuple[int, str, np.ndarray]:
    """One particle line -> (dp3D material number, label, [x, y, z, r, T_C, ux, uy, uz] in file units)."""
    tokens = line.split()
    if len(tokens) != N_COORDINATE_COLUMNS:
        raise InputError(f"particle line {line_no}", line.strip(),
                         f"expected {N_COORDINATE_COLUMNS} columns (mat type x y z radius Temp ux uy uz), "
                         f"got {len(tokens)}")
    number = parse_int(tokens[0], "material number", line_no)
    names = ("x", "y", "z", "radius", "temperature", "ux", "uy", "uz")
    values = np.array([parse_number(t, name, line_no) for t, name in zip(tokens[2:], names)])
    return number, tokens[1], values


def _material_names(numbers: np.ndarray, indices: np.ndarray, labels: Sequence[str]) -> tuple[str, ...]:
    """One name per material index from the labels; a material with two labels is an error."""
    names: dict[int, str] = {}
    for k, (index, label) in enumerate(zip(indices.tolist(), labels)):
        name = material_name_from_label(label.rstrip(TAG_MARK))
        if names.setdefault(index, name) != name:
            raise InputError(f"label of particle {k} (material {int(numbers[k])})", label,
                             f"material already labelled {names[index]!r}")
    n_materials = max(names) + 1
    return tuple(names.get(m, f"dp3D_material_{m + 1}") for m in range(n_materials))


def parse_coordinates(text: str, material_map: Mapping[int, int] | None = None,
                      max_overlap_fraction: float = DEFAULT_MAX_OVERLAP_FRACTION,
                      source: str = "<text>") -> CoordinateTable:
    """Parse the text of a dp3D coordinate file (see module docstring) into a :class:`CoordinateTable`."""
    lines = text.splitlines()
    if len(lines) < 4:
        raise InputError(f"coordinate file {source}", len(lines), "needs 3 header lines and particle lines")
    header = _parse_header(lines[0], 1)
    lower, upper = _parse_box(lines[1], 2)
    n = header["particles"]
    body = [(k + 1, line) for k, line in enumerate(lines) if k >= 3 and line.strip()]
    particle_lines = [(no, line) for no, line in body if not line.strip().startswith(TRAILER_PREFIXES)]
    if len(particle_lines) != n:
        raise InputError(f"particles (line 1 of {source})", n,
                         f"header count differs from the {len(particle_lines)} particle lines in the file")
    parsed = [_parse_particle(line, no) for no, line in particle_lines]
    numbers = np.array([p[0] for p in parsed])
    labels = tuple(p[1] for p in parsed)
    table = np.stack([p[2] for p in parsed])
    indices = np.array([map_material(int(k), material_map, "material number", no)
                        for k, (no, _) in zip(numbers, particle_lines)])
    packing = Packing(positions_m=table[:, 0:3] * MM - lower, radii_m=table[:, 3] * MM,
                      cell_m=np.diag(upper - lower), materials=indices,
                      material_names=_material_names(numbers, indices, labels))
    mean_radius_m = header["mean_radius"] * MM
    if not np.isclose(packing.radii_m.mean(), mean_radius_m, rtol=1e-6, atol=0.0):
        raise InputError(f"mean_radius (line 1 of {source})", header["mean_radius"],
                         f"differs from the mean of the radius column, {packing.radii_m.mean() / MM!r} mm")
    packing.validate(max_overlap_fraction)
    return CoordinateTable(packing=packing, temperatures_K=table[:, 4] + CELSIUS_ZERO_K,
                           velocities_m_s=table[:, 5:8] * MM, labels=labels,
                           tagged=np.array([label.endswith(TAG_MARK) for label in labels]), box_origin_m=lower,
                           mean_radius_m=mean_radius_m)


def read_coordinate_table(path, material_map: Mapping[int, int] | None = None,
                          max_overlap_fraction: float = DEFAULT_MAX_OVERLAP_FRACTION) -> CoordinateTable:
    """Read a dp3D coordinate file with its temperature and velocity columns (SI)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("coordinate file", str(path), "file not found")
    return parse_coordinates(path.read_text(), material_map, max_overlap_fraction, source=str(path))


def read_coordinates(path, material_map: Mapping[int, int] | None = None,
                     max_overlap_fraction: float = DEFAULT_MAX_OVERLAP_FRACTION) -> Packing:
    """Read a dp3D coordinate file (mm) as a validated :class:`Packing` (m), cell starting at the origin.

    Args:
      path: the coordinate file.
      material_map: dp3D material number -> 0-based material index; default k -> k - 1.
      max_overlap_fraction: passed to :meth:`Packing.validate`.
    """
    return read_coordinate_table(path, material_map, max_overlap_fraction).packing


def format_coordinates(packing: Packing, temperature_C: float = 0.0) -> str:
    """Text of a dp3D coordinate file for ``packing`` (mm, box from the origin, velocities 0).

    The cell must be orthorhombic (dp3D boxes are). Material index m is written as dp3D material
    m + 1 with label ``material_names[m].lower()``; all particles get ``temperature_C`` (°C).
    """
    packing.validate()
    cell = packing.cell_m
    if not np.array_equal(cell, np.diag(np.diag(cell))):
        raise InputError("cell_m", cell.tolist(), "dp3D coordinate files need an orthorhombic (diagonal) cell")
    if not math.isfinite(temperature_C) or temperature_C <= -CELSIUS_ZERO_K:
        raise InputError("temperature_C", temperature_C, "must be a finite temperature above -273.15 °C")
    labels = [name.lower() for name in packing.material_names]
    if any(not label or len(label.split()) != 1 for label in labels):
        raise InputError("material_names", packing.material_names, "labels must be single words")
    radii_mm = packing.radii_m / MM
    out = [f"particles: {packing.n:8d} objects: {0:8d} bonded_contacts: {0:10d}  "
           f"mean_radius: {radii_mm.mean():.12E}",
           " ".join(f"{v:.12E}" for v in np.concatenate([np.zeros(3), np.diag(cell) / MM])),
           COORDINATE_TITLES]
    for m, x, r in zip(packing.materials.tolist(), packing.positions_m / MM, radii_mm):
        out.append(f"{m + 1:d}  {labels[m]:<4s} " + " ".join(f"{v:.12E}" for v in (*x, r))
                   + f" {temperature_C:.4E} {0.0:.4E} {0.0:.4E} {0.0:.4E}")
    out += ["  list of objects:", "   bonded contacts (i,j):         0", ""]
    return "\n".join(out)


def write_coordinates(path, packing: Packing, temperature_C: float = 0.0) -> None:
    """Write ``packing`` as a dp3D coordinate file (mm, %.12E), particle temperature ``temperature_C`` (°C)."""
    Path(path).write_text(format_coordinates(packing, temperature_C))


# ---------------------------------------------------------------------------------------------
# input files
# ---------------------------------------------------------------------------------------------

STRESS_KEYS = {"sigxx": "xx", "sigyy": "yy", "sigzz": "zz"}
STRAIN_RATE_KEYS = {"epsxdot": "xx", "epsydot": "yy", "epszdot": "zz"}
TERMINATION_KEYS = {("density", ">="): "density", ("time", ">="): "time", ("Temp", ">="): "temperature",
                    ("Temp", "<="): "temperature"}
NO_VALUE_WORDS = ("none", "end")

_DYNAMICS = "dp3D's mass-scaled explicit dynamics; the inertia-free viscous model has no use for it"
_OUTPUT = "dp3D output-writing cadence; the run file records its own outputs"
_PATTERNS = ("1x1y1z", "1x1y0z", "1x0y0z", "1x0y1z", "0x1y1z", "0x1y0z", "0x0y1z", "0x0y0z")
IGNORED_WORDS = {  # section kind -> (bare words accepted and ignored, reason)
    "friction model": (("Hertz_Mindlin", "Coulomb", "shear", "none"),
                       "dp3D contact friction law; the viscous model resists sliding by its tangential viscosity eta"),
    "adhesion model": (("DMT", "JKR", "none"), "adhesion law; in sintering mode the sintering force replaces it"),
    "writing coordinate files": (NO_VALUE_WORDS, _OUTPUT),
    "writing output files": (NO_VALUE_WORDS, _OUTPUT),
    "writing contact history files": (NO_VALUE_WORDS, _OUTPUT),
    "affine motion conditions": (_PATTERNS + ("none",), "initial affine velocity field of " + _DYNAMICS),
}
IGNORED_KEYS = {  # key -> reason (keys of every section; the section does not change the meaning)
    "E": "elastic modulus: " + _DYNAMICS,
    "poisson": "Poisson ratio: " + _DYNAMICS,
    "delta_c": "elastic contact parameter: " + _DYNAMICS,
    "fact_mult": "elastic contact factor: " + _DYNAMICS,
    "sigy": "yield stress of the plastic contact law, not used in sintering mode",
    "Mstrain": "plastic hardening parameter, not used in sintering mode",
    "Nvisco": "viscoplastic exponent, not used in sintering mode",
    "beta2": "plastic contact parameter, not used in sintering mode",
    "frict": "friction coefficient: the viscous model resists sliding by its tangential viscosity eta",
    "adhes": "work of adhesion: the sintering force replaces adhesion in sintering mode",
    "alpha": "Bouvard-Pan parameter, not used by the Parhami-McMeeking law",
    "correct_fact": "dp3D density correction factor for its mass scaling: " + _DYNAMICS,
    "upscale": "mass scaling: " + _DYNAMICS,
    "safe_dt": "time-step safety factor: " + _DYNAMICS,
    "damping": "numerical damping: " + _DYNAMICS,
    "fixed_dt": "fixed time step: " + _DYNAMICS,
    "max_dt": "maximum time step: " + _DYNAMICS,
    "random_seed": "random seed of dp3D's dynamics",
    "potential_contact": "dp3D contact-detection distance; the neighbour list sets its own",
    "aff_fact": "affine-motion factor: " + _DYNAMICS,
    "P_fact": "stress-controller gain: the cell strain rate is solved for exactly",
    "I_fact": "stress-controller gain: the cell strain rate is solved for exactly",
    "D_fact": "stress-controller gain: the cell strain rate is solved for exactly",
    "rigid_motion": "affine/rigid initial motion: " + _DYNAMICS,
}
SECTION_KINDS = (  # prefixes of section titles, longest first where one prefixes another
    "coordinate file", "mode key word", "general key words", "sintering model", "friction model",
    "adhesion model", "simulation termination", "writing coordinate files", "writing output files",
    "writing contact history files", "periodic conditions", "loading conditions", "temperatures",
    "elastic parameters", "plastic parameters", "friction parameters", "work of adhesion parameters",
    "sintering material", "surface energy parameters", "diffusion parameter", "dihedral angle",
    "atom vol", "alpha parameter", "density", "affine motion conditions", "numerical parameters",
)
PAIR_KEYS = {"gamma_s": "gamma_s_J_m2", "DeltabD0b": "delta_D0b_m3_s", "Qb": "Q_b_J_mol", "chi": "psi_rad"}
MATERIAL_KEYS = {"omega": "omega_m3", "ro": "density_kg_m3"}
PAIR_UNITS = {"gamma_s": 1.0, "DeltabD0b": 1.0, "Qb": KJ, "chi": math.pi / 180.0}
MATERIAL_UNITS = {"omega": 1.0, "ro": G_PER_MM3_TO_KG_PER_M3}

_TOKEN = re.compile(r"^(?P<key>[A-Za-z_][A-Za-z_0-9]*?)(?:\((?P<args>[^)]*)\))?(?P<op>>=|<=|=)(?P<value>.*)$")
_PERIODIC = re.compile(r"^([01])x([01])y([01])z$")


@dataclasses.dataclass(frozen=True)
class Line:
    """One value token of an input file with its line number (1-based) and section title."""

    text: str
    line_no: int
    section: str


@dataclasses.dataclass(frozen=True)
class Dp3dInput:
    """The sintering-relevant content of a dp3D input file, in SI units.

    Material indices are 0-based (dp3D material k is index k - 1 unless a material_map was given);
    pair dictionaries are keyed by (i, j) with i <= j. Load components are 'xx', 'yy', 'zz'.

    Attributes:
      source_path: the input file.
      coordinate_path: the coordinate file, resolved relative to the input file's folder.
      mode: 'sintering'.
      sintering_model: 'Parhami_Mc_Meeking'.
      rotations: False when the general key word ``no_rotation`` is given.
      periodic: periodicity along x, y, z.
      stress_Pa: prescribed macroscopic stress per component (Pa) [sigxx= ...].
      strain_rate_per_s: prescribed macroscopic strain rate per component (1/s) [epsxdot= ...].
      stages: temperature stages (T_init_K, T_final_K, duration_s); duration 0 with T_init == T_final
        is an isothermal hold with no time limit (last stage only).
      sintering_materials: 0-based indices of the materials listed as sintering.
      gamma_s_J_m2: surface energy per pair (J/m^2) [gamma_s(i,j)].
      delta_D0b_m3_s: delta_b D_0b per pair (m^3/s) [DeltabD0b(i,j)].
      Q_b_J_mol: activation energy per pair (J/mol) [Qb(i,j), kJ/mol in the file].
      psi_rad: dihedral angle per pair (rad) [chi(i,j), degrees in the file].
      omega_m3: atomic volume per material (m^3) [omega(i)].
      density_kg_m3: density per material (kg/m^3) [ro(i), g/mm^3 in the file].
      termination: stop conditions (quantity, op, value): quantity 'density' (relative, 1),
        'time' (s) or 'temperature' (K); op '>=' or '<='. Empty: no termination.
      ignored_keys: (key, reason) for every accepted key that plays no role in the viscous model.
    """

    source_path: Path
    coordinate_path: Path
    mode: str
    sintering_model: str
    rotations: bool
    periodic: tuple[bool, bool, bool]
    stress_Pa: dict[str, float]
    strain_rate_per_s: dict[str, float]
    stages: tuple[tuple[float, float, float], ...]
    sintering_materials: tuple[int, ...]
    gamma_s_J_m2: dict[tuple[int, int], float]
    delta_D0b_m3_s: dict[tuple[int, int], float]
    Q_b_J_mol: dict[tuple[int, int], float]
    psi_rad: dict[tuple[int, int], float]
    omega_m3: dict[int, float]
    density_kg_m3: dict[int, float]
    termination: tuple[tuple[str, str, float], ...]
    ignored_keys: tuple[tuple[str, str], ...]

    def material_indices(self) -> tuple[int, ...]:
        """The materials described: the sintering list, or else every material with like-pair values."""
        if self.sintering_materials:
            return self.sintering_materials
        return tuple(sorted({i for (i, j) in self.gamma_s_J_m2 if i == j}))

    def materials(self, names: Sequence[str] | None = None) -> list[Material]:
        """Handbook tuples of the materials of :meth:`material_indices`, from the like-pair values.

        Args:
          names: one name per material index (0-based); default: the labels of the coordinate file
            (which must then exist).
        """
        if names is None:
            names = read_coordinate_table(self.coordinate_path).packing.material_names
        out = []
        for m in self.material_indices():
            if m >= len(names):
                raise InputError("names", tuple(names), f"no name for material index {m}")
            out.append(Material(name=names[m], gamma_s=self._like("gamma_s", self.gamma_s_J_m2, m),
                                delta_D0b=self._like("DeltabD0b", self.delta_D0b_m3_s, m),
                                Q_b=self._like("Qb", self.Q_b_J_mol, m),
                                psi_deg=math.degrees(self._like("chi", self.psi_rad, m)),
                                omega=self._one("omega", self.omega_m3, m),
                                density_kg_m3=self._one("ro", self.density_kg_m3, m)))
        return out

    def unlike_pairs(self) -> dict[tuple[int, int], dict]:
        """{(a, b): values} of every unlike pair given in the file between materials of
        :meth:`material_indices` (a < b their positions there): gamma_s (J/m^2), delta_D0b (m^3/s),
        Q_b (J/mol), psi_deg, whichever the file gives (keyword arguments of params.pair_values)."""
        pos = {m: a for a, m in enumerate(self.material_indices())}
        out = {}
        for name, table, scale in (("gamma_s", self.gamma_s_J_m2, 1.0), ("delta_D0b", self.delta_D0b_m3_s, 1.0),
                                   ("Q_b", self.Q_b_J_mol, 1.0), ("psi_deg", self.psi_rad, 180.0 / math.pi)):
            for (i, j), v in table.items():
                if i != j and i in pos and j in pos:
                    a, b = sorted((pos[i], pos[j]))
                    out.setdefault((a, b), {})[name] = float(v) * scale
        return out

    @staticmethod
    def _like(key: str, table: Mapping[tuple[int, int], float], m: int) -> float:
        if (m, m) not in table:
            raise InputError(f"{key}({m + 1},{m + 1})", None, "missing from the input file")
        return table[(m, m)]

    @staticmethod
    def _one(key: str, table: Mapping[int, float], m: int) -> float:
        if m not in table:
            raise InputError(f"{key}({m + 1})", None, "missing from the input file")
        return table[m]

    def schedule(self, default_hold_s: float) -> Schedule:
        """The temperature schedule (s, K); an unlimited isothermal stage holds ``default_hold_s`` (s)."""
        return stages_to_schedule(self.stages, default_hold_s)


def stages_to_schedule(stages: Sequence[tuple[float, float, float]], default_hold_s: float) -> Schedule:
    """Breakpoints of consecutive stages (T_init_K, T_final_K, duration_s); duration 0 = hold default_hold_s."""
    if not stages:
        raise InputError("temperature stages", list(stages), "the input file gives no temperature stage")
    if not (math.isfinite(default_hold_s) and default_hold_s > 0):
        raise InputError("default_hold_s", default_hold_s, "must be > 0 s")
    times, temps = [0.0], [stages[0][0]]
    for k, (T0, T1, duration) in enumerate(stages):
        if T0 != temps[-1]:
            raise InputError(f"stage {k + 1} T_init_K", T0,
                             f"differs from the temperature reached before it, {temps[-1]!r} K")
        times.append(times[-1] + (duration if duration > 0 else default_hold_s))
        temps.append(T1)
    return Schedule(np.array(times), np.array(temps))


def split_sections(text: str) -> list[tuple[str, int, list[Line]]]:
    """Sections of an input file as (title, title line number, value tokens); empty sections dropped.

    The title is the first comment line ending in ':' (without '#' and ':'); tokens are the
    whitespace-separated words of the non-comment lines.
    """
    sections, title, title_no, tokens = [], None, 0, []

    def close():
        if tokens and title is None:
            raise InputError(f"line {tokens[0].line_no}", tokens[0].text, "value before any section title")
        if title is not None:
            sections.append((title, title_no, list(tokens)))

    for no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line.startswith("____"):
            close()
            title, title_no, tokens = None, 0, []
        elif line.startswith("#"):
            comment = line.strip("#").strip()
            if title is None and comment.endswith(":"):
                title, title_no = comment[:-1].strip(), no
        elif line:
            tokens.extend(Line(word, no, title or "") for word in line.split())
    close()
    return sections


def section_kind(title: str, line_no: int) -> str:
    """The known section kind whose name starts ``title``; InputError for an unknown section."""
    for kind in SECTION_KINDS:
        if title.startswith(kind):
            return kind
    raise InputError(f"section title (line {line_no})", title, "unknown dp3D input section, not supported")


def unsupported(token: Line, what: str) -> InputError:
    """InputError for a key, word, mode or model that jaxsinter does not support."""
    return InputError(f"{what} (line {token.line_no})", token.text,
                      f"not supported by jaxsinter (section '{token.section}')")


def split_key(token: Line) -> tuple[str, tuple[int, ...], str, str]:
    """'gamma_s(1,1)=0.17E+01' -> ('gamma_s', (1, 1), '=', '0.17E+01'); InputError if not key=value."""
    m = _TOKEN.match(token.text)
    if m is None:
        raise InputError(f"key (line {token.line_no})", token.text,
                         f"expected key=value in section '{token.section}'; not supported")
    args = m.group("args")
    numbers = tuple(parse_int(a.strip(), m.group("key"), token.line_no) for a in args.split(",")) if args else ()
    return m.group("key"), numbers, m.group("op"), m.group("value")


@dataclasses.dataclass
class _Builder:
    """Mutable accumulator filled section by section, frozen into :class:`Dp3dInput` at the end."""

    folder: Path
    material_map: Mapping[int, int] | None
    values: dict = dataclasses.field(default_factory=dict)
    stress: dict = dataclasses.field(default_factory=dict)
    strain_rate: dict = dataclasses.field(default_factory=dict)
    stages: list = dataclasses.field(default_factory=list)
    sintering: list = dataclasses.field(default_factory=list)
    pairs: dict = dataclasses.field(default_factory=lambda: {v: {} for v in PAIR_KEYS.values()})
    per_material: dict = dataclasses.field(default_factory=lambda: {v: {} for v in MATERIAL_KEYS.values()})
    termination: list = dataclasses.field(default_factory=list)
    ignored: list = dataclasses.field(default_factory=list)
    rotations: bool = True

    def once(self, name: str, value, token: Line):
        if name in self.values:
            raise InputError(f"{name} (line {token.line_no})", token.text, "given twice")
        self.values[name] = value

    def material(self, number: int, token: Line) -> int:
        return map_material(number, self.material_map, token.text, token.line_no)


def _single_word(tokens: list[Line], what: str) -> Line:
    if len(tokens) != 1:
        raise InputError(f"{what} (line {tokens[0].line_no})", " ".join(t.text for t in tokens),
                         "expected a single word")
    return tokens[0]


def _do_coordinate_file(b: _Builder, tokens: list[Line]) -> None:
    token = _single_word(tokens, "coordinate file")
    b.once("coordinate_path", (b.folder / token.text).resolve(), token)


def _do_mode(b: _Builder, tokens: list[Line]) -> None:
    token = _single_word(tokens, "mode")
    if token.text != "sintering":
        raise unsupported(token, "mode")
    b.once("mode", token.text, token)


def _do_general(b: _Builder, tokens: list[Line]) -> None:
    for token in tokens:
        if token.text == "no_rotation":
            b.rotations = False
        elif token.text != "none":
            raise unsupported(token, "general key word")


def _do_sintering_model(b: _Builder, tokens: list[Line]) -> None:
    token = _single_word(tokens, "sintering model")
    if token.text != "Parhami_Mc_Meeking":
        raise unsupported(token, "sintering model")
    b.once("sintering_model", token.text, token)


def _do_ignored(b: _Builder, tokens: list[Line], kind: str) -> None:
    """Sections that play no role: bare words from IGNORED_WORDS[kind] or keys of IGNORED_KEYS."""
    words, reason = IGNORED_WORDS.get(kind, ((), ""))
    for token in tokens:
        if token.text in words:
            b.ignored.append((f"{kind}: {token.text}", reason))
        elif kind.startswith("writing") and _TOKEN.match(token.text):
            b.ignored.append((f"{kind}: {token.text}", _OUTPUT))
        else:
            key = split_key(token)[0] if "=" in token.text else token.text
            if key not in IGNORED_KEYS:
                raise unsupported(token, "key")
            b.ignored.append((token.text.split("=")[0], IGNORED_KEYS[key]))


def _do_termination(b: _Builder, tokens: list[Line]) -> None:
    for token in tokens:
        if token.text in NO_VALUE_WORDS:
            continue
        key, args, op, value = split_key(token)
        if args or (key, op) not in TERMINATION_KEYS:
            raise unsupported(token, "termination")
        quantity = TERMINATION_KEYS[(key, op)]
        x = parse_number(value, key + op, token.line_no)
        if quantity == "temperature":
            x += CELSIUS_ZERO_K
        b.termination.append((quantity, op, x))


def _do_periodic(b: _Builder, tokens: list[Line]) -> None:
    token = _single_word(tokens, "periodic conditions")
    m = _PERIODIC.match(token.text)
    if m is None:
        raise unsupported(token, "periodic conditions")
    b.once("periodic", tuple(c == "1" for c in m.groups()), token)


def _do_loading(b: _Builder, tokens: list[Line]) -> None:
    for token in tokens:
        key, args, op, value = split_key(token)
        if args or op != "=" or key not in {**STRESS_KEYS, **STRAIN_RATE_KEYS}:
            raise unsupported(token, "loading condition")
        table, comp = (b.stress, STRESS_KEYS[key]) if key in STRESS_KEYS else (b.strain_rate, STRAIN_RATE_KEYS[key])
        if comp in b.stress or comp in b.strain_rate:
            raise InputError(f"{key} (line {token.line_no})", token.text,
                             f"component {comp} already has a prescribed stress or strain rate")
        table[comp] = parse_number(value, key, token.line_no)


def _do_stage(b: _Builder, tokens: list[Line], title: str, title_no: int) -> None:
    if [t.text for t in tokens] == ["none"]:
        return
    got = {}
    for token in tokens:
        key, args, op, value = split_key(token)
        if args or op != "=" or key not in ("T_init", "T_final", "time"):
            raise unsupported(token, "temperature stage key")
        if key in got:
            raise InputError(f"{key} (line {token.line_no})", token.text, "given twice in this stage")
        got[key] = parse_number(value, key, token.line_no)
    missing = [k for k in ("T_init", "T_final", "time") if k not in got]
    if missing:
        raise InputError(f"{title} (line {title_no})", missing, "stage misses these keys")
    T0 = check_kelvin(f"T_init (stage at line {title_no})", got["T_init"] + CELSIUS_ZERO_K)
    T1 = check_kelvin(f"T_final (stage at line {title_no})", got["T_final"] + CELSIUS_ZERO_K)
    if got["time"] < 0 or (got["time"] == 0 and T0 != T1):
        raise InputError(f"time (stage at line {title_no})", got["time"],
                         "must be > 0 s, or 0 for an isothermal stage (T_init == T_final) without limit")
    if b.stages and b.stages[-1][2] == 0:
        raise InputError(f"{title} (line {title_no})", title,
                         "follows a stage without time limit (time=0), so it would never start")
    b.stages.append((T0, T1, got["time"]))


def _do_sintering_materials(b: _Builder, tokens: list[Line]) -> None:
    for token in tokens:
        b.sintering.append(b.material(parse_int(token.text, "sintering material", token.line_no), token))


def _do_values(b: _Builder, tokens: list[Line]) -> None:
    """Per-pair and per-material values (gamma_s, DeltabD0b, Qb, chi, omega, ro) and ignored keys."""
    for token in tokens:
        key, args, op, value = split_key(token)
        if key in IGNORED_KEYS and op == "=":
            b.ignored.append((token.text.split("=")[0], IGNORED_KEYS[key]))
            continue
        if op != "=" or key not in {**PAIR_KEYS, **MATERIAL_KEYS}:
            raise unsupported(token, "key")
        x = parse_number(value, token.text.split("=")[0], token.line_no)
        if key in PAIR_KEYS:
            if len(args) != 2:
                raise InputError(f"{key} (line {token.line_no})", token.text, "needs a material pair (i,j)")
            i, j = sorted(b.material(a, token) for a in args)
            table, index, x = b.pairs[PAIR_KEYS[key]], (i, j), x * PAIR_UNITS[key]
        else:
            if len(args) != 1:
                raise InputError(f"{key} (line {token.line_no})", token.text, "needs one material number (i)")
            table, index, x = b.per_material[MATERIAL_KEYS[key]], b.material(args[0], token), x * MATERIAL_UNITS[key]
        if index in table:
            raise InputError(f"{token.text.split('=')[0]} (line {token.line_no})", token.text, "given twice")
        table[index] = x


_IGNORED_SECTIONS = ("friction model", "adhesion model", "writing coordinate files", "writing output files",
                     "writing contact history files", "elastic parameters", "plastic parameters",
                     "friction parameters", "work of adhesion parameters", "alpha parameter",
                     "affine motion conditions", "numerical parameters")
_VALUE_SECTIONS = ("surface energy parameters", "diffusion parameter", "dihedral angle", "atom vol", "density")


def _apply_section(b: _Builder, kind: str, title: str, title_no: int, tokens: list[Line]) -> None:
    simple = {"coordinate file": _do_coordinate_file, "mode key word": _do_mode,
              "general key words": _do_general, "sintering model": _do_sintering_model,
              "simulation termination": _do_termination, "periodic conditions": _do_periodic,
              "loading conditions": _do_loading, "sintering material": _do_sintering_materials}
    if kind in simple:
        simple[kind](b, tokens)
    elif kind == "temperatures":
        _do_stage(b, tokens, title, title_no)
    elif kind in _IGNORED_SECTIONS:
        _do_ignored(b, tokens, kind)
    elif kind in _VALUE_SECTIONS:
        _do_values(b, tokens)
    else:  # pragma: no cover - SECTION_KINDS and the tables above list the same kinds
        raise InputError(f"section (line {title_no})", title, "no handler")


def parse_input(text: str, folder: Path, material_map: Mapping[int, int] | None = None,
                source_path: Path = Path("<text>")) -> Dp3dInput:
    """Parse the text of a dp3D input file; the coordinate file name is resolved against ``folder``."""
    b = _Builder(folder=Path(folder), material_map=material_map)
    for title, title_no, tokens in split_sections(text):
        if tokens:
            _apply_section(b, section_kind(title, title_no), title, title_no, tokens)
    for name in ("coordinate_path", "mode", "sintering_model", "periodic"):
        if name not in b.values:
            raise InputError(name, None, f"missing from the input file {source_path}")
    return Dp3dInput(source_path=source_path, coordinate_path=b.values["coordinate_path"],
                     mode=b.values["mode"], sintering_model=b.values["sintering_model"], rotations=b.rotations,
                     periodic=b.values["periodic"], stress_Pa=dict(b.stress), strain_rate_per_s=dict(b.strain_rate),
                     stages=tuple(b.stages), sintering_materials=tuple(b.sintering),
                     gamma_s_J_m2=b.pairs["gamma_s_J_m2"], delta_D0b_m3_s=b.pairs["delta_D0b_m3_s"],
                     Q_b_J_mol=b.pairs["Q_b_J_mol"], psi_rad=b.pairs["psi_rad"], omega_m3=b.per_material["omega_m3"],
                     density_kg_m3=b.per_material["density_kg_m3"], termination=tuple(b.termination),
                     ignored_keys=tuple(b.ignored))


def read_input(path, material_map: Mapping[int, int] | None = None) -> Dp3dInput:
    """Read a dp3D sintering input file (``input_dp3D``) into a :class:`Dp3dInput` (SI units).

    Args:
      path: the input file.
      material_map: dp3D material number -> 0-based index; default k -> k - 1.
    """
    path = Path(path)
    if not path.is_file():
        raise InputError("input file", str(path), "file not found")
    return parse_input(path.read_text(), path.resolve().parent, material_map, source_path=path)
