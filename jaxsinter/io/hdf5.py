"""Incremental, resumable run files (HDF5, SI units).

Layout of a run file::

    /packing                  initial packing (packing_file.write_packing)
    /parameters/<leaf>        SinterParams leaves with a 'unit' attribute
    /observables/<name>       resizable 1-D float64, 'unit' attribute; attribute n_rows = complete rows
    /trajectory/time_s        (F,) s          /trajectory/positions_m (F, N, 3) m
    /trajectory/cell_m        (F, 3, 3) m     /trajectory/observable_rows (F,) rows written before frame
    /trajectory/radii_m, materials (static);  attribute n_frames = complete frames
    /checkpoint/<name>        (F, *shape) engine state per frame, or for a variable-length entry a
                              group: slot_0, slot_1 (1-D int64) and length (F,); frame k's entry is
                              slot_{k % 2}, of length[k] entries (the last two frames' only)
    attributes of /: config_json (the run configuration), checkpoint_spec_json, format

Every append ends with ``file.flush()`` and the counters (n_rows, n_frames) are written last, so a
run killed at any moment leaves a file whose counted rows and frames are complete; readers ignore
anything past the counters. A variable-length entry is written into the slot that the last complete
frame does not use, and no dataset is created or deleted as a run goes on (a kill during a flush
that adds and deletes group links can leave a damaged group heap). Files that kept the entry as one
dataset per frame are read, and converted when resumed. Resuming truncates the observables to the
rows that existed when the last frame was saved, since the engine restarts from that frame and
recomputes the rest.
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Mapping

import h5py
import numpy as np

from ..errors import InputError
from .packing_file import read_packing, write_packing
from ..core.grain_growth import GrainGrowth
from ..core.params import PairParams, SinterParams
from ..core.particles import Packing

FORMAT = "jaxsinter-run-1"
VARIABLE = None  # checkpoint_spec shape for a variable-length 1-D int64 entry (the last two frames' are kept)
SLOTS = ("slot_0", "slot_1")
PAIR_UNITS = {"gamma_s": "J/m^2", "log_delta_ref": "ln(m^6 J^-1 s^-1)", "Q_b": "J/mol", "psi": "rad", "eta": "1",
              "grain_k_ref": "1/s", "grain_Q_g": "J/mol"}
T_REF_UNIT = "K"
OBSERVABLE_CHUNK = 1024


# ---------------------------------------------------------------------------------------------
# small helpers
# ---------------------------------------------------------------------------------------------

def params_to_arrays(params: SinterParams) -> dict[str, np.ndarray]:
    """The leaves of ``params`` as float64 numpy arrays, by leaf name (see PAIR_UNITS, T_ref)."""
    leaves = {name: np.asarray(getattr(params.pair, name), dtype=np.float64) for name in PairParams._fields}
    leaves["T_ref"] = np.asarray(params.T_ref, dtype=np.float64)
    if params.grain is not None:
        leaves.update({f"grain_{name}": np.asarray(getattr(params.grain, name), dtype=np.float64)
                       for name in GrainGrowth._fields})
    return leaves


def params_from_arrays(leaves: Mapping[str, np.ndarray]) -> SinterParams:
    """Inverse of :func:`params_to_arrays` (numpy float64 leaves; wrap with jnp.asarray as needed)."""
    pair = PairParams(**{name: np.asarray(leaves[name], dtype=np.float64) for name in PairParams._fields})
    grain = None
    if "grain_k_ref" in leaves:
        grain = GrainGrowth(**{name: np.asarray(leaves[f"grain_{name}"], dtype=np.float64) for name in GrainGrowth._fields})
    return SinterParams(pair=pair, T_ref=np.asarray(leaves["T_ref"], dtype=np.float64), grain=grain)


def normalise_config(config: Mapping) -> str:
    """``config`` as a canonical JSON string (sorted keys); InputError if not JSON-serialisable."""
    try:
        return json.dumps(config, sort_keys=True, allow_nan=True)
    except (TypeError, ValueError) as err:
        raise InputError("config", repr(config)[:200], f"must be JSON-serialisable: {err}") from None


def normalise_spec(checkpoint_spec: Mapping) -> dict[str, tuple[tuple[int, ...] | None, str]]:
    """{name: (shape or VARIABLE, dtype string)} from {name: (shape, dtype)}; validated."""
    out = {}
    for name, entry in checkpoint_spec.items():
        if not (isinstance(entry, (tuple, list)) and len(entry) == 2):
            raise InputError(f"checkpoint_spec[{name!r}]", entry, "must be (shape, dtype)")
        shape, dtype = entry
        if "/" in name or not name:
            raise InputError("checkpoint_spec name", name, "must be a non-empty name without '/'")
        if shape is VARIABLE:
            if np.dtype(dtype) != np.int64:
                raise InputError(f"checkpoint_spec[{name!r}] dtype", str(dtype),
                                 "variable-length entries (shape None) must be int64")
            out[name] = (VARIABLE, "int64")
        else:
            out[name] = (tuple(int(d) for d in shape), np.dtype(dtype).str)
    return out


def spec_to_json(spec: Mapping) -> str:
    return json.dumps({k: [None if s is None else list(s), d] for k, (s, d) in spec.items()}, sort_keys=True)


def _differences(a: Mapping, b: Mapping, prefix: str) -> list[str]:
    """Dotted paths where two JSON-like trees differ."""
    if not (isinstance(a, Mapping) and isinstance(b, Mapping)):
        return [] if a == b else [prefix]
    out = []
    for key in sorted(set(a) | set(b), key=str):
        if key not in a or key not in b:
            out.append(f"{prefix}[{key!r}]")
        else:
            out += _differences(a[key], b[key], f"{prefix}[{key!r}]")
    return out


def _resizable(group: h5py.Group, name: str, shape: tuple[int, ...], dtype, chunk_rows: int) -> h5py.Dataset:
    """An empty dataset resizable along its first axis, chunked by ``chunk_rows`` frames/rows."""
    return group.create_dataset(name, shape=(0, *shape), maxshape=(None, *shape), dtype=dtype,
                                chunks=(chunk_rows, *shape) if shape else (chunk_rows,))


def append_rows(group: h5py.Group, name: str, data, start: int | None = None) -> None:
    """Write ``data`` (rows along axis 0) at row ``start`` (default: after the last row) of
    ``group[name]``, growing it as needed; a missing dataset is created resizable along axis 0,
    gzip-compressed (level 4, byte shuffle: the per-step observables of a 20 um film's sweep file
    take 42 % less). The one append rule of run files and sweep files."""
    data = np.asarray(data)
    if name not in group:
        group.create_dataset(name, shape=(0, *data.shape[1:]), maxshape=(None, *data.shape[1:]), dtype=data.dtype,
                             chunks=True, compression="gzip", compression_opts=4, shuffle=True)
    ds = group[name]
    start = ds.shape[0] if start is None else int(start)
    ds.resize(start + data.shape[0], axis=0)
    ds[start:start + data.shape[0]] = data


def overwrite(group: h5py.Group, name: str, value) -> None:
    """Write ``value`` into ``group[name]`` in place, creating it on first use (a 1-D one resizable,
    so its length may change): a state rewritten this way adds and removes no group links. The one
    rewrite rule of run files and sweep files."""
    value = np.asarray(value)
    if name not in group:
        if value.ndim == 1:
            group.create_dataset(name, data=value, maxshape=(None,), chunks=(4096,))
        else:
            group.create_dataset(name, data=value)
        return
    ds = group[name]
    if value.ndim == 1:
        ds.resize(value.size, axis=0)
    ds[...] = value


def truncate_rows(group: h5py.Group, n: int, names=None) -> None:
    """Drop the rows past ``n`` of the datasets ``names`` of ``group`` (default: all of them)."""
    for name in list(group) if names is None else names:
        if group[name].shape[0] > n:
            group[name].resize(n, axis=0)


def state_checkpoint_spec(n_particles: int) -> dict:
    """Checkpoint spec (name -> (shape, dtype)) of an engine state of ``n_particles``: the one
    checkpoint layout of run files and sweep files (fractional positions, cell m, time s, Theta
    m^6/J, keys i * N + j of the pairs ever in contact)."""
    return {"fractional_positions": ((n_particles, 3), "float64"), "cell_m": ((3, 3), "float64"),
            "time_s": ((), "float64"), "theta": ((), "float64"), "coarsening": ((), "float64"),
            "ever_contact_keys": (VARIABLE, "int64")}


def state_checkpoint(state, ever_keys) -> dict[str, np.ndarray]:
    """The checkpoint (layout :func:`state_checkpoint_spec`) of an engine State and its contact keys."""
    return {"fractional_positions": np.asarray(state.s, np.float64), "cell_m": np.asarray(state.H, np.float64),
            "time_s": np.asarray(float(np.asarray(state.t))), "theta": np.asarray(float(np.asarray(state.theta))),
            "coarsening": np.asarray(0.0 if state.coarsening is None else float(np.asarray(state.coarsening))),
            "ever_contact_keys": np.asarray(ever_keys, np.int64)}


def state_from_checkpoint(ck: Mapping):
    """(engine State, ever-contact keys) of a checkpoint written by :func:`state_checkpoint`."""
    import jax.numpy as jnp

    from ..core.engine import State

    state = State(jnp.asarray(ck["fractional_positions"]), jnp.asarray(ck["cell_m"]), jnp.asarray(ck["time_s"]),
                  jnp.asarray(ck["theta"]),
                  jnp.asarray(ck["coarsening"] if "coarsening" in ck else 0.0))  # files before grain growth: none
    return state, np.asarray(ck["ever_contact_keys"], np.int64)


# ---------------------------------------------------------------------------------------------
# writer
# ---------------------------------------------------------------------------------------------

class RunWriter:
    """Writes a run file incrementally; ``resume=True`` continues an existing one.

    Args:
      path: the run file (.h5).
      packing: the initial packing (stored under /packing; checked on resume).
      params: the :class:`SinterParams` of the run (SI; stored under /parameters; checked on resume).
      config: JSON-serialisable run configuration (checked on resume).
      observable_units: observable name -> unit string (e.g. {'time_s': 's', 'density': '1'}).
      checkpoint_spec: name -> (shape, dtype) of the engine state saved with each frame; shape
        ``None`` (:data:`VARIABLE`) for a variable-length 1-D int64 entry of which only the last is kept.
      resume: continue the file at ``path`` if it exists (after checking it matches), else create it.
      overwrite: replace an existing file when not resuming (otherwise that is an error).
    """

    def __init__(self, path, *, packing: Packing, params: SinterParams, config: Mapping,
                 observable_units: Mapping[str, str], checkpoint_spec: Mapping, resume: bool = False,
                 overwrite: bool = False):
        self.path = Path(path)
        self.packing = packing
        self.config_json = normalise_config(config)
        self.units = {str(k): str(v) for k, v in observable_units.items()}
        self.spec = normalise_spec(checkpoint_spec)
        self._params = params_to_arrays(params)
        if resume and self.path.exists():
            self.file = h5py.File(self.path, "a")
            try:
                self._check_matches()
                self._truncate_to_last_frame()
            except BaseException:
                self.file.close()
                raise
        else:
            if self.path.exists() and not overwrite:
                raise InputError("path", str(self.path), "run file exists; pass resume=True or overwrite=True")
            self.file = h5py.File(self.path, "w")
            self._create()
        self.flush()

    # -- creation and checks ------------------------------------------------------------------

    def _create(self) -> None:
        f, n = self.file, self.packing.n
        f.attrs["format"] = FORMAT
        f.attrs["config_json"] = self.config_json
        f.attrs["checkpoint_spec_json"] = spec_to_json(self.spec)
        write_packing(f.create_group("packing"), self.packing)
        par = f.create_group("parameters")
        for name, value in self._params.items():
            par.create_dataset(name, data=value).attrs["unit"] = PAIR_UNITS.get(name, T_REF_UNIT)
        obs = f.create_group("observables")
        obs.attrs["n_rows"] = 0
        for name, unit in self.units.items():
            if "/" in name or not name:
                raise InputError("observable_units name", name, "must be a non-empty name without '/'")
            _resizable(obs, name, (), np.float64, OBSERVABLE_CHUNK).attrs["unit"] = unit
        traj = f.create_group("trajectory")
        traj.attrs["n_frames"] = 0
        for name, shape, unit in (("time_s", (), "s"), ("positions_m", (n, 3), "m"), ("cell_m", (3, 3), "m")):
            _resizable(traj, name, shape, np.float64, 1 if shape else 256).attrs["unit"] = unit
        _resizable(traj, "observable_rows", (), np.int64, 256).attrs["unit"] = "1"
        traj.create_dataset("radii_m", data=self.packing.radii_m).attrs["unit"] = "m"
        traj.create_dataset("materials", data=self.packing.materials).attrs["unit"] = "1"
        ckpt = f.create_group("checkpoint")
        for name, (shape, dtype) in self.spec.items():
            if shape is VARIABLE:
                _create_slots(ckpt.create_group(name))
            else:
                _resizable(ckpt, name, shape, np.dtype(dtype), 1)

    def _check_matches(self) -> None:
        """Raise InputError naming the first stored item that differs from this writer's inputs."""
        f = self.file
        if f.attrs.get("format") != FORMAT:
            raise InputError("format", f.attrs.get("format"), f"{self.path} is not a {FORMAT} run file")
        stored = read_packing(f["packing"])
        for name in ("positions_m", "radii_m", "cell_m", "materials", "material_names"):
            a, b = getattr(stored, name), getattr(self.packing, name)
            if not np.array_equal(np.asarray(a), np.asarray(b)):
                raise InputError(f"packing.{name}", "differs", f"the packing stored in {self.path} is another one")
        for name, value in self._params.items():
            old = f["parameters"][name][...]
            if old.shape != value.shape or not np.array_equal(old, value):
                raise InputError(f"parameters.{name}", value.tolist(), f"stored value is {old.tolist()}")
        old_config = json.loads(f.attrs["config_json"])
        diffs = _differences(old_config, json.loads(self.config_json), "config")
        if diffs:
            raise InputError(diffs[0], "differs", f"stored config differs at {diffs}")
        old_units = {name: str(ds.attrs["unit"]) for name, ds in f["observables"].items()}
        if old_units != self.units:
            raise InputError("observable_units", self.units, f"stored observables are {old_units}")
        if f.attrs["checkpoint_spec_json"] != spec_to_json(self.spec):
            raise InputError("checkpoint_spec", spec_to_json(self.spec),
                             f"stored spec is {f.attrs['checkpoint_spec_json']}")

    def _truncate_to_last_frame(self) -> None:
        """Drop observable rows and partial frames written after the last complete frame."""
        frames = self.n_frames
        rows = int(self.file["trajectory/observable_rows"][frames - 1]) if frames else 0
        truncate_rows(self.file["observables"], rows)
        self.file["observables"].attrs["n_rows"] = rows
        truncate_rows(self.file["trajectory"], frames, ("time_s", "positions_m", "cell_m", "observable_rows"))
        for name, (shape, _) in self.spec.items():
            if shape is VARIABLE:
                group = self.file["checkpoint"][name]
                if "length" not in group:
                    _convert_per_frame_entry(group, frames)
                truncate_rows(group, frames, ("length",))
            else:
                truncate_rows(self.file["checkpoint"], frames, (name,))

    # -- counters -------------------------------------------------------------------------------

    @property
    def n_rows(self) -> int:
        """Complete observable rows in the file."""
        return int(self.file["observables"].attrs["n_rows"])

    @property
    def n_frames(self) -> int:
        """Complete frames in the file."""
        return int(self.file["trajectory"].attrs["n_frames"])

    # -- appends --------------------------------------------------------------------------------

    def append_observables(self, rows: Mapping[str, np.ndarray]) -> None:
        """Append rows: every declared observable, 1-D arrays of equal length (in its declared unit)."""
        if set(rows) != set(self.units):
            raise InputError("observables", sorted(rows),
                             f"must be exactly the declared names {sorted(self.units)}")
        arrays = {name: np.asarray(v, dtype=np.float64) for name, v in rows.items()}
        lengths = {name: a.shape for name, a in arrays.items()}
        first = next(iter(arrays.values())).shape
        if any(a.ndim != 1 for a in arrays.values()) or any(s != first for s in lengths.values()):
            raise InputError("observables shapes", lengths, "must be 1-D arrays of equal length")
        start = self.n_rows
        for name, a in arrays.items():
            append_rows(self.file["observables"], name, a, start)
        self.file["observables"].attrs["n_rows"] = start + first[0]
        self.flush()

    def append_frame(self, time_s: float, positions_m: np.ndarray, cell_m: np.ndarray,
                     checkpoint: Mapping[str, np.ndarray]) -> None:
        """Append a frame (time s, positions (N,3) m, cell (3,3) m) and the engine state to resume from it."""
        n, frame = self.packing.n, self.n_frames
        positions_m = np.asarray(positions_m, dtype=np.float64)
        cell_m = np.asarray(cell_m, dtype=np.float64)
        if positions_m.shape != (n, 3):
            raise InputError("positions_m", positions_m.shape, f"must have shape ({n}, 3)")
        if cell_m.shape != (3, 3):
            raise InputError("cell_m", cell_m.shape, "must have shape (3, 3)")
        time_s = float(time_s)
        if frame and not time_s > float(self.file["trajectory/time_s"][frame - 1]):
            raise InputError("time_s", time_s, "frame times must increase strictly")
        state = self._check_checkpoint(checkpoint)
        traj = self.file["trajectory"]
        for name, value in (("time_s", np.array([time_s])), ("positions_m", positions_m[None]),
                            ("cell_m", cell_m[None]), ("observable_rows", np.array([self.n_rows]))):
            append_rows(traj, name, value, frame)
        for name, value in state.items():
            if self.spec[name][0] is VARIABLE:
                _write_slot(self.file["checkpoint"][name], frame, value)
            else:
                append_rows(self.file["checkpoint"], name, value[None], frame)
        self.file.flush()
        traj.attrs["n_frames"] = frame + 1
        self.flush()

    def _check_checkpoint(self, checkpoint: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        if set(checkpoint) != set(self.spec):
            raise InputError("checkpoint", sorted(checkpoint), f"must hold exactly {sorted(self.spec)}")
        out = {}
        for name, (shape, dtype) in self.spec.items():
            value = np.asarray(checkpoint[name])
            if shape is VARIABLE:
                if value.ndim != 1 or not (value.size == 0 or np.issubdtype(value.dtype, np.integer)):
                    raise InputError(f"checkpoint[{name!r}]", (value.shape, str(value.dtype)),
                                     "must be a 1-D integer array")
                out[name] = value.astype(np.int64)
            else:
                if value.shape != shape:
                    raise InputError(f"checkpoint[{name!r}]", value.shape, f"must have shape {shape}")
                out[name] = value.astype(np.dtype(dtype))
        return out

    def last_checkpoint(self) -> dict[str, np.ndarray] | None:
        """Engine state of the last complete frame, or None when no frame was saved."""
        return _last_checkpoint(self.file)

    # -- lifetime ---------------------------------------------------------------------------------

    def flush(self) -> None:
        """Push everything to disk (so a killed run keeps what it computed)."""
        self.file.flush()

    def close(self) -> None:
        if self.file.id.valid:
            self.file.flush()
            self.file.close()

    def __enter__(self) -> "RunWriter":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.close()


def _last_checkpoint(f: h5py.File) -> dict[str, np.ndarray] | None:
    frames = int(f["trajectory"].attrs["n_frames"])
    if frames == 0:
        return None
    spec = json.loads(f.attrs["checkpoint_spec_json"])
    out = {}
    for name, (shape, _) in spec.items():
        node = f["checkpoint"][name]
        out[name] = _read_slot(node, frames - 1) if shape is None else node[frames - 1]
        if shape is not None and not shape:
            out[name] = np.asarray(out[name])
    return out


def _create_slots(group: h5py.Group) -> None:
    """The empty two-slot layout of a variable-length entry: slot_0, slot_1 and length."""
    for slot in SLOTS:
        _resizable(group, slot, (), np.int64, 4096)
    _resizable(group, "length", (), np.int64, 256)


def _write_slot(group: h5py.Group, frame: int, value: np.ndarray) -> None:
    """Frame ``frame``'s variable-length entry, into the slot the frame before does not use."""
    overwrite(group, SLOTS[frame % 2], value)
    append_rows(group, "length", np.array([value.size], np.int64), frame)


def _read_slot(group: h5py.Group, frame: int) -> np.ndarray:
    if "length" not in group:  # a file that kept one dataset per frame
        return group[str(frame)][...]
    value = group[SLOTS[frame % 2]][...]
    if value.size != int(group["length"][frame]):
        raise InputError("checkpoint length", int(group["length"][frame]), f"slot holds {value.size} entries")
    return value


def _convert_per_frame_entry(group: h5py.Group, frames: int) -> None:
    """Rewrite a one-dataset-per-frame entry (earlier files) in the two-slot layout; the frames
    before the last, whose entries were not kept, get length -1."""
    last = group[str(frames - 1)][...] if frames else np.zeros(0, np.int64)
    for key in list(group):
        del group[key]
    _create_slots(group)
    if frames > 1:
        append_rows(group, "length", np.full(frames - 1, -1, np.int64), 0)
    if frames:
        _write_slot(group, frames - 1, last.astype(np.int64))


# ---------------------------------------------------------------------------------------------
# reader
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class RunData:
    """Content of a run file (complete rows and frames only; SI units).

    Attributes:
      observables: name -> (R,) float64 array, in the unit of ``units[name]``.
      units: name -> unit string.
      times_s: (F,) frame times (s).
      positions_m: (F, N, 3) particle centres per frame (m).
      cells_m: (F, 3, 3) cell matrix per frame, columns are cell vectors (m).
      frame_observable_rows: (F,) observable rows written before each frame.
      packing: the initial packing.
      params: :class:`SinterParams` with numpy float64 leaves.
      config: the run configuration.
    """

    observables: dict[str, np.ndarray]
    units: dict[str, str]
    times_s: np.ndarray
    positions_m: np.ndarray
    cells_m: np.ndarray
    frame_observable_rows: np.ndarray
    packing: Packing
    params: SinterParams
    config: dict


def _open(path) -> h5py.File:
    path = Path(path)
    if not path.is_file():
        raise InputError("path", str(path), "run file not found")
    f = h5py.File(path, "r")
    if f.attrs.get("format") != FORMAT:
        f.close()
        raise InputError("format", None, f"{path} is not a {FORMAT} run file")
    return f


def read_run(path) -> RunData:
    """Read a run file written by :class:`RunWriter` (also one whose writer was killed)."""
    with _open(path) as f:
        rows, frames = int(f["observables"].attrs["n_rows"]), int(f["trajectory"].attrs["n_frames"])
        traj = f["trajectory"]
        return RunData(
            observables={name: ds[:rows] for name, ds in f["observables"].items()},
            units={name: str(ds.attrs["unit"]) for name, ds in f["observables"].items()},
            times_s=traj["time_s"][:frames], positions_m=traj["positions_m"][:frames],
            cells_m=traj["cell_m"][:frames], frame_observable_rows=traj["observable_rows"][:frames],
            packing=read_packing(f["packing"]),
            params=params_from_arrays({name: ds[...] for name, ds in f["parameters"].items()}),
            config=json.loads(f.attrs["config_json"]))


def last_checkpoint(path) -> dict[str, np.ndarray] | None:
    """Engine state saved with the last complete frame of the run file at ``path``, or None."""
    with _open(path) as f:
        return _last_checkpoint(f)


__all__ = ["FORMAT", "VARIABLE", "RunData", "RunWriter", "last_checkpoint", "overwrite", "params_from_arrays",
           "params_to_arrays", "read_run"]
