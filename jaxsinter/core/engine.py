"""One inertia-free sintering step and compiled chunks of steps (pure functions).

Time integration (docs/physics.md §2.3): at each step the rate problem of
:mod:`jaxsinter.core.rate_problem` is solved for the velocities per unit reduced time
Theta = int Delta_b^(00)(T(t)) dt (pair (0, 0) of the materials is the reference
mechanism), then explicit Euler advances positions and cell by d Theta. The step is the
largest that satisfies all of

* geometry: every contact's indentation, and every approaching non-contact's gap, changes by
  at most ``max_delta_fraction * max(|delta|, delta_floor_fraction * R_f)`` (a receding
  non-contact cannot form a contact within one step, so it sets no limit; with
  ``gaps_close_freely`` an approaching non-contact may close its gap in one step and touch with
  at most the indentation a contact's first step may reach, ``max_delta_fraction *
  delta_floor_fraction * R_f``: it carries no force until it touches, so its approach needs no
  accuracy of its own; the MLCC study turns it on: gaps held most steps of its wide films),
  R_f = max(R*, R_rep) with R_rep the R* of the packing's volume-weighted mean radius
  (:func:`step_floor_radius`;
  ``packing_floor=False``: the former criterion, R_f = R*), and no particle moves
  (non-affinely) more than a tenth of the neighbour-list skin;
* Arrhenius: ln Delta_ref changes by at most ``max_dln_delta`` (Simpson quadrature of
  d Theta stays exact to ~1e-6) and ln(Delta_c / Delta_ref) of any other material pair
  by at most ``max_dln_ratio`` (the only place where heating rate enters geometry);
* the next schedule breakpoint (landed on exactly), the end time, ``dt_max_s``.

With one Arrhenius mechanism every velocity is Delta_b(T) times a function of the
configuration, so the path in Theta does not depend on the schedule (Master Sintering
Curve), and this scheme keeps that property exactly: the schedule only maps Theta to t.
Trapped gas (``RunData.gas_*``, :mod:`jaxsinter.core.gas`) adds the pressure p_gas(rho) of the
closed pores to the stress-controlled diagonal of the applied stress. Per unit Theta the rate
problem balances forces that do not depend on temperature (sintering forces, stresses) against
drags proportional to 1 / Delta_b, so the path in Theta stays schedule-independent as long as the
added stress depends on the configuration only: p_gas(rho) does. The gas pressure is not
Arrhenius; a p_gas that followed the temperature (p ~ T at fixed pore volume, left out here) or
the time would make the path depend on the schedule.

Why this step (measured; Cu, 1323 K, to density 0.70, lognormal sigma 1.0 about a 30 µm median
truncated at size ratios 1-8, N = 100; notebooks/engine_checks/size_ratio_steps.py and
tests/test_size_ratio.py). With the pair's own R* in the floor, steps grew with the spread of
sizes: 832 steps monodisperse, 1 014 at ratio 4, 1 880 at ratio 8 (2.3x; at N = 400, sigma 0.35:
1 175 monodisperse, 1 992 at ratio 4). The steps were set by necks near the floor (new and young
contacts; ``limit_excess`` median 0.05-0.2: not fast free necks but small allowed changes) of
pairs of about the median R* (limiting R* / median R* 0.7-1.8), each held to its own relative
accuracy although the density is carried by the volume-weighted sizes. With the floor on R_rep,
ratio 8 takes 1 436 steps (1.7x monodisperse) and halving the step moves the density by less than
1e-3 at every saved time and ratio (tests/test_size_ratio.py; 1.2e-4 at ratio 8 against a halved
run of the W-method below); a monodisperse packing has R_rep = R* and keeps its steps.

Rejected, measured on the same ratio-8 run: a linearly implicit (W-method) Euler step in the
indentations, c_n -> c_n + h max(0, c_n' d delta/dTheta + f_s') with c_n' = 2 c_n / delta and
f_s' = -pi gamma_s sin(psi/2) 2 R* / a (the same SPD rate problem; rates and h lagged from the
previous step, one solve per step). On top of the wider floor it saved 2 % of the steps (1 404),
and the lag breaks exact derivatives: d rho / d ln Delta_ref from reverse mode differed from
central differences by 4.5 % on the alumina packing of tests/test_engine_reverse.py (the
implicit coefficient of the step that lands on the stop time carries h's dependence on the
parameters, which a lagged, gradient-stopped h does not see). Why the explicit step copes with
the wider floor (an argument; the must-show is the step-halving test): a free neck's
d delta/dTheta = k / delta^2 falls as delta grows, so a step past the accuracy bound overshoots
and the following steps grow the neck more slowly, without a change of sign.

Contact rules (memoryless, geometric): a listed pair is a contact while delta > 0;
its neck follows a^2 = 4 R* delta with the current delta, which includes the initial
overlap of the packing; a neck pulled apart shrinks with delta and the contact opens at
delta <= 0 (de-sintering, counted as "opened"); a pair that comes to delta > 0 forms a new
contact. Rotations enter as unknown spins (on by default); orientations carry no state.

Neck moments (``StepOptions.neck_bending``, on by default; :mod:`jaxsinter.core.contact`) resist
rolling and twisting at each neck. Without them a particle hanging on one small neck rolls
against the regularising drag alone, and the explicit step is held by the pairs that its
motion drives (measured on a sub-micron alumina powder, N = 120: Theta per step 100x shorter,
238 instead of 62 CG iterations per step, density 0.587 -> 0.589 in 600 steps). Each step
records what set it (``limit_kind``, see :func:`step_limit`), so the host can report it and
stop a stalled run (:mod:`jaxsinter.run.health`).
"""
from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from . import contact, gas, grain_growth
from . import rate_problem as rp
from .integrators import INTEGRATORS
from .params import R_GAS, SinterParams, log_delta_b_centred
from .particles import relative_density
from .schedule import schedule_segment


