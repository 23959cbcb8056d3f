"""Store and load a :class:`~jaxsinter.core.particles.Packing` in an HDF5 group (SI units as attributes)."""
from __future__ import annotations

import h5py
import numpy as np

from ..core.particles import Packing


def write_packing(group: h5py.Group, packing: Packing) -> None:
    """Write datasets positions_m (N,3), radii_m (N,), cell_m (3,3), materials (N,) and names."""
    for name, data, unit in (("positions_m", packing.positions_m, "m"), ("radii_m", packing.radii_m, "m"),
                             ("cell_m", packing.cell_m, "m"), ("materials", packing.materials, "1")):
        if name in group:
            del group[name]
        ds = group.create_dataset(name, data=data)
        ds.attrs["unit"] = unit
    group.attrs["material_names"] = np.array(packing.material_names, dtype=h5py.string_dtype())
    group.attrs["cell_convention"] = "columns are cell vectors; upper triangular"


def read_packing(group: h5py.Group) -> Packing:
    """Inverse of :func:`write_packing`."""
    names = tuple(str(x) for x in group.attrs["material_names"])
    return Packing(positions_m=group["positions_m"][...], radii_m=group["radii_m"][...],
                   cell_m=group["cell_m"][...], materials=group["materials"][...], material_names=names)


def save_packing(path, packing: Packing) -> None:
    """Write a packing file (HDF5, group /packing)."""
    with h5py.File(path, "w") as f:
        write_packing(f.create_group("packing"), packing)


def load_packing(path) -> Packing:
    """Read /packing from a packing or run file."""
    with h5py.File(path, "r") as f:
        return read_packing(f["packing"])
