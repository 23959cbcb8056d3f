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
    # delta_ref_m6_J_s = 2.4e-28    # Delta_b at [model] T_ref_K, instead of delta_D0b_m3_s
    # calibration = "RESULT.json"   # Delta_ref and Q_b of `fitting calibrate` (mapped to this run's
                                    # T_ref_K by the centred Arrhenius law); instead of both

    [[pairs]]                       # optional: an unlike pair's own values (default: means, §1.1)
    materials = [0, 1]              # material indices (or names) of the pair
    # gamma_s_J_m2, delta_D0b_m3_s or delta_ref_m6_J_s, Q_b_kJ_mol, psi_deg: any of them

    [model]
    T_ref_K = 1373.15               # reference temperature of the centred Arrhenius law
    eta = 0.01                      # tangential viscosity factor
    # grain_growth_k_ref_per_s = 4e-4  # optional coarsening G^3 - G0^3 = k_g(T) t G0^3 (docs/physics.md 7.2):
    # grain_growth_Q_g_kJ_mol = 200.0  #   k_g at T_ref (1/s) and its activation energy; both or neither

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
    # integrator = "heun"           # default "euler"; "heun": two solves per step, second order,
                                    # steps up to 0.8 (engine.StepOptions, core/integrators.py)
    cg_tol = 1e-8
    chunk_steps = 200
    frame_every_chunks = 5          # trajectory frames (and resume points) every k chunks
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..core import params as P
from ..core.engine import StepOptions
from ..core.integrators import INTEGRATORS, MAX_DELTA_FRACTION
from ..core.grain_growth import make_grain_growth
from ..errors import InputError
from ..core.particles import Packing
from ..core.schedule import Schedule, check_kelvin, from_segments
from ..run.control import CellControl, StopCondition
from .toml import check_keys, parse_toml

PRESETS = {"Cu": P.COPPER, "Ni": P.NICKEL, "Al2O3": P.ALUMINA}

_TABLES = {
    "packing": {"dp3d", "file", "csv", "cell_um"},
    "model": {"T_ref_K", "eta", "grain_growth_k_ref_per_s", "grain_growth_Q_g_kJ_mol"},
    "schedule": {"T_start_K", "segments"},
    "cell": {"mode", "normal"},
    "stop": {"density", "time_s", "max_steps"},
    "numerics": {"rotations", "neck_bending", "max_delta_fraction", "cg_tol", "chunk_steps", "frame_every_chunks",
                 "delta_floor_fraction", "regularisation", "integrator"},
}
_MATERIAL_KEYS = {"preset", "name", "gamma_s_J_m2", "delta_D0b_m3_s", "Q_b_kJ_mol", "psi_deg", "omega_m3",
                  "density_kg_m3", "delta_ref_m6_J_s", "calibration"}
_PAIR_KEYS = {"materials", "gamma_s_J_m2", "delta_D0b_m3_s", "delta_ref_m6_J_s", "Q_b_kJ_mol", "psi_deg"}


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