class StepOptions(NamedTuple):
    """Numerical options (hashable). The switches and counts are static (a change recompiles); the
    numbers of :data:`NUMERIC_OPTIONS` (step fractions, tolerance, Arrhenius step limits, dt_max_s s,
    the warm start's extrapolation)
    reach a compiled chunk as data (:class:`RunData` ``numerics``), so runs that differ only in them
    share one compilation: a step-halving or tolerance study compiles once."""

    rotations: bool = True
    neck_bending: bool = True  # neck bending / twisting moments (contact.py); act only with rotations
    max_delta_fraction: float = 0.05
    delta_floor_fraction: float = 0.01
    packing_floor: bool = True  # delta floor on max(R*, packing's volume-weighted R*), else on R* (docstring)
    gaps_close_freely: bool = False  # True: an approaching gap may close in one step (MLCC study; docstring)
    cg_tol: float = 1e-6
    cg_maxiter: int = 2000
    cg_fixed_iterations: int = 0  # > 0: exactly this many CG iterations per step (batch-deterministic)
    # CG's first guess u_n + x (u_n - u_(n-1)) from the last two steps' rates (warm_start): 1 =
    # the line through them, 0 = the last step's rates
    warm_start_extrapolation: float = 1.0
    regularisation: float = 1e-9
    max_dln_delta: float = 0.25
    max_dln_ratio: float = 0.05
    dt_max_s: float = float("inf")
    chunk_steps: int = 200
    # (bx, by, bz) > 0: CG's block-Jacobi preconditioner gains the coarse correction of the rigid
    # translations of the particles in each box of this grid of the cell (rate_problem.
    # coarse_translations; wide films); () = block-Jacobi alone
    coarse_bins: tuple = ()
    # how the step's rates move the configuration: "euler" (one solve per step) or "heun" (the
    # mean of the start's and the end's rates, two solves; jaxsinter.core.integrators)
    integrator: str = "euler"


NUMERIC_OPTIONS = ("max_delta_fraction", "delta_floor_fraction", "cg_tol", "regularisation", "max_dln_delta",
                   "max_dln_ratio", "dt_max_s", "warm_start_extrapolation")


class StepNumerics(NamedTuple):
    """The numbers among :class:`StepOptions` (:data:`NUMERIC_OPTIONS`) as arrays: traced data of a
    chunk instead of constants compiled into it (dt_max_s in s, the others dimensionless)."""

    max_delta_fraction: jnp.ndarray
    delta_floor_fraction: jnp.ndarray
    cg_tol: jnp.ndarray
    regularisation: jnp.ndarray
    max_dln_delta: jnp.ndarray
    max_dln_ratio: jnp.ndarray
    dt_max_s: jnp.ndarray
    warm_start_extrapolation: jnp.ndarray


