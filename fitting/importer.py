"""``fitting import``: a dilatometry export -> the project's run CSVs and sample JSON.

Input, one file per heating rate: a CSV (comma, semicolon or whitespace separated; ``#``
comments) with a temperature column in the stated unit (degC or K) and either the relative
density or the linear shrinkage strain; optionally a time column. Without a header the columns
are given by ``columns`` (default ``temperature,density``); with one, names are matched by their
start (``time_s``, ``time_min``, ``temp...``, ``density``/``relative_density``, ``strain``).

* Time: taken from the time column when there is one, else from the constant heating rate,
  t = (T - T_start) / rate, with t = 0 at the stated start temperature (default: the first row).
* Strain: the linear engineering strain eps = dL/L0 of an isotropic compact (negative on
  shrinkage) gives rho = rho0 / (1 + eps)^3; ``rho0`` must then be stated.
* The declared schedule (start and heating rate) goes into the sample JSON, so that reading
  the sample checks the temperature column against it (:mod:`fitting.measured`).
* A reference temperature inside the data's densification window is proposed and explained
  (:func:`fitting.measured.reference_temperature`); ``fitting calibrate`` uses the same choice
  when its config gives no ``[model].T_ref_K``.

The particle count is not part of the sample: it is the fitter's ``[simulation].n_particles``.
"""
from __future__ import annotations

import json
import pathlib
import re

import numpy as np

from jaxsinter.errors import InputError

from .measured import KELVIN_OFFSET, MeasuredRun, reference_temperature, validate_arrays

ROLES = ("time_s", "time_min", "temperature", "density", "strain")


def _role(name: str) -> str | None:
    n = name.strip().lower()
    if n.startswith("time"):
        return "time_min" if "min" in n else "time_s"
    if n.startswith("temp") or n in ("t", "t_c", "t_k"):
        return "temperature"
    if "density" in n or n in ("rho", "rel_density"):
        return "density"
    if n.startswith("strain") or n.startswith("shrinkage") or n in ("dl/l0", "dl_l0"):
        return "strain"
    return None


def read_export(path, columns=None) -> dict:
    """Columns of an export file by role (see module docstring); raises InputError naming the row."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError("export", str(path), "file not found")
    rows = []
    for line in path.read_text().splitlines():
        line = line.strip()
        if line and not line.startswith("#"):
            rows.append([c for c in re.split(r"[,;\s]+", line) if c])
    if not rows:
        raise InputError(path.name, "", "no data rows")

    def numeric(r):
        try:
            [float(c) for c in r]
            return True
        except ValueError:
            return False

    if not numeric(rows[0]):
        names = [_role(h) for h in rows[0]]
        if None in names:
            raise InputError(f"{path.name}: header", rows[0], f"cannot tell the role of column "
                             f"{rows[0][names.index(None)]!r}; use names starting with {list(ROLES)}")
        rows = rows[1:]
    else:
        names = [c.strip() for c in (columns or "temperature,density").split(",")]
        for c in names:
            if c not in ROLES:
                raise InputError("columns", c, f"unknown column role; use {list(ROLES)}")
    data = {n: [] for n in names}
    for i, r in enumerate(rows):
        if len(r) != len(names):
            raise InputError(f"{path.name}: row {i + 1}", r, f"expected {len(names)} values ({names})")
        for n, c in zip(names, r):
            try:
                data[n].append(float(c))
            except ValueError:
                raise InputError(f"{path.name}: {n}[row {i + 1}]", c, "not a number") from None
    out = {n: np.asarray(v, float) for n, v in data.items()}
    if "temperature" not in out:
        raise InputError(f"{path.name}: columns", names, "need a temperature column")
    if ("density" in out) == ("strain" in out):
        raise InputError(f"{path.name}: columns", names, "need exactly one of a density or a strain column")
    return out


def to_run(name: str, cols: dict, temperature_unit: str, heating_rate_K_per_min: float,
           start_temperature=None, rho0=None, source: str = "") -> tuple[MeasuredRun, dict]:
    """One export's columns -> a validated MeasuredRun (SI) and its declared schedule."""
    if temperature_unit not in ("C", "K"):
        raise InputError("temperature_unit", temperature_unit, 'state the unit of the temperature column: "C" or "K"')
    rate = float(heating_rate_K_per_min)
    if not (np.isfinite(rate) and rate > 0):
        raise InputError("heating_rate_K_per_min", rate, "must be > 0 K/min (= degC/min)")
    off = KELVIN_OFFSET if temperature_unit == "C" else 0.0
    T = cols["temperature"] + off
    T0 = float(T[0] if start_temperature is None else float(start_temperature) + off)
    if "time_s" in cols or "time_min" in cols:
        t = cols["time_s"] if "time_s" in cols else 60.0 * cols["time_min"]
    else:
        d = np.diff(T)
        if (d <= 0).any():
            i = int(np.argmax(d <= 0)) + 1
            raise InputError(f"{source}: temperature[row {i + 1}]", float(cols["temperature"][i]),
                             "without a time column the temperature must increase strictly (time from the heating rate)")
        if T[0] < T0 - 1e-9:
            raise InputError(f"{source}: start_temperature", start_temperature,
                             f"above the first temperature {cols['temperature'][0]:g} {temperature_unit}")
        t = (T - T0) / (rate / 60.0)
    if "density" in cols:
        rho = cols["density"]
    else:
        if rho0 is None:
            raise InputError(f"{source}: rho0", None, "a strain column needs the initial relative density (--rho0)")
        eps = cols["strain"]
        if np.any(np.abs(eps) >= 0.5):
            i = int(np.argmax(np.abs(eps) >= 0.5))
            raise InputError(f"{source}: strain[row {i + 1}]", float(eps[i]), "|strain| >= 0.5: give a fraction, not percent")
        rho = float(rho0) / (1.0 + eps) ** 3
    c = validate_arrays(source or name, t, T, rho)
    run = MeasuredRun(name, c["time_s"], c["temperature_K"], c["relative_density"], source=source)
    T_end = float(max(T.max(), T0 + 1.0))
    schedule = dict(T_start_K=T0, segments=[dict(ramp_K_per_min=rate, to_K=T_end)])
    return run, schedule


