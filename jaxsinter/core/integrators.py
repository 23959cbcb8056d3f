"""Time integrators of the step (:mod:`jaxsinter.core.engine`): how the rates of a step move the
configuration, and where CG starts each solve. A registry of small objects, chosen by
``StepOptions.integrator`` (static: a change recompiles).

Both advance positions and cell by d Theta times a rate per unit Theta, over the step that the
start's rates set (the geometric and Arrhenius limits of the engine):

* ``euler`` (default): the rates at the start of the step (first order; one solve per step);
* ``heun``: the mean of the rates at the start and at the end of the Euler step (explicit
  trapezoid; two solves per step, the second started from a guess of the end's rates). Second
  order on the free pair (tests/test_contact_pair.py); on the dp3D copper packing step 0.8 reaches
  Euler's zero-step limit (to 0.01 s of 1038.72 s) in 3.3x less time than Euler at 0.05
  (tests/test_engine_packing.py, notebooks/engine_checks/heun_step.py); on the fitter's
  polydisperse packing (rotations, neck moments) it is no cheaper than Euler at the fitter's
  accuracy (the same study), so Euler is the default. A Heun step records the iterations of
  both solves (``cg_iterations``) and the larger of their residuals (``cg_residual``).

With one Arrhenius mechanism the rates per unit Theta depend on the configuration only, so both
keep the path in Theta independent of the schedule; the end's solve takes the temperature, the
prescribed strain rates and the grain-growth factor at the end of the step.
"""
from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp


def _line(u, u_prev, steps, extrapolation, min_steps: int):
    """u + x (u - u_prev) once ``steps`` >= min_steps, else u (x = ``extrapolation``)."""
    x = jnp.where(steps >= min_steps, extrapolation, 0.0)
    return jax.tree_util.tree_map(lambda a, p: a + x * (a - p), u, u_prev)


class Integrator(NamedTuple):
    """first_guess(aux, extrapolation) -> CG's first guess for the rates at the start of the step;
    combine(u, start, info, aux, end_rates, extrapolation) -> (d(s, H)/dTheta that moves the step,
    rates kept as aux.u, rates kept as aux.u_prev, solver report of the step), where start is
    d(s, H)/dTheta at the start and end_rates(guess) -> (rates, report, d(s, H)/dTheta) solves at
    the end of the Euler step taken with u."""

    first_guess: Callable
    combine: Callable


def _euler_first_guess(aux, extrapolation):
    """u_n + x (u_n - u_(n-1)) from the last two steps' rates once two steps have been taken, else
    u_n (x = 1: the line through them, 0: the last step's rates). The rates change smoothly along
    the path, so the line's error is second order in the step where u_n's is first order: on the
    dp3D copper packing to 0.90 (no rotations) CG takes 13.5 instead of 19.0 iterations per step,
    with rotations to 0.75 18.6 instead of 24.0, on the same steps (tests/test_engine_solver.py
    compares such runs with the path solved to 1e-10). A poor guess costs iterations, not
    accuracy: CG stops on its residual, and starts from zero instead when the guess is worse."""
    return _line(aux.u, aux.u_prev, aux.steps, extrapolation, 2)


def _euler_combine(u, start, info, aux, end_rates, extrapolation):
    return start, u, aux.u, info


def _heun_first_guess(aux, extrapolation):
    """The last step's end rates (aux.u), solved at the Euler prediction of this step's start: a
    guess whose error is second order in the step."""
    return aux.u


def _heun_combine(u, start, info, aux, end_rates, extrapolation):
    # the end's guess: the line through the last start's rates (aux.u_prev) and this one's; the
    # trapezoid is taken in d(s, H)/dTheta, each at its own configuration
    u_end, info_end, end = end_rates(_line(u, aux.u_prev, aux.steps, extrapolation, 1))
    mean = jax.tree_util.tree_map(lambda a, b: 0.5 * (a + b), start, end)
    report = type(info)(info.iterations + info_end.iterations, jnp.maximum(info.residual, info_end.residual))
    return mean, u_end, u, report


INTEGRATORS = {"euler": Integrator(_euler_first_guess, _euler_combine),
               "heun": Integrator(_heun_first_guess, _heun_combine)}

# the longest step (max_delta_fraction) a run configuration accepts with each integrator: the
# longest measured accurate (Euler: 0.27 % at 0.2; Heun: 0.001 % at 0.8, on the dp3D packing)
MAX_DELTA_FRACTION = {"euler": 0.2, "heun": 0.8}