def step_numerics(opts: StepOptions, dtype=jnp.float64) -> StepNumerics:
    """The numeric options of ``opts``, as arrays for :class:`RunData` ``numerics``."""
    return StepNumerics(*(jnp.asarray(getattr(opts, k), dtype) for k in NUMERIC_OPTIONS))


def compiled_options(opts: StepOptions) -> StepOptions:
    """``opts`` with its numeric options at their defaults: what a chunk that reads them from
    :class:`RunData` ``numerics`` is compiled for (one chunk for every value of them)."""
    return opts._replace(**{k: StepOptions._field_defaults[k] for k in NUMERIC_OPTIONS})


class RunData(NamedTuple):
    """Per-run arrays that are not differentiated (SI units).

    radii (N,) m; materials (N,) int; sched_t (K,) s, sched_T (K,) K; t_end s; rho_stop (1);
    free_mask (6,) 1 = stress-controlled component, 0 = prescribed strain rate;
    sigma_ext (6,) Pa tension positive; strain_rate (Ks,6) 1/s for prescribed components at
    times strain_rate_t (Ks,) s, linear in between and constant beyond;
    H0 (3,3) m initial cell; r_contact, skin (m) neighbour-list cutoff and skin;
    opened_outside: ever-touching pairs that are no longer in the list (host count);
    gas_closure_density (1), gas_closure_pressure (Pa): trapped gas in closed pores
    (:mod:`jaxsinter.core.gas`); None (the default) = no gas, the step without the gas term.
    numerics: the step's numeric options (:func:`step_numerics`, traced); None (the default) = the
    values of the StepOptions the step was made with, compiled in.
    """

    radii: jnp.ndarray
    materials: jnp.ndarray
    sched_t: jnp.ndarray
    sched_T: jnp.ndarray
    t_end: jnp.ndarray
    rho_stop: jnp.ndarray
    free_mask: jnp.ndarray
    sigma_ext: jnp.ndarray
    strain_rate: jnp.ndarray
    strain_rate_t: jnp.ndarray
    H0: jnp.ndarray
    r_contact: jnp.ndarray
    skin: jnp.ndarray
    opened_outside: jnp.ndarray
    gas_closure_density: jnp.ndarray | None = None
    gas_closure_pressure: jnp.ndarray | None = None
    numerics: StepNumerics | None = None


class State(NamedTuple):
    """Differentiable state: fractional positions s (N,3), cell H (3,3) m, time t (s), Theta (m^6/J),
    coarsening (G/G0)^3 - 1 (1, :mod:`jaxsinter.core.grain_growth`; None is read as 0)."""

    s: jnp.ndarray
    H: jnp.ndarray
    t: jnp.ndarray
    theta: jnp.ndarray
    coarsening: jnp.ndarray | None = None


class Aux(NamedTuple):
    """Non-differentiable state: the last two steps' rates (CG's warm start), contact memory,
    neighbour reference, flags."""

    u: rp.Unknowns
    u_prev: rp.Unknowns
    ever: jnp.ndarray
    s_ref: jnp.ndarray
    H_ref: jnp.ndarray
    done: jnp.ndarray
    frozen: jnp.ndarray
    steps: jnp.ndarray


def log_delta(T, params: SinterParams):
    """(M,M) ln Delta_b(T) of every material pair (ln m^6 J^-1 s^-1)."""
    p = params.pair
    return log_delta_b_centred(T, p.log_delta_ref, p.Q_b, params.T_ref)


def upper_triangular_rate(D):
    """L = D + W with W antisymmetric such that L is upper triangular (keeps H upper triangular)."""
    return jnp.triu(D) + jnp.triu(D, 1)


