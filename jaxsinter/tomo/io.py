"""Volumes (TIFF stacks, HDF5 datasets) and particle tables (CSV + sidecars), µm at the edges.

A volume is a 3-D array indexed ``[z, y, x]`` with the origin at the corner of voxel (0, 0, 0).
A particle table is written as three files that share a stem:

- ``STEM.csv``: header ``x,y,z,r`` (centres and radii in µm), exactly what
  :func:`jaxsinter.packing.generate.read_particle_csv` reads;
- ``STEM.extra.csv``: the other per-particle columns, one row per row of ``STEM.csv``
  (same order), header from the column names;
- ``STEM.json``: scalars of the scan (voxel size, threshold, grey levels, densities ...).
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np

from ..errors import InputError

TIFF_SUFFIXES = (".tif", ".tiff")
HDF5_SUFFIXES = (".h5", ".hdf5", ".hdf")
VOLUME_DATASET = "volume"
XYZR = ("x_um", "y_um", "z_um", "r_um")


def check_voxel_um(voxel_um, field: str = "voxel_um") -> float:
    """The voxel edge (µm) as a float; InputError unless finite and > 0."""
    try:
        v = float(voxel_um)
    except (TypeError, ValueError):
        raise InputError(field, voxel_um, "voxel size must be a number (µm)") from None
    if not (np.isfinite(v) and v > 0):
        raise InputError(field, voxel_um, "voxel size must be finite and > 0 µm")
    return v


def check_volume(volume, field: str = "volume") -> np.ndarray:
    """``volume`` as a float64 3-D array; InputError unless 3-D, at least 3 voxels a side, finite."""
    a = np.asarray(volume)
    if a.ndim != 3:
        raise InputError(field, a.shape, "a tomogram must be a 3-D stack indexed [z, y, x]")
    if min(a.shape) < 3:
        raise InputError(field, a.shape, "need at least 3 voxels along each axis")
    if not np.issubdtype(a.dtype, np.number) or np.issubdtype(a.dtype, np.complexfloating):
        raise InputError(field, str(a.dtype), "grey levels must be real numbers")
    a = a.astype(np.float64, copy=False)
    if not np.isfinite(a).all():
        raise InputError(field, "NaN/inf", "grey levels must be finite")
    return a


def read_volume(path, dataset: str | None = None) -> np.ndarray:
    """Read a stack (z, y, x) from a multi-page TIFF or an HDF5 dataset (default ``/volume``, or the
    only 3-D dataset in the file). Raises InputError naming the path for a missing file, an
    unknown suffix or a stack that is not 3-D."""
    path = Path(path)
    if not path.is_file():
        raise InputError("stack", str(path), "file not found")
    suffix = path.suffix.lower()
    if suffix in TIFF_SUFFIXES:
        import tifffile

        data = tifffile.imread(path)
    elif suffix in HDF5_SUFFIXES:
        with h5py.File(path, "r") as f:
            name = dataset or (VOLUME_DATASET if VOLUME_DATASET in f else None)
            if name is None:
                found = []
                f.visititems(lambda k, v: found.append(k) if isinstance(v, h5py.Dataset) and v.ndim == 3 else None)
                if len(found) != 1:
                    raise InputError("stack", str(path), f"give the dataset: 3-D datasets found {found}")
                name = found[0]
            if name not in f:
                raise InputError("dataset", name, f"not in {path}")
            data = f[name][...]
    else:
        raise InputError("stack", str(path), f"unknown volume format; use {TIFF_SUFFIXES + HDF5_SUFFIXES}")
    return check_volume(data, field=f"stack {path}")


def write_volume(path, volume, voxel_um: float | None = None) -> Path:
    """Write a stack (z, y, x) as a multi-page TIFF (float32, or the integer dtype of a label image)
    or as the HDF5 dataset ``/volume`` (attribute ``voxel_um`` when given)."""
    path = Path(path)
    a = np.asarray(volume)
    if a.ndim != 3:
        raise InputError("volume", a.shape, "must be a 3-D stack indexed [z, y, x]")
    if not np.issubdtype(a.dtype, np.integer):
        a = a.astype(np.float32)
    suffix = path.suffix.lower()
    if suffix in TIFF_SUFFIXES:
        import tifffile

        meta = {"axes": "ZYX"}
        if voxel_um is not None:
            meta["voxel_um"] = float(voxel_um)
        tifffile.imwrite(path, a, metadata=meta)
    elif suffix in HDF5_SUFFIXES:
        with h5py.File(path, "w") as f:
            ds = f.create_dataset(VOLUME_DATASET, data=a, compression="gzip", compression_opts=1)
            ds.attrs["axes"] = "zyx; origin at the corner of voxel (0,0,0)"
            if voxel_um is not None:
                ds.attrs["voxel_um"] = float(voxel_um)
    else:
        raise InputError("out", str(path), f"unknown volume format; use {TIFF_SUFFIXES + HDF5_SUFFIXES}")
    return path


def sidecar_paths(csv_path) -> tuple[Path, Path]:
    """(STEM.extra.csv, STEM.json) next to ``STEM.csv``."""
    p = Path(csv_path)
    return p.with_suffix(".extra.csv"), p.with_suffix(".json")


def write_particle_table(csv_path, columns: dict, meta: dict) -> Path:
    """Write ``columns`` (name -> (N,) array; must hold x_um, y_um, z_um, r_um) and ``meta``
    (JSON-serialisable scalars) as STEM.csv (x,y,z,r), STEM.extra.csv and STEM.json."""
    csv_path = Path(csv_path)
    n = len(columns["r_um"])
    with open(csv_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["x", "y", "z", "r"])
        for row in zip(*(columns[k] for k in XYZR)):
            w.writerow([f"{v:.6f}" for v in row])
    extra_path, json_path = sidecar_paths(csv_path)
    extra = [k for k in columns if k not in XYZR]
    with open(extra_path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(extra)
        for i in range(n):
            w.writerow([_fmt(columns[k][i]) for k in extra])
    json_path.write_text(json.dumps(meta, indent=2, sort_keys=True, default=float))
    return csv_path


def _fmt(v):
    if isinstance(v, (bool, np.bool_)):
        return int(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    return f"{float(v):.6g}"


def read_particle_table(csv_path) -> tuple[dict, dict]:
    """(columns, meta) from STEM.csv and, when present, its sidecars (see :func:`write_particle_table`).

    Columns are float64 arrays (``border`` is bool); without sidecars only x_um ... r_um exist and
    meta is empty. Raises InputError naming the file and row for a bad header or number."""
    csv_path = Path(csv_path)
    if not csv_path.is_file():
        raise InputError("particles", str(csv_path), "file not found")
    cols = _read_numeric_csv(csv_path, expected_header=["x", "y", "z", "r"])
    out = {k: cols[h] for k, h in zip(XYZR, "xyzr")}
    extra_path, json_path = sidecar_paths(csv_path)
    meta = json.loads(json_path.read_text()) if json_path.is_file() else {}
    if extra_path.is_file():
        extra = _read_numeric_csv(extra_path)
        for k, v in extra.items():
            if v.size != out["r_um"].size:
                raise InputError(str(extra_path), v.size, f"needs one row per particle ({out['r_um'].size})")
            out[k] = v.astype(bool) if k == "border" else v
    return out, meta


def _read_numeric_csv(path, expected_header=None) -> dict:
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        raise InputError(str(path), "", "empty file")
    header = [h.strip().lower() for h in rows[0]]
    if expected_header is not None and header != expected_header:
        raise InputError(f"{path} header", ",".join(rows[0]), f"expected {','.join(expected_header)}")
    data = []
    for k, line in enumerate(rows[1:], start=1):
        if not line or all(not c.strip() for c in line):
            continue
        if len(line) != len(header):
            raise InputError(f"{path} row {k}", ",".join(line), f"expected {len(header)} values")
        try:
            data.append([float(c) for c in line])
        except ValueError:
            raise InputError(f"{path} row {k}", ",".join(line), "not a number") from None
    a = np.asarray(data, dtype=np.float64).reshape(-1, len(header))
    if not np.isfinite(a).all():
        raise InputError(str(path), "NaN/inf", "values must be finite")
    return {h: a[:, i] for i, h in enumerate(header)}