def _material(m: dict, k: int, T_ref_K: float, folder: Path) -> P.Material:
    check_keys(m, _MATERIAL_KEYS, f"materials[{k}]")
    if "preset" in m:
        if m["preset"] not in PRESETS:
            raise InputError(f"materials[{k}].preset", m["preset"], f"unknown preset; use one of {sorted(PRESETS)}")
        base = PRESETS[m["preset"]]
    else:
        base = None
    m = dict(m)
    sources = [s for s in ("delta_D0b_m3_s", "delta_ref_m6_J_s", "calibration") if s in m]
    if len(sources) > 1 or ("calibration" in m and "Q_b_kJ_mol" in m):
        raise InputError(f"materials[{k}]", sources + ["Q_b_kJ_mol"] * ("Q_b_kJ_mol" in m and "calibration" in m),
                         "give one of delta_D0b_m3_s, delta_ref_m6_J_s or calibration (which also sets Q_b)")
    delta_ref = m.pop("delta_ref_m6_J_s", None)
    if "calibration" in m:
        delta_ref, Q_b = calibrated_delta_ref(folder / m.pop("calibration"), T_ref_K, f"materials[{k}].calibration")
        m["Q_b_kJ_mol"] = Q_b / 1e3
    vals = {}
    for key, field, scale in (("gamma_s_J_m2", "gamma_s", 1.0), ("delta_D0b_m3_s", "delta_D0b", 1.0),
                              ("Q_b_kJ_mol", "Q_b", 1e3), ("psi_deg", "psi_deg", 1.0), ("omega_m3", "omega", 1.0),
                              ("density_kg_m3", "density_kg_m3", 1.0)):
        if field == "delta_D0b" and delta_ref is not None:
            continue  # from Delta_ref once Q_b and omega are known (below)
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
    if delta_ref is not None:
        if not float(delta_ref) > 0:
            raise InputError(f"materials[{k}].delta_ref_m6_J_s", delta_ref, "must be > 0")
        vals["delta_D0b"] = P.delta_D0b_for(float(delta_ref), T_ref_K, vals["Q_b"], vals["omega"])
    return P.Material(m.get("name", base.name if base else f"material{k}"), vals["gamma_s"], vals["delta_D0b"],
                      vals["Q_b"], vals["psi_deg"], vals["omega"], vals["density_kg_m3"])


def calibrated_delta_ref(path: Path, T_ref_K: float, field: str = "calibration") -> tuple[float, float]:
    """(Delta_b at T_ref_K (m^6 J^-1 s^-1), Q_b (J/mol)) of a ``fitting calibrate`` RESULT.json: its
    fitted (or fixed) ln Delta_ref at its own T_ref_K, carried to T_ref_K by the centred Arrhenius law."""
    import json

    if not path.is_file():
        raise InputError(field, str(path), "file not found")
    try:
        res = json.loads(path.read_text())
        fitted = {n: v["value"] for n, v in res.get("parameters", {}).items() if isinstance(v, dict) and "value" in v}
        values = {**res.get("fixed", {}), **fitted}
        log_delta, Q_b, T_cal = float(values["log_delta_ref"]), float(values["Q_b"]), float(res["T_ref_K"])
    except (ValueError, KeyError, TypeError, AttributeError) as e:
        raise InputError(field, str(path), f"not a RESULT.json of `fitting calibrate` (no {e})") from None
    return float(np.exp(P.log_delta_b_centred(T_ref_K, log_delta, Q_b, T_cal))), Q_b


def _pair_overrides(tables, materials, T_ref_K: float) -> dict:
    """pair_overrides of the [[pairs]] tables (each names two materials by index or name)."""
    names = [mt.name for mt in materials]
    out = {}
    for n, tb in enumerate(tables or []):
        where = f"pairs[{n}]"
        check_keys(tb, _PAIR_KEYS, where)
        ij = tb.get("materials")
        if not (isinstance(ij, list) and len(ij) == 2):
            raise InputError(f"{where}.materials", ij, "give the pair's two materials, e.g. [0, 1] or [\"Cu\", \"Ni\"]")
        idx = []
        for x in ij:
            i = names.index(x) if isinstance(x, str) and x in names else x
            if not (isinstance(i, int) and 0 <= i < len(materials)):
                raise InputError(f"{where}.materials", ij, f"not a material index or name of {names}")
            idx.append(i)
        i, j = idx
        if i == j:
            raise InputError(f"{where}.materials", ij, "an unlike pair: give like-pair values in [[materials]]")
        scale = {"gamma_s_J_m2": ("gamma_s", 1.0), "delta_D0b_m3_s": ("delta_D0b", 1.0),
                 "delta_ref_m6_J_s": ("delta_ref", 1.0), "Q_b_kJ_mol": ("Q_b", 1e3), "psi_deg": ("psi_deg", 1.0)}
        vals = {scale[k][0]: float(v) * scale[k][1] for k, v in tb.items() if k in scale}
        out[(min(i, j), max(i, j))] = P.pair_values(materials, i, j, T_ref_K, field=where, **vals)
    return out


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