def skin_exhausted(s, H, s_ref, H_ref, r_contact, skin):
    """True when a pair outside the list could have come within the contact cutoff.

    Pair vectors change by at most 2 max_i |H ds_i| + ||F - I|| |l| with F = H H_ref^-1; a
    pair listed out at |l_ref| > r_c + skin stays beyond r_c while
    (r_c + 2 m) / (1 - ||F - I||) <= r_c + skin.
    """
    ds = s - s_ref
    ds = ds - jnp.round(ds)
    m = jnp.max(jnp.linalg.norm(ds @ H.T, axis=-1))
    F = H @ jnp.linalg.inv(H_ref)
    phi = jnp.linalg.norm(F - jnp.eye(3, dtype=H.dtype))
    return (phi >= 1.0) | ((r_contact + 2.0 * m) / (1.0 - phi) > r_contact + skin * 0.98)


def make_step(opts: StepOptions):
    """Build the pure step function ``step(state, aux, params, data, pairs) -> (state, aux, record)``;
    pairs: the neighbour list as a :class:`rate_problem.PairList` (with or without its ends table)."""

    if opts.integrator not in INTEGRATORS:
        raise ValueError(f"StepOptions.integrator = {opts.integrator!r}: expected one of {sorted(INTEGRATORS)}")
    integrator = INTEGRATORS[opts.integrator]

    def step(state: State, aux: Aux, params: SinterParams, data: RunData, pairs: rp.PairList):
        N = state.s.shape[0]
        dtype = state.s.dtype
        T, slope, t_next = schedule_segment(state.t, data.sched_t, data.sched_T)
        lnD = log_delta(T, params)  # (M, M)
        ln_ref = lnD[0, 0]
        growth = GrowthMap(params, state, T, slope)
        D_ref = jnp.exp(ln_ref) * growth.factor(0.0)  # dTheta/dt now (m^6 J^-1 s^-1)
        rho = relative_density(state.H, data.radii)
        volume = jnp.abs(jnp.linalg.det(state.H))
        frozen = aux.frozen | skin_exhausted(state.s, state.H, aux.s_ref, aux.H_ref, data.r_contact, data.skin)
        done = aux.done | (rho >= data.rho_stop) | (state.t >= data.t_end)
        idle = done | frozen
        num = opts if data.numerics is None else data.numerics  # the numeric options, by name
        pp = params.pair

        def rates_at(s, H, T_at, t_at, D_ref_at, x0):
            """The rates per unit Theta (and the contacts, regularisation and solver report) of
            configuration (s, H) at temperature T_at (K), time t_at (s), dTheta/dt = D_ref_at."""
            return _rates(opts, num, params, data, pairs, s, H, T_at, t_at, D_ref_at, x0)

        u, info, c, eps, sigma_ext, pair_coeff = rates_at(state.s, state.H, T, state.t, D_ref,
                                                          integrator.first_guess(aux, num.warm_start_extrapolation))
        L_ref = reference_length(state.H)
        n_active = jnp.sum(c.active)
        floor_radius = step_floor_radius(c, data.radii, opts.packing_floor)
        # Arrhenius, breakpoint and end-time limits (in time; they do not depend on the rates)
        dlnD_dT = jnp.abs(pp.Q_b[0, 0] / (R_GAS * T**2) - 1.0 / T)
        dln_ratio_dT = jnp.max(jnp.abs(pp.Q_b - pp.Q_b[0, 0])) / (R_GAS * T**2)
        aslope = jnp.abs(slope)
        dt_T1 = jnp.where(aslope * dlnD_dT > 0, num.max_dln_delta / jnp.where(aslope * dlnD_dT > 0, aslope * dlnD_dT, 1.0), jnp.inf)
        dt_T2 = jnp.where(aslope * dln_ratio_dT > 0,
                          num.max_dln_ratio / jnp.where(aslope * dln_ratio_dT > 0, aslope * dln_ratio_dT, 1.0), jnp.inf)
        later = data.strain_rate_t > state.t
        t_next_rate = jnp.min(jnp.where(later, data.strain_rate_t, jnp.inf))
        t_next = jnp.minimum(t_next, t_next_rate)
        dt_break = t_next - state.t
        dt_stop = data.t_end - state.t

        # Simpson quadrature of dTheta/dt = Delta_ref (G0/G)^4 over a step of length tau (T linear within it)
        def D_at(tau):
            return jnp.exp(log_delta(T + slope * tau, params)[0, 0]) * growth.factor(tau)

        def simpson(tau):
            return tau / 6.0 * (D_at(0.0) + 4.0 * D_at(0.5 * tau) + D_at(tau))

        # step length from geometry, in Theta
        g = rp.contact_velocity(u, c, L_ref, opts.rotations)
        ddelta = -rp.dot3(g, c.n)
        pair_limits = geometric_limits(ddelta, c, floor_radius, num.max_delta_fraction, num.delta_floor_fraction,
                                       opts.gaps_close_freely)
        k_pair = jnp.argmin(pair_limits)
        dtheta_pair = pair_limits[k_pair]
        # no particle moves (non-affinely) more than a tenth of the neighbour-list skin per step
        speeds_sq = rp.dot3(u.w, u.w)
        k_fast = jnp.argmax(speeds_sq)
        speed_sq = speeds_sq[k_fast]
        speed = jnp.sqrt(jnp.where(speed_sq > 0, speed_sq, 1.0)) * (speed_sq > 0)
        dtheta_skin = jnp.where(speed > 0, 0.1 * data.skin / jnp.where(speed > 0, speed, 1.0), jnp.inf)
        dtheta_geo = jnp.minimum(dtheta_pair, dtheta_skin)
        dt_geo = jnp.where(jnp.isfinite(dtheta_geo), dtheta_geo / D_ref, jnp.inf)
        # the geometric step is a step in Theta; its duration solves simpson(dt) = dtheta_geo
        # (two fixed-point corrections of dt = dtheta / Delta_ref(T); ln Delta changes < 0.25)
        finite = jnp.isfinite(dt_geo)
        dg, dth = jnp.where(finite, dt_geo, 1.0), jnp.where(finite, dtheta_geo, 1.0)
        dg = dg * dth / simpson(dg)
        dg = dg * dth / simpson(dg)
        dt_geo = jnp.where(finite, dg, jnp.inf)
        limits = jnp.stack([dt_geo, dt_T1, dt_T2, dt_break, dt_stop, jnp.asarray(num.dt_max_s, dtype),
                            growth.max_step(num.max_dln_delta)])
        dt = jnp.min(limits)
        dt = jnp.where(idle, 0.0, dt)
        limit = step_limit(jnp.argmin(limits), dtheta_pair <= dtheta_skin, c, k_pair, k_fast, ddelta, pair_coeff,
                           data.materials, num.delta_floor_fraction)
        geometric = dt == dt_geo
        # geometric steps advance Theta by exactly dtheta_geo, which does not depend on the
        # Arrhenius parameters of a single mechanism (so their tangents carry no round-off)
        dtheta = jnp.where(geometric, dtheta_geo, simpson(dt))
        dtheta = jnp.where(idle, 0.0, dtheta)

        tau = jnp.where(jnp.isfinite(dt), dt, 0.0)  # the step's duration (s), 0 on an idle step

        start = state_rate(state.H, u)

        def end_rates(u_end_guess):
            """The rates at the end of this step taken with u (Heun's corrector), and d(s, H)/dTheta there."""
            s_e, H_e = moved(state.s, state.H, start, dtheta)
            u_e, info_e, *_ = rates_at(s_e, H_e, T + slope * tau, state.t + tau, D_at(tau), u_end_guess)
            return u_e, info_e, state_rate(H_e, u_e)

        rate, u_keep, u_prev_keep, info = integrator.combine(u, start, info, aux, end_rates,
                                                             num.warm_start_extrapolation)
        s_new, H_new = moved(state.s, state.H, rate, dtheta)
        t_new = jnp.where(dt == dt_break, t_next, state.t + dt)
        t_new = jnp.where(dt == dt_stop, data.t_end, t_new)
        t_new = jnp.where(idle, state.t, t_new)
        new_state = State(s_new, H_new, t_new, state.theta + dtheta, growth.advance(jnp.where(idle, 0.0, dt)))

        ever = jnp.where(idle, aux.ever, aux.ever | c.active)
        # an idle step (finished, or frozen for a rebuild) solves its unchanged state again: with
        # u_prev = u its next guess is this solution, which CG accepts without iterating
        u_prev = jax.tree_util.tree_map(lambda new, old: jnp.where(idle, new, old), u_keep, u_prev_keep)
        new_aux = Aux(u_keep, u_prev, ever, aux.s_ref, aux.H_ref, done, frozen, aux.steps + jnp.where(idle, 0, 1))

        # observables at the start of the step (state before the update)
        sigma = rp.cell_stress(c, g, volume)
        # u^T K u from the contact velocities already at hand (no extra scatter), in W
        eps_p, eps_cell = eps
        spin_sq = jnp.sum(eps_p * u.spin**2) if opts.rotations else 0.0
        if c.has_moments:
            omega = rp.relative_rotation(u.spin, c)
            spin_sq = spin_sq + jnp.sum(omega * rp.neck_moment(omega, c))
        dissipation = (jnp.sum(g * rp.apply_damping(g, c)) + jnp.sum(eps_p * u.w**2) + spin_sq
                       + eps_cell * jnp.sum((u.e * data.free_mask) ** 2)) * D_ref
        power = (jnp.sum(-c.f_s * ddelta) + volume * jnp.sum(sigma_ext * sym_weights(dtype) * u.e / L_ref)) * D_ref
        lengths = jnp.linalg.norm(state.H, axis=0)
        lengths0 = jnp.linalg.norm(data.H0, axis=0)
        a = contact.neck_radius(c.a_sq, c.active)
        rmin = jnp.minimum(c.R_i, c.R_j)
        neck = jnp.sum(jnp.where(c.active, a / jnp.where(c.active, rmin, 1.0), 0.0)) / jnp.maximum(n_active, 1)
        n_opened = data.opened_outside + jnp.sum(aux.ever & c.valid & ~c.active)
        record = dict(
            valid=~idle,
            time_s=state.t,
            temperature_K=T,
            theta=state.theta,
            relative_density=rho,
            strain=jnp.log(lengths / lengths0),
            stress_Pa=sigma,
            coordination=2.0 * n_active / N,
            neck_ratio=neck,
            n_contacts=n_active,
            n_opened=n_opened,
            dissipation_W=dissipation,
            sintering_power_W=power,
            cg_iterations=info.iterations,
            cg_residual=info.residual,
            dt_s=dt,
            grain_size_ratio=grain_growth.size_ratio(growth.s0),
            **limit,
        )
        return new_state, new_aux, record

    return step


