"""Incremental HDF5 file of a sweep: every chunk of every variant is written as it ends.

A sweep can run for hours; a killed one keeps what it computed and ``resume=True``
continues it: finished variants are not run again, and a variant that was running starts
from its last checkpoint (the state after its last chunk). The initial packings are stored
in the file and read back on resume, not regenerated: a regenerated packing can differ in its
last bits from one machine, core count or XLA version to another.

Layout (in addition to the summary layout of :func:`jaxsinter.mlcc.sweep.write_sweep_h5`, written
when the whole sweep has ended)::

    attrs: format, config (JSON), vary (JSON), seeds, n_variants, complete (bool)
    /variants/<name>, /variants/seed        (B,) varied values, written at creation
    /runs/<b>/                              one group per variant b
        attrs: done, packing_sha256 (of the initial packing, checked on resume),
               and once done: discontinuity, final_density, n_holes, n_opened, n_steps, theta_ni
        packing/                            the initial packing (jaxsinter.io.packing_file layout;
                                            files written before it was stored lack it: resuming
                                            one regenerates the packings, checks their digests and
                                            stores them)
        observables/<name>                  (rows,) every step (units: simulate.OBSERVABLE_UNITS)
        chunks/time_s, chunks/discontinuity, chunks/relative_density
                                            (chunks + 1,) after every chunk (first row: green)
        checkpoint_0/, checkpoint_1/        the state after chunk k is written, in place, into
                                            checkpoint_{k % 2} (the last complete one is never
                                            touched), then attr n_checkpoints = k + 1: fractional
                                            positions (N,3), cell_m (3,3), time_s, theta,
                                            ever_contact_keys (k,); attrs n_steps, n_rows
                                            (files before the two slots: one checkpoint/ group);
                                            removed when the variant is done (resume state only)
        hole_areas_m2, final/positions_m, final/cell_m   once done

Resuming restarts the conjugate-gradient warm start from zero (the velocities are not
checkpointed), so a resumed variant agrees with an uninterrupted one to the solver
tolerance (``cg_tol``), not necessarily bitwise.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.hdf5 import append_rows, overwrite, state_checkpoint, state_checkpoint_spec, truncate_rows
from ..io.packing_file import read_packing, write_packing

FORMAT = "jaxsinter-sweep-2"
RESULT_NAMES = ("discontinuity", "final_density", "n_holes", "n_opened", "n_steps", "theta_ni")


def packing_digest(packing) -> str:
    """sha256 of the packing's positions, radii, cell and materials (identifies a regenerated packing)."""
    h = hashlib.sha256()
    for a in (packing.positions_m, packing.radii_m, packing.cell_m, packing.materials):
        h.update(np.ascontiguousarray(np.asarray(a, np.float64)).tobytes())
    return h.hexdigest()


@dataclass
class Checkpoint:
    """State of one variant after its last written chunk (SI: m, s, m^6/J)."""

    fractional_positions: np.ndarray
    cell_m: np.ndarray
    time_s: float
    theta: float
    ever_contact_keys: np.ndarray
    n_steps: int
    n_rows: int
    n_chunk_rows: int
    coarsening: float = 0.0  # (G/G0)^3 - 1 (1)


def stored_packings(path, n_variants: int) -> list | None:
    """The (B,) initial packings a sweep file holds, or None where there is no file, its number of
    variants is not ``n_variants`` (the identity check then names the difference) or a variant's
    packing is not stored (a file written before packings were stored)."""
    import h5py

    if not Path(path).exists():
        return None
    with h5py.File(path, "r") as f:
        if f.attrs.get("format") != FORMAT or int(f.attrs.get("n_variants", -1)) != n_variants:
            return None
        groups = [f["runs"][str(b)].get("packing") for b in range(n_variants)]
        if any(g is None for g in groups):
            return None
        return [read_packing(g) for g in groups]


def check_target(path, resume: bool, overwrite: bool) -> None:
    """An existing sweep file is continued (``resume``) or replaced (``overwrite``), never silently."""
    if Path(path).exists() and not (resume or overwrite):
        raise InputError("out", str(path), "sweep file exists; pass --resume to continue it or --overwrite")


