"""Measured densification curves: CSV runs and JSON sample descriptions, validated on read.

CSV (one file per run): header ``time_s,temperature_K,relative_density`` (required), optional
``strain_axial,strain_radial`` (log strains). Times in s, strictly increasing; temperatures in K;
relative density in (0, 1). Every problem raises :class:`jaxsinter.errors.InputError` naming the
file/column/row and the value.

Sample JSON (sidecar): ``{"sample", "material", "size_distribution": {...}, "n_particles",
"initial_relative_density", "formers": null | {...}, "runs": [{"name", "csv", "schedule"?}]}``.
"""
from __future__ import annotations

import csv
import dataclasses
import json
import pathlib

import numpy as np

from jaxsinter.errors import InputError

REQUIRED_COLUMNS = ("time_s", "temperature_K", "relative_density")
OPTIONAL_COLUMNS = ("strain_axial", "strain_radial")
CELSIUS_FIRST_K = 250.0  # a first temperature below this (K) is almost surely Celsius
CELSIUS_MAX_K = 400.0  # a sintering run whose maximum is below this (K) is almost surely Celsius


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
    T = cols["temperature_K"]
    if (T <= 0).any():
        i = int(np.argmax(T <= 0))
        raise InputError(f"{source}: temperature_K[row {i + 1}]", float(T[i]),
                         "temperature must be > 0 K; looks like Celsius (K = degC + 273.15)")
    if T[0] < CELSIUS_FIRST_K:
        raise InputError(f"{source}: temperature_K[row 1]", float(T[0]),
                         f"first temperature below {CELSIUS_FIRST_K:g} K looks like Celsius; give kelvin (K = degC + 273.15)")
    if expect_sintering and T.max() < CELSIUS_MAX_K:
        raise InputError(f"{source}: temperature_K", float(T.max()),
                         f"maximum below {CELSIUS_MAX_K:g} K for a sintering run looks like Celsius; "
                         "give kelvin (K = degC + 273.15)")
    rho = cols["relative_density"]
    bad = (rho <= 0) | (rho >= 1)
    if bad.any():
        i = int(np.argmax(bad))
        hint = " (percent? give a fraction)" if rho[i] > 1 else ""
        raise InputError(f"{source}: relative_density[row {i + 1}]", float(rho[i]),
                         f"relative density must be in (0, 1){hint}")
    return cols


def read_run_csv(path, name: str | None = None, expect_sintering: bool = True) -> MeasuredRun:
    """Read and validate one run CSV (see module docstring)."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError("csv", str(path), "file not found")
    with open(path, newline="") as f:
        rows = [r for r in csv.reader(f) if r and not r[0].lstrip().startswith("#")]
    if not rows:
        raise InputError(f"{path.name}", "", "empty file; expected a header " + ",".join(REQUIRED_COLUMNS))
    header = [h.strip() for h in rows[0]]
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
    cols = validate_arrays(path.name, data["time_s"], data["temperature_K"], data["relative_density"],
                           {k: data.get(k) for k in OPTIONAL_COLUMNS}, expect_sintering)
    return MeasuredRun(name or path.stem, cols["time_s"], cols["temperature_K"], cols["relative_density"],
                       cols.get("strain_axial"), cols.get("strain_radial"), str(path))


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
        out.append(read_run_csv(json_path.parent / listed[n]["csv"], n, expect_sintering))
    return MeasuredSample(meta.get("sample", json_path.stem), meta, tuple(out), str(json_path))