def _grain_growth(model: dict):
    """[model] grain_growth_k_ref_per_s (1/s at T_ref) and grain_growth_Q_g_kJ_mol: both or neither."""
    keys = ("grain_growth_k_ref_per_s", "grain_growth_Q_g_kJ_mol")
    given = [k for k in keys if k in model]
    if not given:
        return None
    if len(given) == 1:
        missing = next(k for k in keys if k not in model)
        raise InputError(f"model.{missing}", None, f"missing: grain growth needs both {keys[0]} and {keys[1]}")
    Q = model[keys[1]]
    Q_J = Q * 1e3 if isinstance(Q, (int, float)) and not isinstance(Q, bool) else Q  # kJ/mol -> J/mol
    return make_grain_growth(model[keys[0]], Q_J, fields=tuple(f"model.{k}" for k in keys))


def parse_run_config(text: str, folder: Path = Path(".")) -> RunConfig:
    """Parse and validate a TOML run configuration (see module docstring)."""
    raw = parse_toml(text)
    for k in raw:
        if k not in _TABLES and k not in ("materials", "pairs"):
            raise InputError(k, raw[k], f"unknown table; allowed: {sorted(list(_TABLES) + ['materials', 'pairs'])}")
    for k, allowed in _TABLES.items():
        check_keys(raw.get(k, {}), allowed, k)
    if "packing" not in raw:
        raise InputError("packing", None, "missing table [packing]")
    packing = load_packing(raw["packing"], folder)
    model = raw.get("model", {})
    sched = raw.get("schedule")
    if not sched:
        raise InputError("schedule", sched, "missing table [schedule]")
    if "T_start_K" not in sched:
        raise InputError("schedule.T_start_K", None, "missing")
    schedule = from_segments(sched["T_start_K"], sched.get("segments", []))
    T_ref = check_kelvin("model.T_ref_K", model.get("T_ref_K", float(schedule.temperatures_K.max())))
    eta = float(model.get("eta", 0.01))
    mats = raw.get("materials")
    if not mats:
        raise InputError("materials", mats, "give one [[materials]] table per material")
    materials = [_material(m, k, T_ref, folder) for k, m in enumerate(mats)]
    if len(materials) < int(packing.materials.max()) + 1:
        raise InputError("materials", len(materials), f"the packing uses {int(packing.materials.max()) + 1} materials")
    params = P.params_from_materials(materials, T_ref_K=T_ref, eta=eta,
                                     pair_overrides=_pair_overrides(raw.get("pairs"), materials, T_ref))
    params = params._replace(grain=_grain_growth(model))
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
        integrator=str(num.get("integrator", defaults.integrator)),
    )
    if options.integrator not in INTEGRATORS:
        raise InputError("numerics.integrator", options.integrator, f"must be one of {sorted(INTEGRATORS)}")
    if num.get("neck_bending") is True and not options.rotations:
        raise InputError("numerics.neck_bending", True, "neck moments act on the spins: needs numerics.rotations = true")
    # the longest steps measured accurate (notebooks/engine_checks/fitter_step.py, heun_step.py)
    longest = MAX_DELTA_FRACTION[options.integrator]
    if not 0 < options.max_delta_fraction <= longest:
        raise InputError("numerics.max_delta_fraction", options.max_delta_fraction,
                         f"must be in (0, {longest:g}] with numerics.integrator = {options.integrator!r}")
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
    T_ref = float(schedule.temperatures_K.max())
    # the input's own unlike-pair values (gamma_s(i,j), DeltabD0b(i,j), Qb(i,j), chi(i,j)), not the means
    overrides = {ab: P.pair_values(materials, *ab, T_ref, field=f"dp3D pair {ab}", **vals)
                 for ab, vals in inp.unlike_pairs().items()}
    params = P.params_from_materials(materials, T_ref_K=T_ref, eta=0.01, pair_overrides=overrides)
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
