"""``jaxsinter pack CONFIG.toml --out PACK.h5 [--dp3d OUT_COORD_FILE]``: build a packing.

CONFIG.toml schema (sizes in µm; every key not listed is an error naming it):

    kind = "regular"          # "regular" | "porous" | "mlcc"
    seed = 0                  # integer; same seed -> identical packing
    density = 0.62            # relative density (porous: of powder + formers, before leaching)
    overlap = 0.005           # optional: mean contact overlap / smaller radius
    n = 4000                  # regular: particles; porous: powder particles; mlcc: ~ total
    # cell_size_um = 300.0    # regular/porous: cube edge instead of n
    material = "Cu"           # regular/porous: metal name

    [powder]                  # regular/porous: a distribution table, see below
    [former]                  # porous: pore-former distribution
    former_volume_fraction = 0.1   # porous (top level): formers / all solids, fraction

    [ni]  [bt]  [additive]    # mlcc distributions ([additive] if the fraction is > 0)
    ni_thickness_um = 1.0     # mlcc: or ni_thickness_diameters; bt_thickness_um / _diameters
    bt_additive_volume_fraction = 0.0
    lateral_size_um = 5.0     # mlcc: in-plane edge instead of n

A distribution table:

    type = "lognormal"        # "lognormal" | "uniform" | "histogram" | "cdf" | "measured"
    quantity = "diameter"     # or "radius"
    median_um = 20.0          # lognormal, with sigma = 0.3
    low_um = 10.0             # uniform, with high_um
    edges_um = [...]          # histogram, with weights = [...] and basis = "number"|"volume"
    sizes_um = [...]          # cdf, with cdf = [...] (fractions) and basis
    truncate_um = [5.0, 63.0] # optional (lognormal, histogram, cdf)
    particles_csv = "P.csv"   # type = "measured": radii of a `jaxsinter tomo segment` table (border-
                              # corrected, jaxsinter.tomo.measure); top-level density = "measured"
                              # then takes the scan's solid fraction

For ``kind = "porous"`` the file also gets a group /pores with the former (pore)
centres_m (K, 3) and radii_m (K,) and the densities as attributes.
"""
from __future__ import annotations

import argparse
import tomllib

import h5py
import numpy as np

from ..errors import InputError
from ..io.packing_file import save_packing
from ..packing.generate import (DEFAULT_TARGET_OVERLAP_FRACTION, generate_mlcc_layer, generate_packing,
                      generate_porous_packing)
from ..core.size_distribution import SizeDistribution

_DIST_KEYS = {
    "lognormal": {"type", "quantity", "median_um", "sigma", "truncate_um"},
    "uniform": {"type", "quantity", "low_um", "high_um"},
    "histogram": {"type", "quantity", "edges_um", "weights", "basis", "truncate_um"},
    "cdf": {"type", "quantity", "sizes_um", "cdf", "basis", "truncate_um"},
    "measured": {"type", "particles_csv"},
}
_COMMON = {"kind", "seed", "density", "overlap"}
_TOP_KEYS = {
    "regular": _COMMON | {"n", "cell_size_um", "material", "powder"},
    "porous": _COMMON | {"n", "cell_size_um", "material", "powder", "former", "former_volume_fraction"},
    "mlcc": _COMMON | {"n", "lateral_size_um", "ni", "bt", "additive", "ni_thickness_um", "ni_thickness_diameters",
                       "bt_thickness_um", "bt_thickness_diameters", "bt_additive_volume_fraction"},
}


def _req(table, key, where):
    if key not in table:
        raise InputError(f"{where}.{key}" if where else key, None, "missing required key")
    return table[key]


def distribution_from_table(table: dict, where: str) -> SizeDistribution:
    """A :class:`SizeDistribution` from a TOML table (sizes in µm); ``where`` names it in errors."""
    if not isinstance(table, dict):
        raise InputError(where, table, "must be a table")
    kind = _req(table, "type", where)
    if kind not in _DIST_KEYS:
        raise InputError(f"{where}.type", kind, f"must be one of {sorted(_DIST_KEYS)}")
    for k in table:
        if k not in _DIST_KEYS[kind]:
            raise InputError(f"{where}.{k}", table[k], f"unknown key for type {kind!r}; "
                             f"allowed: {sorted(_DIST_KEYS[kind])}")
    if kind == "measured":  # a segmentation by `jaxsinter tomo segment` (border-corrected radii)
        from ..tomo.measure import measured_powder
        return measured_powder(_req(table, "particles_csv", where))[0]
    q = table.get("quantity", "diameter")
    tr = table.get("truncate_um")
    if kind == "lognormal":
        return SizeDistribution.lognormal(_req(table, "median_um", where), _req(table, "sigma", where), q, tr)
    if kind == "uniform":
        return SizeDistribution.uniform(_req(table, "low_um", where), _req(table, "high_um", where), q)
    if kind == "histogram":
        return SizeDistribution.histogram(_req(table, "edges_um", where), _req(table, "weights", where),
                                          table.get("basis", "number"), q, tr)
    return SizeDistribution.tabulated_cdf(_req(table, "sizes_um", where), _req(table, "cdf", where),
                                          table.get("basis", "volume"), q, tr)