class SweepFile:
    """Writes one sweep incrementally (layout: module docstring); ``resume=True`` reopens it.

    Args:
      path: the HDF5 file.
      config, vary, seeds: the sweep's identity (checked against the file on resume).
      variant_values: (B,) list of dicts of varied values; variant_seeds: (B,) packing seeds.
      packings: the (B,) initial packings (stored at creation; on resume their digests are checked
        against the file's, and those the file lacks are stored).
      resume: continue an existing file; overwrite: replace an existing file.
    """

    def __init__(self, path, config: dict, vary: dict, seeds: int, variant_values, variant_seeds, packings, *,
                 resume: bool = False, overwrite: bool = False):
        import h5py

        self.path = Path(path)
        ident = dict(config=json.dumps(config, sort_keys=True), vary=json.dumps(vary), seeds=int(seeds),
                     n_variants=len(packings))
        self.digests = [packing_digest(p) for p in packings]
        check_target(self.path, resume, overwrite)
        if resume and self.path.exists():
            self.f = h5py.File(self.path, "r+")
            if self.f.attrs.get("format") != FORMAT:
                raise InputError("out", str(self.path), f"not a resumable sweep file (format {self.f.attrs.get('format')!r})")
            for k, v in ident.items():
                have = self.f.attrs[k]
                have = have.item() if hasattr(have, "item") else have
                if have != v:
                    self.f.close()
                    raise InputError(f"resume: {k}", v, f"differs from the sweep in {self.path} ({have})")
            for b, dg in enumerate(self.digests):
                if self.f["runs"][str(b)].attrs["packing_sha256"] != dg:
                    self.f.close()
                    raise InputError(f"resume: packing of variant {b}", dg[:12],
                                     "regenerated packing differs from the one the file was started with "
                                     "(a large film's packing depends on the number of CPU cores it is packed "
                                     "on: resume under the core count the sweep started with)")
            for b, p in enumerate(packings):
                if "packing" not in self.f["runs"][str(b)]:
                    write_packing(self.f["runs"][str(b)].create_group("packing"), p)
            self.f.attrs["complete"] = False
        else:
            self.f = h5py.File(self.path, "w")
            for k, v in ident.items():
                self.f.attrs[k] = v
            self.f.attrs["format"] = FORMAT
            self.f.attrs["complete"] = False
            g = self.f.create_group("variants")
            for n in vary:
                g.create_dataset(n, data=np.array([v[n] for v in variant_values], float))
            g.create_dataset("seed", data=np.asarray(variant_seeds, int))
            runs = self.f.create_group("runs")
            for b, p in enumerate(packings):
                r = runs.create_group(str(b))
                r.attrs["done"] = False
                r.attrs["packing_sha256"] = self.digests[b]
                write_packing(r.create_group("packing"), p)
            self.f.flush()

    # ---- reading back -------------------------------------------------------------------------
    def is_done(self, b: int) -> bool:
        return bool(self.f["runs"][str(b)].attrs["done"])

    def checkpoint(self, b: int) -> Checkpoint | None:
        r = self.f["runs"][str(b)]
        written = int(r.attrs.get("n_checkpoints", 0))
        if written:
            c = r[f"checkpoint_{(written - 1) % 2}"]
        elif "checkpoint" in r:  # a file of the one-group layout
            c = r["checkpoint"]
        else:
            return None
        state = {name: c[name][()] for name in state_checkpoint_spec(0) if name in c}
        return Checkpoint(state["fractional_positions"], state["cell_m"], float(state["time_s"]),
                          float(state["theta"]), state["ever_contact_keys"].astype(np.int64),
                          int(c.attrs["n_steps"]), int(c.attrs["n_rows"]), int(c.attrs["n_chunk_rows"]),
                          float(state.get("coarsening", 0.0)))

    def prepare_resume(self, b: int, green: tuple[float, float, float]) -> Checkpoint | None:
        """Drop rows written after the last checkpoint; start the chunk series with ``green``
        (time_s, discontinuity, relative_density) when the variant has not started."""
        r = self.f["runs"][str(b)]
        ck = self.checkpoint(b)
        if ck is None:
            for name in ("observables", "chunks"):
                if name in r:
                    del r[name]
            ch = r.create_group("chunks")
            for name, v in zip(("time_s", "discontinuity", "relative_density"), green):
                append_rows(ch, name, [v])
        else:
            if "observables" in r:
                truncate_rows(r["observables"], ck.n_rows)
            truncate_rows(r["chunks"], ck.n_chunk_rows)
        self.f.flush()
        return ck

    def series(self, b: int) -> dict:
        r = self.f["runs"][str(b)]
        out = {k: r["observables"][k][()] for k in ("time_s", "temperature_K", "strain_xx")} if "observables" in r else {}
        out.update(chunk_time_s=r["chunks"]["time_s"][()], discontinuity=r["chunks"]["discontinuity"][()])
        return out

    def last_finite(self, b: int, name: str, newer=()) -> float:
        """Last finite value of observable ``name`` of variant b over the stored rows and ``newer``
        (a variant resumed after its last step produces no new rows, only a NaN-padded final row)."""
        r = self.f["runs"][str(b)]
        stored = r["observables"][name][()] if "observables" in r and name in r["observables"] else np.zeros(0)
        x = np.concatenate([stored, np.asarray(newer, float)])
        x = x[np.isfinite(x)]
        return float(x[-1]) if x.size else float("nan")

    def result(self, b: int) -> dict:
        """The stored results of a finished variant: RESULT_NAMES, hole_areas_m2, final positions and cell."""
        r = self.f["runs"][str(b)]
        out = {k: r.attrs[k] for k in RESULT_NAMES}
        out["hole_areas_m2"] = r["hole_areas_m2"][()]
        out["positions_m"] = r["final"]["positions_m"][()]
        out["cell_m"] = r["final"]["cell_m"][()]
        return out

    # ---- writing ------------------------------------------------------------------------------
    def write_chunk(self, b: int, rows: dict, chunk_row: tuple[float, float, float], state, ever_keys,
                    n_steps_total: int) -> None:
        """Append one chunk of variant b (observable rows, the tracker's row) and checkpoint its state."""
        r = self.f["runs"][str(b)]
        obs = r.require_group("observables")
        for k, v in rows.items():
            append_rows(obs, k, np.asarray(v))
        ch = r["chunks"]
        for name, v in zip(("time_s", "discontinuity", "relative_density"), chunk_row):
            append_rows(ch, name, [v])
        n_rows = obs["time_s"].shape[0]
        # into the slot the last complete checkpoint does not use; counted only once it is on disk
        written = int(r.attrs.get("n_checkpoints", 0))
        slot = r.require_group(f"checkpoint_{written % 2}")
        for name, value in state_checkpoint(state, ever_keys).items():
            overwrite(slot, name, value)
        slot.attrs["n_steps"] = int(n_steps_total)
        slot.attrs["n_rows"] = int(n_rows)
        slot.attrs["n_chunk_rows"] = int(ch["time_s"].shape[0])
        self.f.flush()
        r.attrs["n_checkpoints"] = written + 1
        self.f.flush()

    def finish(self, b: int, results: dict, hole_areas_m2, final_packing, final_row: dict) -> None:
        """Mark variant b done with its results (RESULT_NAMES), final packing and the observables
        row of its final state (``final_row``: name -> (1,) array)."""
        r = self.f["runs"][str(b)]
        obs = r.require_group("observables")
        for k, v in final_row.items():
            append_rows(obs, k, np.asarray(v))
        for k in RESULT_NAMES:
            r.attrs[k] = results[k]
        for name in ("hole_areas_m2", "final"):
            if name in r:
                del r[name]
        r.create_dataset("hole_areas_m2", data=np.asarray(hole_areas_m2, float))
        g = r.create_group("final")
        g.create_dataset("positions_m", data=np.asarray(final_packing.positions_m))
        g.create_dataset("cell_m", data=np.asarray(final_packing.cell_m))
        # a done variant is never resumed: its checkpoints (a quarter of a 20 um film's file) go
        for name in ("checkpoint_0", "checkpoint_1", "checkpoint"):
            if name in r:
                del r[name]
        r.attrs["n_checkpoints"] = 0
        r.attrs["done"] = True
        self.f.flush()

    def mark_complete(self) -> None:
        self.f.attrs["complete"] = True
        self.f.flush()

    def close(self) -> None:
        if self.f.id.valid:
            self.f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False
