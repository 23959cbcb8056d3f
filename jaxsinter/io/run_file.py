"""Run a configuration while writing its HDF5 run file incrementally; resume a killed run.

Every chunk appends its observables; every ``frame_every_chunks`` chunks a trajectory frame
and a checkpoint (fractional positions, cell, time, Theta and the keys of every pair that
ever touched) are written and flushed, so a killed run keeps all it computed and
``resume=True`` continues from the last frame.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from .config import RunConfig
from ..core.engine import State
from .hdf5 import RunWriter, state_checkpoint, state_checkpoint_spec, state_from_checkpoint
from ..run.control import OBSERVABLE_UNITS, RunResult
from ..run.simulate import simulate


def _config_json(cfg: RunConfig) -> dict:
    return {"raw": cfg.raw, "options": cfg.options._asdict(), "stop": dataclasses.asdict(cfg.stop),
            "cell": dataclasses.asdict(cfg.cell),
            "schedule": {"times_s": cfg.schedule.times_s.tolist(), "temperatures_K": cfg.schedule.temperatures_K.tolist()}}


def run_to_file(cfg: RunConfig, out_path, *, resume: bool = False, overwrite: bool = False,
                progress: bool = False) -> RunResult:
    """Simulate ``cfg`` and write ``out_path`` (see module docstring). Returns the RunResult."""
    N = cfg.packing.n
    spec = state_checkpoint_spec(N)
    conf = _config_json(cfg)
    conf["options"]["dt_max_s"] = str(conf["options"]["dt_max_s"])
    writer = RunWriter(out_path, packing=cfg.packing, params=cfg.params, config=conf,
                       observable_units=OBSERVABLE_UNITS, checkpoint_spec=spec, resume=resume, overwrite=overwrite)
    initial_state, ever = None, None
    ck = writer.last_checkpoint() if resume else None
    if ck is not None:
        initial_state, ever = state_from_checkpoint(ck)
    counter = {"chunks": 0}

    def on_chunk(b, rows, state, ever_keys):
        writer.append_observables({k: rows[k] for k in OBSERVABLE_UNITS})
        counter["chunks"] += 1
        if counter["chunks"] % cfg.frame_every_chunks == 0:
            _frame(writer, state, ever_keys)

    with writer:
        res = simulate(cfg.packing, cfg.params, cfg.schedule, cfg.cell, cfg.stop, cfg.options,
                       progress=progress, on_chunk=on_chunk, initial_state=initial_state,
                       initial_ever_keys=ever)
        # the state after the last step (simulate appends it as the last row of its observables)
        writer.append_observables({k: np.asarray(res.observables[k][-1:]) for k in OBSERVABLE_UNITS})
        _frame(writer, res.final_state, res.ever_contact_keys)
    return res


def _frame(writer: RunWriter, state: State, ever_keys):
    s = np.asarray(state.s)
    H = np.asarray(state.H)
    if writer.n_frames and not float(state.t) > float(writer.file["trajectory/time_s"][writer.n_frames - 1]):
        return
    writer.append_frame(float(state.t), s @ H.T, H, state_checkpoint(state, ever_keys))
