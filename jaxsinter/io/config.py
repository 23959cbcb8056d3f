"""TOML configuration of a simulation run (units in every key name; converted to SI here).

Example (every table and key; unknown keys are errors)::

    [packing]                       # exactly one source
    dp3d = "p400p6365R6p75"         # dp3D coordinate file (relative to the config's folder)
    # file = "PACK.h5"              # packing written by `jaxsinter pack`
    # csv = "particles.csv"         # x,y,z,r in um; with cell_um = [Lx, Ly, Lz]

    [[materials]]                   # one table per material, in the packing's material order
    preset = "Cu"                   # Cu, Ni or Al2O3 (docs/physics.md §1.1), or give every value:
    # name = "Cu"; gamma_s_J_m2 = 1.72; delta_D0b_m3_s = 5.12e-15; Q_b_kJ_mol = 105.0
    # psi_deg = 146.0; omega_m3 = 1.18e-29; density_kg_m3 = 8706.0

    [model]
    T_ref_K = 1373.15               # reference temperature of the centred Arrhenius law
    eta = 0.01                      # tangential viscosity factor

    [schedule]
    T_start_K = 1373.15
    segments = [{hold_s = 3600.0}]  # or {ramp_K_per_min = 10.0, to_K = 1323.15}

    [cell]
    mode = "free"                   # or "constrained_layer" (with normal = "z")

    [stop]
    density = 0.90                  # and/or time_s = 3600.0

    [numerics]
    rotations = true
    neck_bending = true             # neck bending/twisting moments (act only with rotations; engine.StepOptions)
    max_delta_fraction = 0.03
    cg_tol = 1e-8
    chunk_steps = 200
    frame_every_chunks = 5          # trajectory frames (and resume points) every k chunks
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

from ..core import params as P
from ..core.engine import StepOptions
from ..errors import InputError
from ..core.particles import Packing
from ..core.schedule import Schedule, check_kelvin, from_segments
from ..run.control import CellControl, StopCondition
from .toml import check_keys, parse_toml

PRESETS = {"Cu": P.COPPER, "Ni": P.NICKEL, "Al2O3": P.ALUMINA}

_TABLES = {
    "packing": {"dp3d", "file", "csv", "cell_um"},
    "model": {"T_ref_K", "eta"},
    "schedule": {"T_start_K", "segments"},
    "cell": {"mode", "normal"},
    "stop": {"density", "time_s", "max_steps"},
    "numerics": {"rotations", "neck_bending", "max_delta_fraction", "cg_tol", "chunk_steps", "frame_every_chunks",
                 "delta_floor_fraction", "regularisation"},
}
_MATERIAL_KEYS = {"preset", "name", "gamma_s_J_m2", "delta_D0b_m3_s", "Q_b_kJ_mol", "psi_deg", "omega_m3",
                  "density_kg_m3"}


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """A validated run: every field in SI units."""

    packing: Packing
    params: P.SinterParams
    schedule: Schedule
    cell: CellControl
    stop: StopCondition
    options: StepOptions
    frame_every_chunks: int
    raw: dict


def _material(m: dict, k: int) -> P.Material:
    check_keys(m, _MATERIAL_KEYS, f"materials[{k}]")
    if "preset" in m:
        if m["preset"] not in PRESETS:
            raise InputError(f"materials[{k}].preset", m["preset"], f"unknown preset; use one of {sorted(PRESETS)}")
        base = PRESETS[m["preset"]]
    else:
        base = None
    vals = {}
    for key, field, scale in (("gamma_s_J_m2", "gamma_s", 1.0), ("delta_D0b_m3_s", "delta_D0b", 1.0),
                              ("Q_b_kJ_mol", "Q_b", 1e3), ("psi_deg", "psi_deg", 1.0), ("omega_m3", "omega", 1.0),
                              ("density_kg_m3", "density_kg_m3", 1.0)):
        if key in m:
            v = float(m[key])
            if not v > 0:
                raise InputError(f"materials[{k}].{key}", m[key], "must be > 0")
            vals[field] = v * scale
        elif base is not None:
            vals[field] = getattr(base, field)
        elif field != "density_kg_m3":
            raise InputError(f"materials[{k}].{key}", None, "missing (give it or a preset)")
        else:
            vals[field] = 0.0
    return P.Material(m.get("name", base.name if base else f"material{k}"), vals["gamma_s"], vals["delta_D0b"],
                      vals["Q_b"], vals["psi_deg"], vals["omega"], vals["density_kg_m3"])


def load_packing(table: dict, folder: Path) -> Packing:
    sources = [k for k in ("dp3d", "file", "csv") if k in table]
    if len(sources) != 1:
        raise InputError("packing", sorted(table), "give exactly one of dp3d, file, csv")
    src = sources[0]
    path = (folder / table[src]).resolve()
    if not path.exists():
        raise InputError(f"packing.{src}", str(path), "file not found")
    if src == "dp3d":
        from .dp3d import read_coordinates
        return read_coordinates(path)
    if src == "file":
        from .packing_file import load_packing as _load
        return _load(path).validate()
    from ..packing.generate import read_particle_csv
    return read_particle_csv(path, cell_um=table.get("cell_um"))


def parse_run_config(text: str, folder: Path = Path(".")) -> RunConfig:
    """Parse and validate a TOML run configuration (see module docstring)."""
    raw = parse_toml(text)
    for k in raw:
        if k not in _TABLES and k != "materials":
            raise InputError(k, raw[k], f"unknown table; allowed: {sorted(list(_TABLES) + ['materials'])}")
    for k, allowed in _TABLES.items():
        check_keys(raw.get(k, {}), allowed, k)
    if "packing" not in raw:
        raise InputError("packing", None, "missing table [packing]")
    packing = load_packing(raw["packing"], folder)
    mats = raw.get("materials")
    if not mats:
        raise InputError("materials", mats, "give one [[materials]] table per material")
    materials = [_material(m, k) for k, m in enumerate(mats)]
    if len(materials) < int(packing.materials.max()) + 1:
        raise InputError("materials", len(materials), f"the packing uses {int(packing.materials.max()) + 1} materials")
    model = raw.get("model", {})
    sched = raw.get("schedule")
    if not sched:
        raise InputError("schedule", sched, "missing table [schedule]")
    if "T_start_K" not in sched:
        raise InputError("schedule.T_start_K", None, "missing")
    schedule = from_segments(sched["T_start_K"], sched.get("segments", []))
    T_ref = check_kelvin("model.T_ref_K", model.get("T_ref_K", float(schedule.temperatures_K.max())))
    eta = float(model.get("eta", 0.01))
    params = P.params_from_materials(materials, T_ref_K=T_ref, eta=eta)
    cell_t = raw.get("cell", {"mode": "free"})
    mode = cell_t.get("mode", "free")
    if mode == "free":
        cell = CellControl.free()
    elif mode == "constrained_layer":
        normal = cell_t.get("normal", "z")
        if normal not in ("x", "y", "z"):
            raise InputError("cell.normal", normal, "must be x, y or z")
        cell = CellControl.constrained_layer(normal)
    else:
        raise InputError("cell.mode", mode, "must be 'free' or 'constrained_layer'")
    st = raw.get("stop", {})
    stop = StopCondition(density=st.get("density"), time_s=st.get("time_s"),
                         max_steps=int(st.get("max_steps", 200_000)))
    stop.t_end(schedule)  # validates
    num = raw.get("numerics", {})
    defaults = StepOptions()
    options = StepOptions(
        rotations=bool(num.get("rotations", defaults.rotations)),
        neck_bending=bool(num.get("neck_bending", defaults.neck_bending)),
        max_delta_fraction=float(num.get("max_delta_fraction", defaults.max_delta_fraction)),
        delta_floor_fraction=float(num.get("delta_floor_fraction", defaults.delta_floor_fraction)),
        cg_tol=float(num.get("cg_tol", defaults.cg_tol)),
        regularisation=float(num.get("regularisation", defaults.regularisation)),
        chunk_steps=int(num.get("chunk_steps", defaults.chunk_steps)),
    )
    if num.get("neck_bending") is True and not options.rotations:
        raise InputError("numerics.neck_bending", True, "neck moments act on the spins: needs numerics.rotations = true")
    if not 0 < options.max_delta_fraction <= 0.2:
        raise InputError("numerics.max_delta_fraction", options.max_delta_fraction, "must be in (0, 0.2]")
    return RunConfig(packing, params, schedule, cell, stop, options, int(num.get("frame_every_chunks", 5)), raw)


def load_run_config(path) -> RunConfig:
    path = Path(path)
    if not path.exists():
        raise InputError("config", str(path), "file not found")
    return parse_run_config(path.read_text(), path.parent)


def run_config_from_dp3d(input_path, until: str | None = None, default_hold_s: float = 1e6) -> RunConfig:
    """A run configuration from a dp3D sintering input file (dp3d.read_input)."""
    from .dp3d import read_coordinates, read_input

    inp = read_input(input_path)
    packing = read_coordinates(inp.coordinate_path)
    schedule = inp.schedule(default_hold_s)
    materials = inp.materials()
    params = P.params_from_materials(materials, T_ref_K=float(schedule.temperatures_K.max()), eta=0.01)
    ctrl, stress, rate = [], [], []
    for comp in ("xx", "yy", "zz", "yz", "xz", "xy"):
        if comp in inp.strain_rate_per_s:
            ctrl.append(False); stress.append(0.0); rate.append(float(inp.strain_rate_per_s[comp]))
        else:
            ctrl.append(True); stress.append(float(inp.stress_Pa.get(comp, 0.0))); rate.append(0.0)
    cell = CellControl(tuple(ctrl), tuple(stress), tuple(rate))
    terms = list(inp.termination)
    if until:
        terms.append(parse_until(until))
    density = next((v for q, op, v in terms if q == "density" and op == ">="), None)
    time_s = next((v for q, op, v in terms if q == "time" and op == ">="), None)
    unsupported = [(q, op, v) for q, op, v in terms if (q, op) not in (("density", ">="), ("time", ">="))]
    if unsupported:
        raise InputError("termination", unsupported, "only density>= and time>= are supported")
    if density is None and time_s is None:
        raise InputError("termination", terms, "the input has no termination; pass --until \"density>=0.90\"")
    stop = StopCondition(density=density, time_s=time_s)
    options = StepOptions(rotations=inp.rotations)
    raw = {"dp3d_input": str(Path(input_path).resolve()), "until": until}
    return RunConfig(packing, params, schedule, cell, stop, options, 5, raw)


def parse_until(text: str):
    """'density>=0.90' or 'time>=3600' -> (quantity, '>=', value)."""
    t = text.replace(" ", "")
    if ">=" not in t:
        raise InputError("--until", text, "use 'density>=VALUE' or 'time>=SECONDS'")
    q, v = t.split(">=", 1)
    if q not in ("density", "time"):
        raise InputError("--until", text, "quantity must be density or time")
    try:
        val = float(v)
    except ValueError as e:
        raise InputError("--until", text, "value is not a number") from e
    return (q, ">=", val)