def _rates(opts: StepOptions, num, params: SinterParams, data: RunData, pairs: rp.PairList, s, H, T, t, D_ref, x0):
    """Rates per unit Theta of configuration (s, H) at temperature T (K) and time t (s), with
    dTheta/dt = D_ref (m^6 J^-1 s^-1): the rate problem assembled and solved from the first guess x0.
    Returns (u, solver report, contacts, regularisation, applied stress (Pa, Voigt), pair_coeff)."""
    N = s.shape[0]
    lnD = log_delta(T, params)
    ratio = jnp.exp(lnD - lnD[0, 0])
    pp = params.pair

    def pair_coeff(mi, mj):
        return pp.gamma_s[mi, mj], pp.psi[mi, mj], pp.eta[mi, mj], ratio[mi, mj]

    c = rp.build_contacts(s, H, data.radii, pairs.idx, data.materials, pair_coeff,
                          opts.rotations and opts.neck_bending)
    volume = jnp.abs(jnp.linalg.det(H))
    L_ref = reference_length(H)
    eps = rp.regularisation(c, N, num.regularisation)
    sigma_ext = data.sigma_ext
    if data.gas_closure_pressure is not None:  # closed-pore gas: a tension on the free diagonal
        sigma_ext = sigma_ext + gas.gas_stress_voigt(relative_density(H, data.radii), data.gas_closure_density,
                                                     data.gas_closure_pressure, data.free_mask)
    b = rp.rhs(c, N, L_ref, volume, sigma_ext, data.free_mask, opts.rotations)
    # prescribed strain-rate components, per unit Theta
    rate_now = jax.vmap(lambda col: jnp.interp(t, data.strain_rate_t, col), in_axes=1)(data.strain_rate)
    e_fixed = rate_now * (1.0 - data.free_mask) * L_ref / D_ref
    k_fixed = rp.prescribed_rows(e_fixed, c, N, L_ref, eps[1], opts.rotations)
    b = rp.Unknowns(b.w - k_fixed.w, b.spin - k_fixed.spin, (b.e - k_fixed.e) * data.free_mask)
    aggregates = rp.cell_bins(s, opts.coarse_bins) if opts.coarse_bins else None
    u_free, info = rp.solve_rates(c, b, x0, N, L_ref, eps, data.free_mask, opts.rotations,
                                  num.cg_tol, opts.cg_maxiter, opts.cg_fixed_iterations, pairs.ends, aggregates)
    u = rp.Unknowns(u_free.w, u_free.spin, u_free.e * data.free_mask + e_fixed)
    return u, info, c, eps, sigma_ext, pair_coeff


