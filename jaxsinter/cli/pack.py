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

A distribution table (the schema of every size-distribution description, packing TOML and
sample JSON alike: jaxsinter.core.size_distribution.DESCRIPTION_KEYS; the former key ``type`` and
kind "cdf" are errors that name their replacement):

    kind = "lognormal"        # "lognormal" | "uniform" | "histogram" | "tabulated_cdf" | "measured"
    quantity = "diameter"     # or "radius"
    median_um = 20.0          # lognormal, with sigma = 0.3
    low_um = 10.0             # uniform, with high_um
    edges_um = [...]          # histogram, with weights = [...] and basis = "number"|"volume"
    sizes_um = [...]          # tabulated_cdf, with cdf = [...] (fractions) and basis
    truncate_um = [5.0, 63.0] # optional (lognormal, histogram, tabulated_cdf)
    particles_csv = "P.csv"   # kind = "measured": radii of a `jaxsinter tomo segment` table (border-
                              # corrected, jaxsinter.tomo.measure); top-level density = "measured"
                              # then takes the scan's solid fraction

For ``kind = "porous"`` the file also gets a group /pores with the former (pore)
centres_m (K, 3) and radii_m (K,) and the densities as attributes.
"""
from __future__ import annotations

import h5py
import numpy as np

from ..errors import ArgumentParser, InputError
from ..io.packing_file import save_packing
from ..io.toml import check_keys, read_toml
from ..packing.generate import (DEFAULT_TARGET_OVERLAP_FRACTION, generate_mlcc_layer, generate_packing,
                      generate_porous_packing)
from ..core.size_distribution import SizeDistribution, distribution_from_description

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
    """A :class:`SizeDistribution` from a TOML table (sizes in µm; the schema of
    :func:`~jaxsinter.core.size_distribution.distribution_from_description`, plus kind = "measured");
    ``where`` names it in errors."""
    if isinstance(table, dict) and table.get("kind") == "measured":  # a `jaxsinter tomo segment` table
        check_keys(table, {"kind", "particles_csv"}, where, "key for kind 'measured'")
        from ..tomo.measure import measured_powder
        return measured_powder(_req(table, "particles_csv", where))[0]
    return distribution_from_description(table, where, extra_kinds=("measured",))


def build_from_config(cfg: dict, progress: bool = False):
    """(Packing, report or None) from a parsed config dict (see the module docstring)."""
    kind = _req(cfg, "kind", "")
    if kind not in _TOP_KEYS:
        raise InputError("kind", kind, f"must be one of {sorted(_TOP_KEYS)}")
    check_keys(cfg, _TOP_KEYS[kind], "", f"key for kind {kind!r}")
    seed = cfg.get("seed", 0)
    density = _req(cfg, "density", "")
    if density == "measured":  # the solid fraction of the segmented scan of [powder] kind "measured"
        powder = cfg.get("powder", {})
        if not (isinstance(powder, dict) and powder.get("kind") == "measured"):
            raise InputError("density", density, "'measured' needs [powder] kind = \"measured\"")
        from ..tomo.measure import measured_powder
        density = measured_powder(_req(powder, "particles_csv", "powder"))[1]
    overlap = cfg.get("overlap", DEFAULT_TARGET_OVERLAP_FRACTION)
    if kind == "regular":
        return generate_packing(distribution_from_table(_req(cfg, "powder", ""), "powder"), n=cfg.get("n"),
                                cell_size_um=cfg.get("cell_size_um"), relative_density=density, seed=seed,
                                target_overlap_fraction=overlap, material_name=cfg.get("material", "Cu"),
                                progress=progress), None
    if kind == "porous":
        return generate_porous_packing(
            distribution_from_table(_req(cfg, "powder", ""), "powder"),
            distribution_from_table(_req(cfg, "former", ""), "former"),
            _req(cfg, "former_volume_fraction", ""), n_powder=cfg.get("n"), cell_size_um=cfg.get("cell_size_um"),
            relative_density=density, seed=seed, target_overlap_fraction=overlap,
            material_name=cfg.get("material", "Cu"), progress=progress)
    add = distribution_from_table(cfg["additive"], "additive") if "additive" in cfg else None
    return generate_mlcc_layer(
        distribution_from_table(_req(cfg, "ni", ""), "ni"), distribution_from_table(_req(cfg, "bt", ""), "bt"),
        ni_thickness_um=cfg.get("ni_thickness_um"), ni_thickness_diameters=cfg.get("ni_thickness_diameters"),
        bt_thickness_um=cfg.get("bt_thickness_um"), bt_thickness_diameters=cfg.get("bt_thickness_diameters"),
        bt_additive_volume_fraction=cfg.get("bt_additive_volume_fraction", 0.0), additive_dist=add,
        lateral_size_um=cfg.get("lateral_size_um"), n=cfg.get("n"), relative_density=density, seed=seed,
        target_overlap_fraction=overlap, progress=progress)


def main(argv: list[str]) -> int:
    """Entry point of ``jaxsinter pack``; returns the exit status (0 on success)."""
    ap = ArgumentParser(prog="jaxsinter pack", description="Build a particle packing from a TOML config.")
    ap.add_argument("config", help="CONFIG.toml (schema: see jaxsinter.cli.pack)")
    ap.add_argument("--out", required=True, help="output packing file (HDF5)")
    ap.add_argument("--dp3d", default=None, help="also write a dp3D coordinate file here")
    ap.add_argument("--quiet", action="store_true", help="no progress bar")
    args = ap.parse_args(argv)
    cfg = read_toml(args.config)
    packing, report = build_from_config(cfg, progress=not args.quiet)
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
