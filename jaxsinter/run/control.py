"""What a run is asked for and what it returns: the cell's boundary conditions (:class:`CellControl`),
when to stop (:class:`StopCondition`) and the recorded observables (:class:`RunResult`, units in
:data:`OBSERVABLE_UNITS`). Plain data, shared by the host driver, run files and configurations."""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..core.engine import State
from ..core.particles import Packing
from ..core.rate_problem import VOIGT
from ..core.schedule import Schedule
from ..errors import InputError
from .health import limit_table

OBSERVABLE_UNITS = {
    "time_s": "s",
    "temperature_K": "K",
    "theta": "m^6 J^-1 (int Delta_b (G0/G)^4 dt of material pair (0,0); G0/G = 1 without grain growth)",
    "relative_density": "1",
    "strain_xx": "1 (log strain of cell vector 1)",
    "strain_yy": "1 (log strain of cell vector 2)",
    "strain_zz": "1 (log strain of cell vector 3)",
    **{f"stress_{k}_Pa": "Pa (tension positive)" for k in VOIGT},
    "coordination": "1",
    "neck_ratio": "1 (mean a / min(R_i, R_j) over contacts)",
    "n_contacts": "1",
    "n_opened": "1",
    "dissipation_W": "W",
    "sintering_power_W": "W",
    "cg_iterations": "1",
    "cg_residual": "1",
    "dt_s": "s",
    "grain_size_ratio": "1 (G/G0, mean grain size over the initial one; 1 without grain growth)",
    "limit_kind": "1 (what set the step: index into engine.LIMIT_KINDS)",
    "limit_i": "1 (particle index of the pair or particle that set the step, -1 if none)",
    "limit_j": "1 (second particle of the pair that set the step, -1 if none)",
    "limit_excess": "1 (indentation rate of the limiting pair / its free-pair growth rate; nan if no pair)",
}


@dataclasses.dataclass(frozen=True)
class CellControl:
    """Per Voigt component (xx, yy, zz, yz, xz, xy): prescribed stress or prescribed strain rate.

    Attributes:
      stress_controlled: 6 bools; True = the component's stress is prescribed.
      stress_Pa: prescribed stresses (Pa, tension positive) where stress-controlled.
      strain_rate_per_s: constant prescribed strain rates (1/s) elsewhere, or
      strain_rate_times_s + strain_rate_history_per_s: a piecewise-linear history of the
        prescribed strain rates: times (K,) in s and rates (K, 6) in 1/s (e.g. the free shrinkage
        of the layers that constrain a film); constant beyond the last time.
      gas_closure_density, gas_closure_pressure_Pa: gas trapped in the pores that close at this
        relative density, at this pressure (Pa); from there on its Boyle's-law pressure adds a
        tension on the stress-controlled diagonal (:mod:`jaxsinter.core.gas`). None: no gas.
    """

    stress_controlled: tuple = (True,) * 6
    stress_Pa: tuple = (0.0,) * 6
    strain_rate_per_s: tuple = (0.0,) * 6
    strain_rate_times_s: tuple = ()
    strain_rate_history_per_s: tuple = ()
    gas_closure_density: float | None = None
    gas_closure_pressure_Pa: float = 0.0

    @staticmethod
    def free() -> "CellControl":
        """Free sintering: zero macroscopic stress in every component (cell deforms as a full matrix)."""
        return CellControl()

    @staticmethod
    def constrained_layer(normal: str = "z") -> "CellControl":
        """Constrained layer: zero in-plane strain rates (incl. in-plane shear), zero out-of-plane stresses."""
        axis = "xyz".index(normal)
        ctrl = tuple("xyz"[axis] in k for k in VOIGT)
        return CellControl(ctrl, (0.0,) * 6, (0.0,) * 6)

    def history(self):
        """(times (K,), rates (K, 6)) of the prescribed strain rates."""
        if self.strain_rate_times_s:
            t = np.asarray(self.strain_rate_times_s, float)
            r = np.asarray(self.strain_rate_history_per_s, float)
            if r.shape != (t.size, 6):
                raise InputError("cell.strain_rate_history_per_s", r.shape, f"must be ({t.size}, 6)")
            if t.size > 1 and (np.diff(t) <= 0).any():
                raise InputError("cell.strain_rate_times_s", t.tolist(), "times must increase strictly")
            if not np.isfinite(r).all():
                raise InputError("cell.strain_rate_history_per_s", r.tolist(), "rates must be finite")
            return t, r
        r = np.asarray(self.strain_rate_per_s, float)
        return np.array([0.0]), r[None, :]

    def gas_arrays(self, dtype):
        """(closure density, closure pressure Pa) as arrays; (1, 0): no gas (a null)."""
        if self.gas_closure_density is None:
            return jnp.asarray(1.0, dtype), jnp.asarray(0.0, dtype)
        rc, pc = self.gas_closure_density, self.gas_closure_pressure_Pa
        if not 0 < rc < 1:
            raise InputError("cell.gas_closure_density", rc, "relative density must be in (0, 1)")
        if not (np.isfinite(pc) and pc >= 0):
            raise InputError("cell.gas_closure_pressure_Pa", pc, "must be a finite pressure >= 0 Pa")
        return jnp.asarray(float(rc), dtype), jnp.asarray(float(pc), dtype)

    def arrays(self, dtype):
        return (jnp.asarray(np.array(self.stress_controlled, dtype=float), dtype),
                jnp.asarray(np.array(self.stress_Pa, dtype=float), dtype))


@dataclasses.dataclass(frozen=True)
class StopCondition:
    """Stop at relative density >= ``density`` or time >= ``time_s`` (s), whichever first.

    ``time_s=None`` means the end of the schedule unless a density is given (then the last
    temperature is held until the density is reached, at most ``max_steps`` steps).
    """

    density: float | None = None
    time_s: float | None = None
    max_steps: int = 200_000

    def t_end(self, schedule: Schedule) -> float:
        if self.time_s is not None:
            if not self.time_s > 0:
                raise InputError("stop.time_s", self.time_s, "must be > 0 s")
            return float(self.time_s)
        if self.density is not None:
            if not 0 < self.density < 1:
                raise InputError("stop.density", self.density, "relative density must be in (0, 1)")
            return float("inf")
        return schedule.duration_s


@dataclasses.dataclass
class RunResult:
    """Observables (name -> (steps,) arrays, units in OBSERVABLE_UNITS), final state and tangents.

    Row k holds step k's values at its start; the last row is the state after the last step. In
    that row the state's own values (time, temperature, Theta, density, strains, grain size) are
    the final state's; the others (stress, contacts, neck ratio, powers, solver and step-limit
    records) are the previous row's again: they come with a solve, and none is made after the last
    step. Read them as ``observables[name][:-1]``.

    ``tangents`` (when requested) maps observable name -> (directions, steps) derivatives, and
    ``final_tangent`` is the State tangent (leading axis of directions).
    """

    observables: dict
    final_state: State
    final_packing: Packing
    n_steps: int
    n_rebuilds: int
    n_reallocations: int
    tangents: dict | None = None
    final_tangent: State | None = None
    ever_contact_keys: np.ndarray | None = None
    batch_sizes: tuple = ()  # sizes the vmapped batch ran at (it shrinks as variants finish)

    def at_times(self, times_s, name="relative_density"):
        """Linear interpolation of an observable at given times (s)."""
        return np.interp(times_s, self.observables["time_s"], self.observables[name])

    def step_limits(self) -> dict:
        """{(limit kind, size class of the limiting pair): share of steps} (health.limit_table)."""
        return limit_table(self.observables, self.final_packing.radii_m)