def reference_length(H):
    """The rate problem's length scale L_ref (m): the cube root of the cell volume |det H| (m^3)."""
    return jnp.cbrt(jnp.abs(jnp.linalg.det(H)))


def state_rate(H, u: rp.Unknowns):
    """(ds/dTheta (N,3), dH/dTheta (3,3)) of a configuration with cell H (m) moving with the rates u
    solved there (per unit Theta; u.e / L_ref is the strain rate, L_ref = reference_length(H))."""
    Lrate = upper_triangular_rate(rp.sym_from_voigt(u.e) / reference_length(H))
    return (jnp.linalg.inv(H) @ u.w).T, Lrate @ H


def moved(s, H, rate, dtheta):
    """Fractional positions and cell (m) after moving with rate = (ds, dH)/dTheta over dtheta."""
    ds, dH = rate
    return jnp.mod(s + dtheta * ds, 1.0), H + dtheta * dH


class GrowthMap:
    """Grain growth over one step (:mod:`jaxsinter.core.grain_growth`), or its null without it.

    s(tau) = s0 + int_0^tau k_g(T + slope t') dt' along the step (Simpson), the factor
    (1 + s)^(-4/3) on dTheta/dt, and the longest step over which ln k_g and ln(1 + s) change by at
    most ``max_dln`` (the Arrhenius bound of the step: Simpson's rule for Theta then stays as exact
    as without growth). Without ``params.grain`` every method is the exact null: factor 1, no
    limit, s unchanged (None stays None: a State without the field keeps its structure).
    """

    def __init__(self, params: SinterParams, state: State, T, slope):
        self.grain, self.T_ref, self.T, self.slope = params.grain, params.T_ref, T, slope
        self.state_s = state.coarsening
        self.s0 = jnp.zeros_like(T) if state.coarsening is None else state.coarsening
        if self.grain is not None and state.coarsening is None:
            raise ValueError("State.coarsening must be set when the parameters carry grain growth")

    def _k(self, tau):
        return grain_growth.coarsening_rate(self.T + self.slope * tau, self.grain, self.T_ref)

    def coarsening(self, tau):
        if self.grain is None:
            return self.s0
        return self.s0 + tau / 6.0 * (self._k(0.0) + 4.0 * self._k(0.5 * tau) + self._k(tau))

    def factor(self, tau):
        if self.grain is None:
            return 1.0
        return grain_growth.rate_factor(self.coarsening(tau))

    def max_step(self, max_dln):
        if self.grain is None:
            return jnp.asarray(jnp.inf, self.T.dtype)
        dlnk_dt = jnp.abs(self.slope * self.grain.Q_g / (R_GAS * self.T**2))
        dln1s_dt = self._k(0.0) / (1.0 + self.s0)
        rate = jnp.maximum(dlnk_dt, dln1s_dt)
        return jnp.where(rate > 0, max_dln / jnp.where(rate > 0, rate, 1.0), jnp.inf)

    def advance(self, dt):
        """s at the end of a step of dt (s)."""
        return None if self.state_s is None else self.coarsening(dt)


