"""Recording a batch run on the host: the per-step rows of every variant (and their tangents), the
per-chunk health checks and progress bar, the final state of each variant as it leaves the batch,
and the assembly of one :class:`RunResult` per variant."""
from __future__ import annotations

from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..core import grain_growth
from ..core.engine import RunData, State, StepOptions
from ..core.particles import Packing, relative_density
from ..core.rate_problem import VOIGT
from ..core.schedule import schedule_segment
from .control import RunResult, StopCondition
from .health import StallCheck, StallDetector, check_chunk, limit_particles, limit_summary
from .neighbours import coordination, ever_keys_of


def record_columns(rec: dict) -> dict:
    """Flatten a (..., steps) record dict into named 1-D observables."""
    out = {}
    for k, v in rec.items():
        if k == "valid":
            continue
        v = np.asarray(v)
        if k == "strain":
            for a, ax in enumerate("xyz"):
                out[f"strain_{ax}{ax}"] = v[..., a]
        elif k == "stress_Pa":
            for a, comp in enumerate(VOIGT):
                out[f"stress_{comp}_Pa"] = v[..., a]
        else:
            out[k] = v
    return out


class Recorder:
    """Rows, step counts and final states of B variants, indexed by their original position."""

    def __init__(self, packings: Sequence[Packing], stops: Sequence[StopCondition], data: Sequence[RunData],
                 options: StepOptions, stall: StallCheck | None, on_chunk: Callable | None, progress: bool):
        B = len(packings)
        self.packings, self.stops, self.data, self.options, self.on_chunk = packings, stops, data, options, on_chunk
        self.rows = [dict() for _ in range(B)]
        self.tan_rows = [dict() for _ in range(B)]
        self.total_steps = np.zeros(B, int)
        self.max_steps = np.array([s.max_steps for s in stops])
        self.final = {}  # original index -> (state, ever keys, tangent) of a variant that left the batch
        self.stalls = StallDetector(stall, [p.radii_m for p in packings])
        self.held = ""
        self.bar = None
        if progress:
            from tqdm import tqdm
            self.bar = tqdm(total=100, unit="%", desc="sintering")

    def chunk(self, batch, rec, rec_t) -> np.ndarray:
        """Append a chunk's rows of every active variant, run the health checks; returns ``done``
        (batch order): the variant reached its stop condition or its ``max_steps``."""
        valid = np.asarray(rec["valid"])
        cols = record_columns(jax.device_get(rec))
        tcols = record_columns(jax.device_get(rec_t)) if rec_t is not None else None
        idx_np = np.asarray(batch.idx)
        for k, b in enumerate(batch.active):
            new = limit_particles({name: v[k][valid[k]] for name, v in cols.items()}, idx_np[k])
            st_k = batch.variant_state(k)
            for name, v in new.items():
                self.rows[b].setdefault(name, []).append(v)
            if tcols is not None:
                for name, v in tcols.items():
                    if np.asarray(v).dtype.kind == "f":
                        self.tan_rows[b].setdefault(name, []).append(np.asarray(v)[k][:, valid[k]])
            if self.on_chunk is not None and valid[k].any():
                self.on_chunk(b, new, st_k, ever_keys_of(k, batch.idx, batch.aux))
            self.total_steps[b] += valid[k].sum()
            # after on_chunk, so that a run file keeps the chunk that failed
            o = self.options
            check_chunk(b, new, st_k, o.cg_maxiter, o.cg_tol, o.cg_fixed_iterations)
            radii = self.packings[b].radii_m
            self.stalls.update(b, new, lambda: coordination(st_k, radii))
            self.held = limit_summary(new, radii) or self.held
        self._advance_bar()
        a = batch.active
        return np.asarray(batch.aux.done) | (self.total_steps[a] >= self.max_steps[a])

    def leave(self, batch, k):
        """Keep the final state, contact keys and tangent of batch position k."""
        tan = None if batch.tan is None else jax.tree_util.tree_map(lambda x: x[k], batch.tan)
        self.final[batch.active[k]] = (batch.variant_state(k), ever_keys_of(k, batch.idx, batch.aux), tan)

    def _advance_bar(self):
        if self.bar is None:
            return
        last = [r["relative_density"][-1][-1] if r.get("relative_density") and len(r["relative_density"][-1])
                else np.nan for r in self.rows]
        self.bar.set_postfix(density=f"{np.nanmean(last):.4f}", steps=int(self.total_steps.sum()),
                             step_set_by=self.held)
        frac = min(100, int(100 * np.mean([_progress(r, s, d) for r, s, d in zip(self.rows, self.stops, self.data)])))
        self.bar.update(max(0, frac - self.bar.n))

    def close(self):
        if self.bar is not None:
            self.bar.close()

    def results(self, ever_keys, n_rebuilds: int, n_reallocations: int, batch_sizes, tangents: bool):
        """One RunResult per variant (original order); the final state is the last row."""
        results = []
        for b, pk in enumerate(self.packings):
            obs = {k: np.concatenate(v) for k, v in self.rows[b].items()}
            st, ev_keys, final_t = self.final[b]
            obs = _append_final(obs, st, self.data[b])
            tang = None
            if tangents:
                tang = {k: np.concatenate(v, axis=1) for k, v in self.tan_rows[b].items()}
                tang = _append_final_tangent(tang, st, final_t, self.data[b])
            H = np.asarray(st.H)
            final_packing = Packing(np.asarray(st.s) @ H.T, pk.radii_m, H, pk.materials, pk.material_names)
            results.append(RunResult(obs, st, final_packing, int(self.total_steps[b]), n_rebuilds, n_reallocations,
                                     tang, final_t, np.union1d(ever_keys[b], ev_keys), tuple(batch_sizes)))
        return results


