"""``jaxsinter tomo render | segment | track | analyse`` (lengths in µm on the command line).

    jaxsinter tomo render PACK_OR_RUN.h5 --voxel-um V [--blur-vox S --noise X --frame K
                          --shape NZ,NY,NX --contrast Ni=1,BaTiO3=0.4 --seed N] --out STACK.tif|.h5
    jaxsinter tomo segment STACK.tif|.h5 --voxel-um V --out PARTICLES.csv [--labels LABELS.tif
                          --threshold T --radius-um R --dataset NAME]
    jaxsinter tomo track SCAN1.csv SCAN2.csv [...] --out TRACKS.csv [--gate G]
    jaxsinter tomo analyse TRACKS.csv|RUN.h5 --out REPORT.json [--plot FIG.png --plane xz --amplify A]

``segment`` writes PARTICLES.csv (x,y,z,r µm: what jaxsinter.packing.generate.read_particle_csv and
``[packing] csv`` read) with PARTICLES.extra.csv and PARTICLES.json beside it. ``track`` writes
TRACKS.csv (track,scan,x,y,z,r) and TRACKS.json (lost, new and ambiguous particles per scan pair,
the densities of the scans). ``analyse`` writes the mean-field report (affine shrinkage,
non-affine RMS, flagged particles, densification from the shrinkage) and the trajectory figure.
Bad input ends with one line naming it and exit status 2.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import h5py
import numpy as np

from ..errors import ArgumentParser, InputError
from .io import check_voxel_um, read_particle_table, read_volume, write_particle_table, write_volume


def _floats(text, n, field):
    try:
        vals = [float(v) for v in text.split(",")]
    except ValueError:
        raise InputError(field, text, f"give {n} comma-separated numbers") from None
    if len(vals) != n:
        raise InputError(field, text, f"give {n} comma-separated numbers")
    return vals


def _contrast(text):
    out = {}
    for item in (text.split(",") if text else []):
        name, _, val = item.partition("=")
        try:
            out[name.strip()] = float(val)
        except ValueError:
            raise InputError("--contrast", text, "give NAME=LEVEL pairs, e.g. Ni=1,BaTiO3=0.4") from None
    return out


def _render(a) -> int:
    from ..io.hdf5 import FORMAT, read_run
    from ..io.packing_file import load_packing
    from .render import render_packing, render_run_frame

    v = check_voxel_um(a.voxel_um, "--voxel-um")
    src = Path(a.source)
    if not src.is_file():
        raise InputError("PACK_OR_RUN", str(src), "file not found")
    try:
        with h5py.File(src, "r") as f:
            is_run = f.attrs.get("format") == FORMAT
            has_packing = "packing" in f
    except OSError:
        raise InputError("PACK_OR_RUN", str(src), "not an HDF5 packing or run file") from None
    shape = None if a.shape is None else [int(x) for x in _floats(a.shape, 3, "--shape")]
    kw = dict(shape=shape, contrast=_contrast(a.contrast), blur_vox=a.blur_vox, noise=a.noise, seed=a.seed)
    if is_run:
        img = render_run_frame(read_run(src), a.frame, v, **kw)
    elif has_packing:
        if a.frame not in (None, 0):
            raise InputError("--frame", a.frame, f"{src} is a packing, not a run file")
        img = render_packing(load_packing(src), v, **kw)
    else:
        raise InputError("PACK_OR_RUN", str(src), "has neither /packing nor a run-file format")
    write_volume(a.out, img, voxel_um=v)
    print(f"wrote {a.out}: stack {img.shape} (z, y, x), voxel {v:g} µm")
    return 0


def _segment(a) -> int:
    from .segment import segment

    v = check_voxel_um(a.voxel_um, "--voxel-um")
    vol = read_volume(a.stack, dataset=a.dataset)
    seg = segment(vol, v, threshold=a.threshold, radius_um=a.radius_um, keep_labels=a.labels is not None)
    meta = {**seg.meta, "stack": str(a.stack)}
    write_particle_table(a.out, seg.columns, meta)
    if a.labels:
        write_volume(a.labels, seg.labels, voxel_um=v)
    print(f"wrote {a.out}: {seg.meta['n_particles']} particles ({seg.meta['n_border']} on the border), "
          f"solid fraction {seg.meta['solid_fraction']:.4f}")
    return 0


def _track(a) -> int:
    from .track import link_scans

    if len(a.scans) < 2:
        raise InputError("SCANS", a.scans, "need at least two particle tables to track")
    tables = [read_particle_table(p) for p in a.scans]
    centres = [np.column_stack([c["x_um"], c["y_um"], c["z_um"]]) for c, _ in tables]
    interiors = [~c.get("border", np.zeros(len(c["r_um"]), bool)) for c, _ in tables]
    dens = [m.get("solid_fraction") for _, m in tables]
    densities = dens if all(d is not None for d in dens) else None
    r0 = tables[0][0]["r_um"][interiors[0]]
    r_mean = float(np.nanmean(r0 if r0.size else tables[0][0]["r_um"]))
    tracks, links = link_scans(centres, r_mean, densities=densities, interiors=interiors, gate=a.gate)
    with open(a.out, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["track", "scan", "x", "y", "z", "r", "border"])
        for t, row in enumerate(tracks):
            for s, i in enumerate(row):
                if i >= 0:
                    c = tables[s][0]
                    w.writerow([t, s, *(f"{c[k][i]:.6f}" for k in ("x_um", "y_um", "z_um", "r_um")),
                                int(not interiors[s][i])])
    report = {"scans": [str(p) for p in a.scans], "densities": densities, "r_mean_um": r_mean, "gate": a.gate,
              "pairs": [{"from": s, "to": s + 1, "n_from": int(lk.partner.size), "linked": lk.n_linked,
                         "lost": lk.lost.tolist(), "new": lk.new.tolist(),
                         "ambiguous": np.flatnonzero(lk.ambiguous).tolist(), "mean_field_scale": lk.scale}
                        for s, lk in enumerate(links)]}
    Path(a.out).with_suffix(".json").write_text(json.dumps(report, indent=1))
    for p in report["pairs"]:
        print(f"scan {p['from']} -> {p['to']}: {p['linked']}/{p['n_from']} linked, {len(p['lost'])} lost, "
              f"{len(p['new'])} new, {len(p['ambiguous'])} ambiguous")
    print(f"wrote {a.out} ({tracks.shape[0]} tracks) and {Path(a.out).with_suffix('.json')}")
    return 0


def read_tracks(path):
    """(positions (T, S, 3) µm with NaN where absent, radii (T,) µm, border (T, S), meta) of TRACKS.csv."""
    path = Path(path)
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows or [h.strip() for h in rows[0]] != ["track", "scan", "x", "y", "z", "r", "border"]:
        raise InputError(str(path), ",".join(rows[0]) if rows else "", "expected header track,scan,x,y,z,r,border")
    try:
        a = np.array([[float(x) for x in r] for r in rows[1:] if r], dtype=np.float64).reshape(-1, 7)
    except ValueError:
        raise InputError(str(path), "row", "not a number") from None
    if a.shape[0] == 0:
        raise InputError(str(path), 0, "no tracks")
    t, s = a[:, 0].astype(int), a[:, 1].astype(int)
    X = np.full((t.max() + 1, s.max() + 1, 3), np.nan)
    X[t, s] = a[:, 2:5]
    border = np.zeros(X.shape[:2], bool)
    border[t, s] = a[:, 6] > 0
    r = np.full(X.shape[0], np.nan)
    r[t] = a[:, 5]
    side = path.with_suffix(".json")
    meta = json.loads(side.read_text()) if side.is_file() else {}
    return X, r, border, meta


def _analyse(a) -> int:
    from ..io.hdf5 import FORMAT
    from .meanfield import analyse, plot_trajectories, tracks_from_run

    src = Path(a.source)
    if not src.is_file():
        raise InputError("TRACKS_OR_RUN", str(src), "file not found")
    is_run = False
    if src.suffix.lower() in (".h5", ".hdf5"):
        with h5py.File(src, "r") as f:
            is_run = f.attrs.get("format") == FORMAT
        if not is_run:
            raise InputError("TRACKS_OR_RUN", str(src), "HDF5 input must be a jaxsinter run file")
    if is_run:
        rt = tracks_from_run(src)
        X, r_mean, dens, extra = rt.positions_um, float(rt.radii_um.mean()), rt.densities, {"times_s": rt.times_s.tolist()}
    else:
        X, r, border, meta = read_tracks(src)
        X = np.where(border[:, :, None], np.nan, X)  # truncated particles are not measured
        r_mean = float(np.nanmean(r))
        dens, extra = meta.get("densities"), {"scans": meta.get("scans")}
    res = analyse(X, r_mean, dens, threshold=a.threshold)
    report = {"source": str(src), "kind": "run" if is_run else "tracks", "r_mean_um": r_mean, **extra,
              "densities": None if dens is None else list(map(float, dens)), **res.summary()}
    Path(a.out).write_text(json.dumps(report, indent=1))
    if a.plot:
        plot_trajectories(X, res, a.plot, plane=a.plane, amplify=a.amplify)
    print(f"wrote {a.out}: eps (affine) {res.eps_affine[-1]:.4f}, non-affine RMS {res.rms_nonaffine_over_r[-1]:.3f} R, "
          f"{int(res.flags[:, -1].sum())} flagged" + (f"; figure {a.plot}" if a.plot else ""))
    return 0


def main(argv) -> int:
    """Entry point of ``jaxsinter tomo``; returns the exit status (InputError propagates to jaxsinter.cli.main)."""
    ap = ArgumentParser(prog="jaxsinter tomo", description="tomography: render, segment, track, analyse")
    sub = ap.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("render", help="synthetic tomogram of a packing or of a run-file frame")
    p.add_argument("source", metavar="PACK_OR_RUN.h5")
    p.add_argument("--voxel-um", type=float, required=True)
    p.add_argument("--blur-vox", type=float, default=1.0)
    p.add_argument("--noise", type=float, default=0.05, help="noise std as a fraction of the contrast")
    p.add_argument("--frame", type=int, default=0, help="run-file frame (default 0; -1 = last)")
    p.add_argument("--shape", default=None, help="NZ,NY,NX voxels (default: the cell)")
    p.add_argument("--contrast", default=None, help="NAME=LEVEL,... per material (default 1)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True)
    p.set_defaults(func=_render)
    p = sub.add_parser("segment", help="threshold + watershed -> particle table (x,y,z,r µm)")
    p.add_argument("stack", metavar="STACK")
    p.add_argument("--voxel-um", type=float, required=True)
    p.add_argument("--out", required=True)
    p.add_argument("--labels", default=None, help="also write the label image here")
    p.add_argument("--threshold", type=float, default=None, help="grey level (default Otsu)")
    p.add_argument("--radius-um", type=float, default=None, help="expected mean radius (default estimated)")
    p.add_argument("--dataset", default=None, help="HDF5 dataset of the stack (default /volume)")
    p.set_defaults(func=_segment)
    p = sub.add_parser("track", help="link particles between scans (mean-field predictor)")
    p.add_argument("scans", nargs="+", metavar="SCAN.csv")
    p.add_argument("--out", required=True)
    p.add_argument("--gate", type=float, default=0.8, help="gate in mean radii (default 0.8)")
    p.set_defaults(func=_track)
    p = sub.add_parser("analyse", help="mean-field analysis of tracks or of a DEM run file")
    p.add_argument("source", metavar="TRACKS.csv|RUN.h5")
    p.add_argument("--out", required=True)
    p.add_argument("--plot", default=None)
    p.add_argument("--plane", default="xz")
    p.add_argument("--amplify", type=float, default=1.0, help="magnify the non-affine part in the figure")
    p.add_argument("--threshold", type=float, default=0.5, help="flag threshold in mean radii")
    p.set_defaults(func=_analyse)
    args = ap.parse_args(argv)
    return args.func(args)