def write_run_csv(run: MeasuredRun, path) -> None:
    lines = ["time_s,temperature_K,relative_density"]
    lines += [f"{t:.3f},{T:.3f},{r:.6f}" for t, T, r in zip(run.time_s, run.temperature_K, run.relative_density)]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


def import_dilatometry(paths, heating_rates_K_per_min, temperature_unit: str, out_dir, name: str, *,
                       run_names=None, start_temperature=None, rho0=None, columns=None, size_distribution=None,
                       initial_relative_density=None, density_uncertainty=None, material=None,
                       description: str = "", log=print) -> dict:
    """Write ``out_dir/<name>_<run>.csv`` and ``out_dir/<name>.json``; returns the sample JSON."""
    paths = [pathlib.Path(p) for p in paths]
    rates = list(heating_rates_K_per_min)
    if len(rates) != len(paths):
        raise InputError("heating_rate_K_per_min", rates, f"give one heating rate per file ({len(paths)} files)")
    run_names = list(run_names) if run_names else [p.stem for p in paths]
    if len(run_names) != len(paths) or len(set(run_names)) != len(run_names):
        raise InputError("run_names", run_names, f"need {len(paths)} distinct names")
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    runs, entries = [], []
    for p, rate, rn in zip(paths, rates, run_names):
        run, sched = to_run(rn, read_export(p, columns), temperature_unit, rate, start_temperature, rho0, p.name)
        csv_name = f"{name}_{rn}.csv"
        write_run_csv(run, out / csv_name)
        runs.append(run)
        entries.append(dict(name=rn, csv=csv_name, schedule=sched, source=p.name))
    rho_init = float(initial_relative_density if initial_relative_density is not None
                     else (rho0 if rho0 is not None else np.mean([r.relative_density[0] for r in runs])))
    tref = reference_temperature(runs)
    meta = dict(sample=name, material=material, description=description, size_distribution=size_distribution,
                initial_relative_density=rho_init, formers=None, temperature_unit="K",
                density_uncertainty=density_uncertainty, runs=entries, reference_temperature=tref,
                columns=dict(time_s="s (from the heating rate where the export has no time column)",
                             temperature_K="K", relative_density="1"))
    if density_uncertainty is None:
        meta.pop("density_uncertainty")
    (out / f"{name}.json").write_text(json.dumps(meta, indent=2) + "\n")
    if log:
        log(f"wrote {len(runs)} run(s) and {out / (name + '.json')}")
        log(f"suggested T_ref = {tref['T_ref_K']:g} K: {tref['why']}")
        if size_distribution is None:
            log("the sample JSON has no size_distribution yet: add one before `fitting calibrate`")
    return meta


def add_parser(sub) -> None:
    """The ``fitting import`` subcommand."""
    p = sub.add_parser("import", help="dilatometry export(s) -> project run CSVs + sample JSON")
    p.add_argument("exports", nargs="+", help="one CSV per heating rate")
    p.add_argument("--heating-rate", type=float, nargs="+", required=True, help="K/min (= degC/min), one per file")
    p.add_argument("--temperature-unit", choices=("C", "K"), required=True, help="unit of the temperature column")
    p.add_argument("--start-temperature", type=float, default=None,
                   help="schedule start (in the stated unit; t = 0 there); default: the first row")
    p.add_argument("--columns", default=None, help="roles of header-less columns, e.g. temperature,density")
    p.add_argument("--rho0", type=float, default=None, help="initial relative density of the compact (needed for strain; default: mean first density)")
    p.add_argument("--name", required=True, help="sample name (file prefix)")
    p.add_argument("--run-names", nargs="+", default=None)
    p.add_argument("--size-distribution", default=None, help='JSON, e.g. {"kind": "lognormal", ...}')
    p.add_argument("--density-uncertainty", type=float, default=None, help="stated 1-sigma of the density")
    p.add_argument("--material", default=None)
    p.add_argument("--out", required=True, help="output folder")


def run_cli(a) -> dict:
    sd = None
    if a.size_distribution:
        try:
            sd = json.loads(a.size_distribution)
        except json.JSONDecodeError as e:
            raise InputError("--size-distribution", a.size_distribution, f"not valid JSON ({e})") from None
    return import_dilatometry(a.exports, a.heating_rate, a.temperature_unit, a.out, a.name, run_names=a.run_names,
                              start_temperature=a.start_temperature, rho0=a.rho0, columns=a.columns,
                              size_distribution=sd, density_uncertainty=a.density_uncertainty, material=a.material)
