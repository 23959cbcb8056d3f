"""Measured densification curves: CSV runs and JSON sample descriptions, validated on read.

CSV (one file per run): header ``time_s,temperature_K,relative_density`` (required; the
temperature column may instead be ``temperature_C``, converted to K on read), optional
``strain_axial,strain_radial`` (log strains). Times in s, strictly increasing; relative density
in (0, 1). Every problem raises :class:`jaxsinter.errors.InputError` naming the
file/column/row and the value.

Sample JSON (sidecar): ``{"sample", "material", "size_distribution": {...},
"initial_relative_density", "density_uncertainty"?, "temperature_unit"? ("K" | "C": the unit of
the CSV temperature column, checked against its header), "formers": null | {...},
"runs": [{"name", "csv", "schedule"?, "density_uncertainty"?}]}``. ``n_particles`` is a
simulation setting ([simulation].n_particles of the fitter's configuration); old files that
carry it still read (with a DeprecationWarning where it is used).

A run's declared ``schedule`` (``{"T_start_K", "segments": [...]}`` as
:func:`jaxsinter.core.schedule.from_segments`; its time 0 is the CSV's ``time_s = 0``) is checked
against the measured temperature column: a difference beyond ``schedule_tolerance_K`` (default
25 K; sample-level or per run) is an error - with the Celsius hint when the column sits
273 K below the schedule - and smaller differences are reported (``MeasuredRun.schedule_check``).
The fit always uses the measured column.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import pathlib

import numpy as np

from jaxsinter.core.schedule import check_kelvin_series
from jaxsinter.errors import InputError

REQUIRED_COLUMNS = ("time_s", "temperature_K", "relative_density")
CELSIUS_COLUMN = "temperature_C"  # accepted instead of temperature_K; converted with + 273.15
OPTIONAL_COLUMNS = ("strain_axial", "strain_radial")
SCHEDULE_TOLERANCE_K = 25.0  # measured column vs declared schedule: larger differences are an error
KELVIN_OFFSET = 273.15


@dataclasses.dataclass(frozen=True)
class MeasuredRun:
    """One measured run (SI). Arrays are 1-D of equal length."""

    name: str
    time_s: np.ndarray
    temperature_K: np.ndarray
    relative_density: np.ndarray
    strain_axial: np.ndarray | None = None
    strain_radial: np.ndarray | None = None
    source: str = ""
    density_uncertainty: float | None = None  # stated 1-sigma noise of relative_density
    schedule_check: dict | None = None  # measured temperature column vs the declared schedule

    @property
    def n(self) -> int:
        return int(self.time_s.size)


@dataclasses.dataclass(frozen=True)
class MeasuredSample:
    """A sample description (the JSON sidecar) and its runs."""

    name: str
    meta: dict
    runs: tuple
    path: str = ""

    def run(self, name: str) -> MeasuredRun:
        for r in self.runs:
            if r.name == name:
                return r
        raise InputError("run", name, f"not in sample {self.name!r}; available: {[r.name for r in self.runs]}")


def validate_arrays(source: str, t, T, rho, strains: dict | None = None, expect_sintering: bool = True):
    """Validate measured arrays; raise InputError naming ``source``, the column and the row."""
    cols = dict(time_s=np.asarray(t, float), temperature_K=np.asarray(T, float), relative_density=np.asarray(rho, float))
    for k, v in (strains or {}).items():
        if v is not None:
            cols[k] = np.asarray(v, float)
    n = cols["time_s"].size
    if n < 2:
        raise InputError(f"{source}: rows", n, "need at least 2 data rows")
    for k, v in cols.items():
        if v.shape != (n,):
            raise InputError(f"{source}: {k}", v.shape, f"must have {n} values like time_s")
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{source}: {k}[row {i + 1}]", float(v[i]), "value is NaN or infinite; remove or fill the row")
    t = cols["time_s"]
    d = np.diff(t)
    if (d <= 0).any():
        i = int(np.argmax(d <= 0)) + 1
        raise InputError(f"{source}: time_s[row {i + 1}]", float(t[i]),
                         f"time must increase strictly (previous row {float(t[i - 1])!r} s); non-monotonic time")
    check_kelvin_series(f"{source}: temperature_K", cols["temperature_K"], sintering=expect_sintering)
    rho = cols["relative_density"]
    bad = (rho <= 0) | (rho >= 1)
    if bad.any():
        i = int(np.argmax(bad))
        hint = " (percent? give a fraction)" if rho[i] > 1 else ""
        raise InputError(f"{source}: relative_density[row {i + 1}]", float(rho[i]),
                         f"relative density must be in (0, 1){hint}")
    return cols


def read_run_csv(path, name: str | None = None, expect_sintering: bool = True, temperature_unit: str | None = None,
                 schedule: dict | None = None, schedule_tolerance_K: float = SCHEDULE_TOLERANCE_K,
                 density_uncertainty: float | None = None) -> MeasuredRun:
    """Read and validate one run CSV (see module docstring).

    Args:
      temperature_unit: the declared unit of the temperature column ("K" or "C"), checked
        against the header; None: the header decides.
      schedule: the declared schedule (see module docstring), checked against the column.
      density_uncertainty: stated 1-sigma noise of the relative density (> 0).
    """
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError("csv", str(path), "file not found")
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{path.name}", "", "empty file; expected a header " + ",".join(REQUIRED_COLUMNS))
    header = [h.strip() for h in rows[0]]
    unit = _temperature_unit(path.name, header, temperature_unit)
    if unit == "C":
        header = ["temperature_K" if h == CELSIUS_COLUMN else h for h in header]
    for c in REQUIRED_COLUMNS:
        if c not in header:
            alt = [h for h in header if h.lower().startswith(c.split("_")[0].lower())]
            hint = f" (found {alt}; units must be as named: s, K, fraction)" if alt else ""
            raise InputError(f"{path.name}: header", header, f"missing column {c!r}{hint}")
    data = {}
    for j, h in enumerate(header):
        if h not in REQUIRED_COLUMNS + OPTIONAL_COLUMNS:
            continue
        vals = []
        for i, r in enumerate(rows[1:]):
            if j >= len(r):
                raise InputError(f"{path.name}: {h}[row {i + 1}]", None, "missing value (short row)")
            s = r[j].strip()
            try:
                vals.append(float(s) if s else float("nan"))
            except ValueError:
                raise InputError(f"{path.name}: {h}[row {i + 1}]", s, "not a number") from None
        data[h] = np.asarray(vals, float)
    if unit == "C":
        data["temperature_K"] = data["temperature_K"] + KELVIN_OFFSET
    cols = validate_arrays(path.name, data["time_s"], data["temperature_K"], data["relative_density"],
                           {k: data.get(k) for k in OPTIONAL_COLUMNS}, expect_sintering)
    check = None
    if schedule is not None:
        check = check_schedule(path.name, cols["time_s"], cols["temperature_K"], schedule, schedule_tolerance_K,
                               celsius_column=unit == "C")
    if density_uncertainty is not None:
        du = density_uncertainty
        if not (isinstance(du, (int, float)) and np.isfinite(du) and 0 < du < 0.5):
            raise InputError(f"{path.name}: density_uncertainty", du, "must be a number in (0, 0.5) (relative density)")
        density_uncertainty = float(du)
    return MeasuredRun(name or path.stem, cols["time_s"], cols["temperature_K"], cols["relative_density"],
                       cols.get("strain_axial"), cols.get("strain_radial"), str(path), density_uncertainty, check)


def _temperature_unit(source: str, header, declared) -> str:
    """The unit of the temperature column from its header, checked against the declared one."""
    has_k, has_c = "temperature_K" in header, CELSIUS_COLUMN in header
    if has_k and has_c:
        raise InputError(f"{source}: header", header, "give one temperature column: temperature_K or temperature_C")
    from_header = "C" if has_c else "K"
    if declared is None:
        return from_header
    if declared not in ("K", "C"):
        raise InputError(f"{source}: temperature_unit", declared, 'use "K" or "C"')
    if (has_k or has_c) and declared != from_header:
        col = "temperature_K" if has_k else CELSIUS_COLUMN
        raise InputError(f"{source}: temperature_unit", declared,
                         f"the sample declares {declared!r} but the CSV column is {col!r}")
    return declared


def schedule_from_json(source: str, d: dict):
    """The declared schedule ``{"T_start_K", "segments"}`` as a :class:`jaxsinter.core.schedule.Schedule`."""
    from jaxsinter.core.schedule import from_segments

    if not isinstance(d, dict) or "T_start_K" not in d or "segments" not in d:
        raise InputError(f"{source}: schedule", d, 'need {"T_start_K": K, "segments": [...]}')
    return from_segments(float(d["T_start_K"]), d["segments"])


def check_schedule(source: str, t, T, schedule: dict, tolerance_K: float = SCHEDULE_TOLERANCE_K,
                   celsius_column: bool = False) -> dict:
    """Compare the measured temperature column with the declared schedule (same clock).

    Returns ``{max_abs_K, mean_K, rms_K, tolerance_K}`` (measured - declared); raises InputError
    when the largest difference exceeds ``tolerance_K``, saying "Celsius" when the column sits
    ~273 K below the schedule.
    """
    sched = schedule_from_json(source, schedule)
    d = np.asarray(T, float) - np.asarray(sched.temperature(np.asarray(t, float)))
    rep = dict(max_abs_K=float(np.max(np.abs(d))), mean_K=float(np.mean(d)), rms_K=float(np.sqrt(np.mean(d**2))),
               tolerance_K=float(tolerance_K))
    if rep["max_abs_K"] > tolerance_K:
        i = int(np.argmax(np.abs(d)))
        if abs(rep["mean_K"] + KELVIN_OFFSET) < max(tolerance_K, 0.1 * KELVIN_OFFSET) and not celsius_column:
            why = ("the temperature column is 273 K below the declared schedule: it looks like Celsius given as "
                   "kelvin; name the column temperature_C or convert (K = degC + 273.15)")
        else:
            why = (f"the measured temperature differs from the declared schedule by {d[i]:+.1f} K (mean "
                   f"{rep['mean_K']:+.1f} K, tolerance {tolerance_K:g} K); check the schedule, its start and its "
                   "heating rate (K/min), or the temperature unit")
        raise InputError(f"{source}: temperature_K[row {i + 1}]", float(np.asarray(T)[i]), why)
    return rep


def read_sample(json_path, runs=None, expect_sintering: bool = True) -> MeasuredSample:
    """Read a sample sidecar JSON and its run CSVs (paths relative to the JSON).

    Args:
      runs: names of the runs to load (default: all listed in the JSON).
    """
    json_path = pathlib.Path(json_path)
    if not json_path.is_file():
        raise InputError("sample", str(json_path), "sample description (JSON) not found")
    try:
        meta = json.loads(json_path.read_text())
    except json.JSONDecodeError as e:
        raise InputError(json_path.name, str(e), "not valid JSON") from None
    for k in ("size_distribution", "initial_relative_density", "runs"):
        if k not in meta:
            raise InputError(f"{json_path.name}: {k}", None, "missing key in the sample description")
    rho0 = meta["initial_relative_density"]
    if not (isinstance(rho0, (int, float)) and 0 < rho0 < 1):
        raise InputError(f"{json_path.name}: initial_relative_density", rho0, "must be in (0, 1)")
    listed = {r["name"]: r for r in meta["runs"]}
    names = list(listed) if runs is None else list(runs)
    out = []
    for n in names:
        if n not in listed:
            raise InputError(f"{json_path.name}: runs", n, f"unknown run; available {sorted(listed)}")
        r = listed[n]
        out.append(read_run_csv(json_path.parent / r["csv"], n, expect_sintering,
                                r.get("temperature_unit", meta.get("temperature_unit")), r.get("schedule"),
                                float(r.get("schedule_tolerance_K", meta.get("schedule_tolerance_K", SCHEDULE_TOLERANCE_K))),
                                r.get("density_uncertainty", meta.get("density_uncertainty"))))
    return MeasuredSample(meta.get("sample", json_path.stem), meta, tuple(out), str(json_path))


def reference_temperature(runs, step_K: float = 5.0) -> dict:
    """A reference temperature inside the data's densification window.

    Per run, the temperature where the density has made half of its measured rise (first
    crossing, linear between samples); T_ref is their mean, rounded to ``step_K``. With T_ref there the centred
    Arrhenius law decorrelates ln Delta_ref from Q_b (docs/physics.md, centred Arrhenius law).
    Returns ``{"T_ref_K", "why", "window_K"}``.
    """
    halves, lo, hi = [], [], []
    for r in runs:
        rho, T = r.relative_density, r.temperature_K
        rise = float(rho.max() - rho[0])
        if rise <= 0:
            continue
        frac = (rho - rho[0]) / rise

        def at(f):  # first crossing of the fraction f, linear between the samples
            i = int(np.argmax(frac >= f))
            if i == 0:
                return float(T[0])
            w = (f - frac[i - 1]) / (frac[i] - frac[i - 1])
            return float(T[i - 1] + w * (T[i] - T[i - 1]))
        halves.append(at(0.5))
        lo.append(at(0.1))
        hi.append(at(0.9))
    if not halves:
        T = float(np.median(np.concatenate([r.temperature_K for r in runs])))
        return dict(T_ref_K=round(T / step_K) * step_K, window_K=None,
                    why="no densification in the data: the median measured temperature")
    T = round(float(np.mean(halves)) / step_K) * step_K
    return dict(T_ref_K=T, window_K=[min(lo), max(hi)],
                why=(f"the mean temperature of half densification over the runs ({', '.join(f'{h:.0f}' for h in halves)} K), "
                     f"inside the densification window {min(lo):.0f}-{max(hi):.0f} K (10-90 % of each run's rise); "
                     "there ln Delta_ref and Q_b are least correlated. Set [model].T_ref_K to override"))