def step_floor_radius(c: rp.Contacts, radii, packing_floor: bool):
    """(P,) radius (m) that sets each pair's indentation floor in :func:`geometric_limits`.

    ``packing_floor``: max(R*, R_rep) with R_rep = sum R^4 / (2 sum R^3), the R* of two particles
    of the packing's volume-weighted mean radius (equal to every pair's R* in a monodisperse
    packing, so those runs keep their steps). Otherwise the pair's own R*, so that a young neck of
    a small pair (tiny delta, tiny R*) is held to its own relative accuracy.
    """
    if not packing_floor:
        return c.R_star
    R_rep = 0.5 * jnp.sum(radii**4) / jnp.sum(radii**3)
    return jnp.maximum(c.R_star, R_rep)


def geometric_limits(ddelta, c: rp.Contacts, floor_radius, max_fraction, floor_fraction, gaps_close_freely=False):
    """(P,) longest step (in Theta) each pair allows, inf for receding non-contacts: |d delta| <=
    max_fraction * max(|delta|, floor_fraction * floor_radius) for contacts and approaching
    non-contacts (ddelta > 0); ``gaps_close_freely``: an approaching non-contact may instead close
    its gap and touch with an indentation of at most max_fraction * floor_fraction * floor_radius,
    the bound a contact's first step has."""
    allowed = max_fraction * jnp.maximum(jnp.abs(c.delta), floor_fraction * floor_radius)
    if gaps_close_freely:
        allowed = jnp.where(c.active, allowed, -c.delta + max_fraction * floor_fraction * floor_radius)
    rate = jnp.where(c.valid & (c.active | (ddelta > 0)), jnp.abs(ddelta), 0.0)
    safe_rate = jnp.where(rate > 0, rate, 1.0)
    return jnp.where(rate > 0, allowed / safe_rate, jnp.inf)