def build_from_config(cfg: dict):
    """(Packing, report or None) from a parsed config dict (see the module docstring)."""
    kind = _req(cfg, "kind", "")
    if kind not in _TOP_KEYS:
        raise InputError("kind", kind, f"must be one of {sorted(_TOP_KEYS)}")
    for k in cfg:
        if k not in _TOP_KEYS[kind]:
            raise InputError(k, cfg[k], f"unknown key for kind {kind!r}; allowed: {sorted(_TOP_KEYS[kind])}")
    seed = cfg.get("seed", 0)
    density = _req(cfg, "density", "")
    if density == "measured":  # the solid fraction of the segmented scan of [powder] type "measured"
        powder = cfg.get("powder", {})
        if not (isinstance(powder, dict) and powder.get("type") == "measured"):
            raise InputError("density", density, "'measured' needs [powder] type = \"measured\"")
        from ..tomo.measure import measured_powder
        density = measured_powder(_req(powder, "particles_csv", "powder"))[1]
    overlap = cfg.get("overlap", DEFAULT_TARGET_OVERLAP_FRACTION)
    if kind == "regular":
        return generate_packing(distribution_from_table(_req(cfg, "powder", ""), "powder"), n=cfg.get("n"),
                                cell_size_um=cfg.get("cell_size_um"), relative_density=density, seed=seed,
                                target_overlap_fraction=overlap, material_name=cfg.get("material", "Cu")), None
    if kind == "porous":
        return generate_porous_packing(
            distribution_from_table(_req(cfg, "powder", ""), "powder"),
            distribution_from_table(_req(cfg, "former", ""), "former"),
            _req(cfg, "former_volume_fraction", ""), n_powder=cfg.get("n"), cell_size_um=cfg.get("cell_size_um"),
            relative_density=density, seed=seed, target_overlap_fraction=overlap,
            material_name=cfg.get("material", "Cu"))
    add = distribution_from_table(cfg["additive"], "additive") if "additive" in cfg else None
    return generate_mlcc_layer(
        distribution_from_table(_req(cfg, "ni", ""), "ni"), distribution_from_table(_req(cfg, "bt", ""), "bt"),
        ni_thickness_um=cfg.get("ni_thickness_um"), ni_thickness_diameters=cfg.get("ni_thickness_diameters"),
        bt_thickness_um=cfg.get("bt_thickness_um"), bt_thickness_diameters=cfg.get("bt_thickness_diameters"),
        bt_additive_volume_fraction=cfg.get("bt_additive_volume_fraction", 0.0), additive_dist=add,
        lateral_size_um=cfg.get("lateral_size_um"), n=cfg.get("n"), relative_density=density, seed=seed,
        target_overlap_fraction=overlap)


def main(argv: list[str]) -> int:
    """Entry point of ``jaxsinter pack``; returns the exit status (0 on success)."""
    ap = argparse.ArgumentParser(prog="jaxsinter pack", description="Build a particle packing from a TOML config.")
    ap.add_argument("config", help="CONFIG.toml (schema: see jaxsinter.cli.pack)")
    ap.add_argument("--out", required=True, help="output packing file (HDF5)")
    ap.add_argument("--dp3d", default=None, help="also write a dp3D coordinate file here")
    args = ap.parse_args(argv)
    try:
        with open(args.config, "rb") as fh:
            cfg = tomllib.load(fh)
    except tomllib.TOMLDecodeError as e:
        raise InputError(args.config, str(e), "not valid TOML") from None
    packing, report = build_from_config(cfg)
    save_packing(args.out, packing)
    if report is not None:
        with h5py.File(args.out, "a") as f:
            g = f.create_group("pores" if cfg["kind"] == "porous" else "mlcc")
            for k, v in vars(report).items():
                if isinstance(v, np.ndarray):
                    g.create_dataset(k.replace("former_", "").replace("centres_m", "centres_m"), data=v)
                else:
                    g.attrs[k] = v
    if args.dp3d:
        from ..io.dp3d import write_coordinates

        write_coordinates(args.dp3d, packing)
    print(f"wrote {args.out}: N = {packing.n}, relative density = {packing.relative_density:.4f}")
    return 0