def _progress(rows, stop, data):
    if not rows.get("time_s"):
        return 0.0
    t = rows["time_s"][-1][-1] if len(rows["time_s"][-1]) else 0.0
    rho = rows["relative_density"][-1][-1] if len(rows["relative_density"][-1]) else 0.0
    f = 0.0
    if np.isfinite(float(data.t_end)):
        f = max(f, t / float(data.t_end))
    if stop.density is not None:
        rho0 = rows["relative_density"][0][0] if len(rows["relative_density"][0]) else rho
        f = max(f, (rho - rho0) / max(stop.density - rho0, 1e-12))
    return float(np.clip(f, 0, 1))
def _final_state_values(st: State, data: RunData):
    H = st.H
    rho = relative_density(H, data.radii)
    strain = jnp.log(jnp.linalg.norm(H, axis=0) / jnp.linalg.norm(data.H0, axis=0))
    out = dict(time_s=st.t, theta=st.theta, relative_density=rho, strain_xx=strain[0], strain_yy=strain[1],
               strain_zz=strain[2])
    if st.coarsening is not None:
        out["grain_size_ratio"] = grain_growth.size_ratio(st.coarsening)
    return out


def _append_final(obs, st, data):
    vals = _final_state_values(st, data)
    out = {}
    for k, v in obs.items():
        if k in vals:
            out[k] = np.append(v, float(vals[k]))
        elif k == "temperature_K":
            T, _, _ = schedule_segment(st.t, data.sched_t, data.sched_T)
            out[k] = np.append(v, float(T))
        else:
            out[k] = np.append(v, v[-1] if v.size else np.nan)
    return out


def _append_final_tangent(tang, st, st_t, data):
    def f(s):
        return _final_state_values(s, data)

    _, jv = jax.vmap(lambda t: jax.jvp(f, (st,), (t,)), out_axes=(None, 0))(st_t)
    out = {}
    for k, v in tang.items():
        if k in jv:
            out[k] = np.concatenate([v, np.asarray(jv[k])[:, None]], axis=1)
        else:
            out[k] = np.concatenate([v, v[:, -1:]], axis=1)
    return out