# What sets a step (record ``limit_kind``): codes and names, in the order of the step's limits.
LIMIT_KINDS = ("neck", "gap", "displacement", "arrhenius", "arrhenius_ratio", "breakpoint", "end", "dt_max",
               "grain_growth")


def step_limit(which, by_pair, c: rp.Contacts, k_pair, k_fast, ddelta, pair_coeff, materials, floor_fraction):
    """Record of what set the step: ``limit_kind`` (index into LIMIT_KINDS), ``limit_pair`` (index in
    the pair list, -1 unless a neck or gap), ``limit_particle`` (the fastest particle for a
    displacement limit, else -1) and ``limit_excess``: how many times faster the limiting pair's
    indentation changes than a free pair of the same radii and neck would grow (docs/physics.md
    section 5 rate, neck at least ``floor_fraction`` R*); ~1 when a growing neck sets the step,
    >> 1 when the pair is driven by its neighbours' motion (chatter, rolling, approach).
    """
    kind = jnp.where(which == 0, jnp.where(by_pair, jnp.where(c.active[k_pair], 0, 1), 2), which + 2)
    R_star = c.R_star[k_pair]
    gamma_s, psi, _, ratio = pair_coeff(materials[c.i[k_pair]], materials[c.j[k_pair]])
    a_sq = contact.neck_radius_sq(R_star, jnp.maximum(c.delta[k_pair], floor_fraction * R_star))
    free_rate = -contact.sintering_force(jnp.sqrt(a_sq), R_star, gamma_s, psi) / contact.normal_viscosity(a_sq, ratio)
    pair_set = kind <= 1
    return dict(limit_kind=kind,
                limit_pair=jnp.where(pair_set, k_pair, -1),
                limit_particle=jnp.where(kind == 2, k_fast, -1),
                limit_excess=jnp.where(pair_set, jnp.abs(ddelta[k_pair]) / free_rate, jnp.nan))


def sym_weights(dtype):
    return jnp.array([1.0, 1.0, 1.0, 2.0, 2.0, 2.0], dtype)


def make_chunk(opts: StepOptions):
    """``chunk(state, aux, params, data, pairs) -> (state, aux, records)``: ``opts.chunk_steps`` steps in one lax.scan."""
    step = make_step(opts)

    def chunk(state, aux, params, data, pairs):
        # checkpointed steps: reverse mode stores the carry of each step, not its intermediates
        # (the contact arrays and CG vectors), and recomputes one step at a time on the way back
        @functools.partial(jax.checkpoint, prevent_cse=False)
        def body(carry, _):
            st, ax = carry
            st, ax, rec = step(st, ax, params, data, pairs)
            return (st, ax), rec

        (state, aux), records = lax.scan(body, (state, aux), None, length=opts.chunk_steps)
        return state, aux, records

    return chunk


def initial_aux(state: State, n_pairs: int, dtype, rotations: bool = True) -> Aux:
    N = state.s.shape[0]
    u0 = rp.Unknowns(jnp.zeros((3, N), dtype), jnp.zeros((3, N if rotations else 0), dtype), jnp.zeros(6, dtype))
    return Aux(u0, u0, jnp.zeros(n_pairs, bool), state.s, state.H, jnp.array(False), jnp.array(False), jnp.array(0))
