"""Piecewise-linear temperature schedules (time in s, temperature in K).

A schedule is a list of breakpoints (t_k, T_k), t strictly increasing, T > 0 K. Between
breakpoints T is linear; after the last breakpoint T stays at its last value. Build one
from segments with :func:`from_segments` (ramps in K/min and holds in s).
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..errors import InputError

CELSIUS_SUSPICION_K = 250.0  # a sintering temperature below this is almost surely Celsius
CELSIUS_SINTERING_MAX_K = 400.0  # a sintering run whose maximum is below this (K) is almost surely Celsius


def schedule_segment(t, sched_t, sched_T):
    """(T (K), dT/dt (K/s), next breakpoint time (s)) at time t (s, scalar or array) of the
    piecewise-linear schedule with breakpoints (sched_t, sched_T); T stays at its last value
    beyond the last breakpoint, and repeated breakpoints (padding) have slope 0. The one T(t)
    rule: the engine's steps, :meth:`Schedule.temperature` and the MLCC film model use it."""
    K = sched_t.shape[0]
    k = jnp.clip(jnp.searchsorted(sched_t, t, side="right") - 1, 0, K - 2)
    t0, t1 = sched_t[k], sched_t[k + 1]
    T0, T1 = sched_T[k], sched_T[k + 1]
    slope = jnp.where(t1 > t0, (T1 - T0) / jnp.where(t1 > t0, t1 - t0, 1.0), 0.0)  # padded copies: 0
    beyond = t >= sched_t[-1]
    slope = jnp.where(beyond, 0.0, slope)
    T = jnp.where(beyond, sched_T[-1], T0 + slope * (t - t0))
    t_next = jnp.where(beyond, jnp.inf, jnp.where(t1 > t, t1, jnp.inf))
    return T, slope, t_next


@dataclasses.dataclass(frozen=True)
class Schedule:
    """Temperature schedule.

    Attributes:
      times_s: (K,) breakpoint times (s), strictly increasing, first one 0.
      temperatures_K: (K,) breakpoint temperatures (K), all > 0.
    """

    times_s: np.ndarray
    temperatures_K: np.ndarray

    def __post_init__(self):
        t = np.atleast_1d(np.asarray(self.times_s, dtype=np.float64))
        T = np.atleast_1d(np.asarray(self.temperatures_K, dtype=np.float64))
        if t.shape != T.shape or t.ndim != 1:
            raise InputError("schedule.times_s", t.shape, f"must match temperatures_K shape {T.shape}")
        if not np.isfinite(t).all():
            raise InputError("schedule.times_s", t.tolist(), "times must be finite")
        if not np.isfinite(T).all():
            raise InputError("schedule.temperatures_K", T.tolist(), "temperatures must be finite")
        if t.size > 1 and (np.diff(t) <= 0).any():
            k = int(np.argmax(np.diff(t) <= 0)) + 1
            raise InputError(f"schedule.times_s[{k}]", float(t[k]),
                             f"time must increase strictly (previous {t[k-1]!r} s)")
        if (T <= 0).any():
            k = int(np.argmax(T <= 0))
            raise InputError(f"schedule.temperatures_K[{k}]", float(T[k]),
                             "temperature must be > 0 K (absolute temperature in kelvin)")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "temperatures_K", T)

    @property
    def duration_s(self) -> float:
        return float(self.times_s[-1])

    def temperature(self, t_s):
        """T(t) in K at times t_s (s, from 0; jax-traceable), by :func:`schedule_segment`."""
        if self.times_s.size == 1:
            return jnp.full(jnp.shape(t_s), self.temperatures_K[0])
        return schedule_segment(jnp.asarray(t_s), jnp.asarray(self.times_s), jnp.asarray(self.temperatures_K))[0]

    def as_arrays(self):
        return jnp.asarray(self.times_s), jnp.asarray(self.temperatures_K)


def isothermal(T_K: float, duration_s: float) -> Schedule:
    """Constant temperature T_K (K) for duration_s (s)."""
    check_kelvin("T_K", T_K)
    if not duration_s > 0:
        raise InputError("duration_s", duration_s, "must be > 0 s")
    return Schedule(np.array([0.0, float(duration_s)]), np.array([T_K, T_K], dtype=float))


def from_segments(T_start_K: float, segments) -> Schedule:
    """Build a schedule from segments.

    Args:
      T_start_K: initial temperature (K).
      segments: sequence of dicts, each either
        ``{"ramp_K_per_min": r, "to_K": T}`` (linear ramp at r K/min, r > 0, to T) or
        ``{"hold_s": d}`` (constant temperature for d s).
    """
    check_kelvin("T_start_K", T_start_K)
    t, T = [0.0], [float(T_start_K)]
    for k, seg in enumerate(segments):
        keys = set(seg)
        if keys == {"hold_s"}:
            d = float(seg["hold_s"])
            if not d > 0:
                raise InputError(f"segments[{k}].hold_s", d, "hold duration must be > 0 s")
            t.append(t[-1] + d)
            T.append(T[-1])
        elif keys == {"ramp_K_per_min", "to_K"}:
            r = float(seg["ramp_K_per_min"])
            T1 = float(seg["to_K"])
            check_kelvin(f"segments[{k}].to_K", T1)
            if not r > 0:
                raise InputError(f"segments[{k}].ramp_K_per_min", r, "ramp rate must be > 0 K/min")
            if T1 == T[-1]:
                raise InputError(f"segments[{k}].to_K", T1, "ramp target equals current temperature; use hold_s")
            t.append(t[-1] + abs(T1 - T[-1]) / (r / 60.0))
            T.append(T1)
        else:
            raise InputError(f"segments[{k}]", sorted(keys),
                             "unknown segment keys; use {'ramp_K_per_min', 'to_K'} or {'hold_s'}")
    if len(t) < 2:
        raise InputError("segments", list(segments), "need at least one segment")
    return Schedule(np.array(t), np.array(T))


def check_kelvin(field: str, T) -> float:
    """Reject temperatures that are not plausible kelvin values for sintering."""
    T = float(T)
    if not np.isfinite(T) or T <= 0:
        raise InputError(field, T, "temperature must be a finite value > 0 K")
    if T < CELSIUS_SUSPICION_K:
        raise InputError(field, T, f"temperature below {CELSIUS_SUSPICION_K} K looks like Celsius; "
                         "give kelvin (K = degC + 273.15)")
    return T


def check_kelvin_series(field: str, T, sintering: bool = True) -> np.ndarray:
    """Reject a temperature history (K) that is not plausibly kelvin: a value <= 0 K, a first value
    below CELSIUS_SUSPICION_K, or (``sintering``) a maximum below CELSIUS_SINTERING_MAX_K. The
    same Celsius rule as :func:`check_kelvin`, for a column of values (rows counted from 1)."""
    T = np.asarray(T, dtype=np.float64)
    if (T <= 0).any():
        i = int(np.argmax(T <= 0))
        raise InputError(f"{field}[row {i + 1}]", float(T[i]),
                         "temperature must be > 0 K; looks like Celsius (K = degC + 273.15)")
    if T.size and T[0] < CELSIUS_SUSPICION_K:
        raise InputError(f"{field}[row 1]", float(T[0]), f"first temperature below {CELSIUS_SUSPICION_K:g} K "
                         "looks like Celsius; give kelvin (K = degC + 273.15)")
    if sintering and T.size and T.max() < CELSIUS_SINTERING_MAX_K:
        raise InputError(field, float(T.max()), f"maximum below {CELSIUS_SINTERING_MAX_K:g} K for a sintering run "
                         "looks like Celsius; give kelvin (K = degC + 273.15)")
    return T
