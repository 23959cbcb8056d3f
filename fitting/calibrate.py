"""Calibration of (ln Delta_ref, Q_b [, alpha, tau]) on measured densification curves.

Loss: sum over runs and measured times of (rho_model - rho_meas)^2 (density residuals; strains
optional), rho_model from the Theta-surrogate of :mod:`fitting.model` (exact for the base model,
so no re-simulation is needed while fitting). Fitted coordinates are scaled: ln Delta_ref (ln
m^6/J/s, centred at T_ref), Q_b / 1e5 J/mol, alpha / 1e-5 1/K, tau / 100 s.

Optimisation per start: optax Adam (coarse), then Levenberg-Marquardt with the forward-mode
Jacobian (jax.jacfwd). Multi-start over a grid around the initial guess; the best start wins
and the report says how many starts reached it.

Uncertainty:
  * Gauss-Newton covariance s^2 (J^T J)^-1 with s^2 = SSR / (n - p) (standard errors,
    correlation of ln Delta_ref and Q_b), computed through an SVD with a floor on the singular
    values so that a non-identifiable direction gives a huge (finite) standard error;
  * packing realisation: the fitter's master curve is the mean over its own seeds (never the
    data generator's); each seed is also fitted alone and the seed-to-seed spread reported.
    ``se_total = sqrt(se_gn^2 + spread^2 (1 + 1/k))`` (k seeds) counts the error of the k-seed
    mean and one more finite-N realisation (the measured sample, when it is a finite-N
    simulation as in data_synthetic/); ``se_total_macroscopic = sqrt(se_gn^2 + spread^2/k)``
    is for a macroscopic real sample.
  * identifiability: flags (and a ``UserWarning``) when the scaled Jacobian is near rank
    deficient, a relative standard error exceeds its threshold, or |corr| > 0.999 - e.g. Q_b
    from a single isothermal curve.

General path for parameters that break the Theta collapse (gamma_s with several materials,
eta, psi, extra physics in the engine): :func:`engine_residuals_and_jacobian` runs the engine with
forward-mode tangents (``simulate(..., tangents=...)``) and :func:`engine_gauss_newton` takes
Levenberg-Marquardt steps with that Jacobian. Limitation: the tangents w.r.t. ln Delta_ref and
Q_b are exact (and equal the Theta-surrogate's; for one material so are those w.r.t. gamma_s,
which only rescales Theta), but tangents w.r.t. parameters that change the configuration path
(eta, gamma_s ratios of several materials) can grow without bound where new contacts form
(explicit Euler's linearisation is unstable as a new neck starts at a -> 0). Use the engine path
for those only on windows without contact formation, or fit them by finite differences /
derivative-free search over a few engine runs (tests/test_fitting_engine_jacobian.py).
"""
from __future__ import annotations

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax

from jaxsinter.errors import InputError

from . import effects
from . import model as mdl
from . import quality

IDENTIFIABILITY = dict(rcond=1e-5, max_abs_corr=0.999,
                       max_rel_se={n: p.max_rel_se for n, p in mdl.PARAMETERS.items() if p.max_rel_se is not None})


# --------------------------------------------------------------------------------------------
# parameter vectors
# --------------------------------------------------------------------------------------------
def check_names(names):
    names = tuple(names)
    for n in names:
        if n not in mdl.PARAMETERS:
            raise InputError("fit", n, f"unknown parameter; use some of {sorted(mdl.PARAMETERS)}")
    if len(set(names)) != len(names) or not names:
        raise InputError("fit", list(names), "need a non-empty list of distinct parameter names")
    return names


def to_internal(values: dict, names) -> np.ndarray:
    return np.array([float(values[n]) / mdl.PARAMETERS[n].scale for n in names])


def to_physical(x, names, fixed: dict) -> dict:
    p = dict(fixed)
    for i, n in enumerate(names):
        p[n] = x[i] * mdl.PARAMETERS[n].scale
    return p


# --------------------------------------------------------------------------------------------
# residuals
# --------------------------------------------------------------------------------------------
class Problem:
    """Jitted residual r(x, master), Jacobian and Adam run for fixed runs and fitted names.

    The master curve is an argument (not a constant), so one compilation serves every seed.
    """

    def __init__(self, runs, names, fixed: dict, T_ref: float, strain_weight: float = 0.0):
        self.names = check_names(names)
        self.fixed = dict(fixed)
        self.T_ref = float(T_ref)
        self.runs = list(runs)
        use_strain = strain_weight > 0 and all(r.strain_axial is not None for r in runs)
        # residuals are divided by each run's stated density_uncertainty (1 where none is stated)
        self.stated_sigma = stated_sigma(runs)
        sig = [1.0 if self.stated_sigma is None else float(r.density_uncertainty) for r in runs]
        self.sigma = np.concatenate([np.full(r.n * (3 if use_strain else 1), s) for r, s in zip(runs, sig)])
        self.n_density = [r.n for r in runs]
        self.use_strain = use_strain
        data = [(jnp.asarray(r.time_s), jnp.asarray(r.temperature_K), jnp.asarray(r.relative_density),
                 None if r.strain_axial is None else jnp.asarray(r.strain_axial),
                 None if r.strain_radial is None else jnp.asarray(r.strain_radial)) for r in runs]
        names = self.names

        def residual(x, marr):
            p = to_physical(x, names, self.fixed)
            out = []
            for (t, T, rho, ax, rad), s in zip(data, sig):
                o = mdl.observe(marr, t, T, p, T_ref, with_strains=use_strain)
                out.append((o["relative_density"] - rho) / s)
                if use_strain:
                    out.append(strain_weight * (o["strain_axial"] - ax) / s)
                    out.append(strain_weight * (o["strain_radial"] - rad) / s)
            return jnp.concatenate(out)

        def thetas(x, marr):
            p = to_physical(x, names, self.fixed)
            return [mdl.observe(marr, t, T, p, T_ref)["theta"] for t, T, *_ in data]

        self.residual = jax.jit(residual)
        self.thetas = jax.jit(thetas)
        self.jacobian = jax.jit(jax.jacfwd(residual))
        self._adam = {}

    def density_residual(self, r_weighted) -> np.ndarray:
        """Unweighted density residuals (model - measured) of every run from the weighted vector."""
        r = np.asarray(r_weighted) * self.sigma
        if not self.use_strain:
            return r
        out, i = [], 0
        for n in self.n_density:
            out.append(r[i:i + n])
            i += 3 * n
        return np.concatenate(out)

    def res_and_jac(self, marr):
        return lambda x: (np.asarray(self.residual(jnp.asarray(x), marr)), np.asarray(self.jacobian(jnp.asarray(x), marr)))

    def adam(self, x0, marr, steps: int = 150, lr: float = 0.05):
        """Coarse optax Adam on 0.5 |r|^2 (one compiled lax.scan); returns the best iterate."""
        if steps not in self._adam:
            opt = optax.adam(lr)
            loss = lambda x, m: 0.5 * jnp.sum(self.residual(x, m) ** 2)
            vg = jax.value_and_grad(loss)

            def run(x0, m):
                def body(c, _):
                    x, st, bx, bf = c
                    f, g = vg(x, m)
                    better = jnp.isfinite(f) & (f < bf)
                    bx = jnp.where(better, x, bx)
                    bf = jnp.where(better, f, bf)
                    upd, st = opt.update(g, st)
                    return (optax.apply_updates(x, upd), st, bx, bf), None

                f0 = loss(x0, m)
                (x, st, bx, bf), _ = jax.lax.scan(body, (x0, opt.init(x0), x0, f0), None, length=steps)
                return bx, f0, bf

            self._adam[steps] = jax.jit(run)
        bx, f0, bf = self._adam[steps](jnp.asarray(x0, float), marr)
        return np.asarray(bx), dict(loss_start=float(f0), loss_end=float(bf), steps=steps)


def stated_sigma(runs):
    """The runs' stated density_uncertainty (a float, or a list when it differs between runs);
    None unless every run states one."""
    s = [r.density_uncertainty for r in runs]
    if any(v is None for v in s):
        return None
    return float(s[0]) if all(v == s[0] for v in s) else [float(v) for v in s]


def make_residual_fn(runs, master: mdl.MasterCurve, names, fixed: dict, T_ref: float,
                     strain_weight: float = 0.0):
    """r(x): concatenated density residuals (model - measured) of all runs; strains x weight if > 0."""
    pb = Problem(runs, names, fixed, T_ref, strain_weight)
    marr = master.arrays()
    return lambda x: pb.residual(x, marr)


# --------------------------------------------------------------------------------------------
# optimisers
# --------------------------------------------------------------------------------------------
def levenberg_marquardt(res_and_jac, x0, max_iter: int = 60, lam0: float = 1e-3, xtol: float = 1e-10,
                        ftol: float = 1e-14, gtol: float = 1e-12):
    """Levenberg-Marquardt (Marquardt scaling) minimising 0.5 |r(x)|^2.

    ``res_and_jac(x) -> (r, J)`` as numpy arrays. Returns (x, r, J, info dict).
    """
    x = np.asarray(x0, float)
    r, J = res_and_jac(x)
    f = 0.5 * float(r @ r)
    lam = lam0
    info = dict(iterations=0, evaluations=1, converged=False, reason="max_iter")
    for it in range(max_iter):
        g = J.T @ r
        A = J.T @ J
        if np.max(np.abs(g)) <= gtol * max(1.0, f):
            info.update(converged=True, reason="gradient")
            break
        d = np.diag(A).copy()
        d[d <= 0] = 1.0
        accepted = False
        for _ in range(30):
            try:
                step = -np.linalg.solve(A + lam * np.diag(d), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            x_new = x + step
            r_new, J_new = res_and_jac(x_new)
            info["evaluations"] += 1
            f_new = 0.5 * float(r_new @ r_new) if np.all(np.isfinite(r_new)) else np.inf
            if f_new < f:
                accepted = True
                break
            lam *= 10
        info["iterations"] = it + 1
        if not accepted:
            info.update(converged=True, reason="no decrease (at a minimum within precision)")
            break
        df = f - f_new
        x, r, J, f_old, f = x_new, r_new, J_new, f, f_new
        lam = max(lam / 10, 1e-12)
        if np.max(np.abs(step)) <= xtol * (1 + np.max(np.abs(x))) or df <= ftol * max(f_old, 1e-300):
            info.update(converged=True, reason="step" if df > ftol * f_old else "loss")
            break
    info.update(loss=f, grad_max=float(np.max(np.abs(J.T @ r))), lam=lam)
    return x, r, J, info


def covariance(J, r, names, rcond_floor: float = 1e-10):
    """Gauss-Newton covariance in internal coordinates (SVD with floored singular values)."""
    n, p = J.shape
    dof = max(n - p, 1)
    s2 = float(r @ r) / dof
    U, s, Vt = np.linalg.svd(J, full_matrices=False)
    smax = s.max() if s.size else 1.0
    s_f = np.maximum(s, rcond_floor * smax)
    cov = (Vt.T / s_f**2) @ Vt * s2
    colnorm = np.linalg.norm(J, axis=0)
    colnorm[colnorm == 0] = 1.0
    sn = np.linalg.svd(J / colnorm, compute_uv=False)
    rcond = float(sn.min() / sn.max()) if sn.max() > 0 else 0.0
    return cov, s2, rcond


def identifiability(names, x, cov, rcond) -> dict:
    se = np.sqrt(np.diag(cov))
    flags = []
    if rcond < IDENTIFIABILITY["rcond"]:
        flags.append(f"Jacobian nearly rank deficient (reciprocal condition {rcond:.2e} < {IDENTIFIABILITY['rcond']:g})")
    for i, n in enumerate(names):
        val = x[i] if n != "log_delta_ref" else 1.0  # ln Delta: SE is already relative
        thr = IDENTIFIABILITY["max_rel_se"].get(n, 1.0)
        rel = se[i] / max(abs(val), 1e-300)
        if mdl.PARAMETERS[n].max_rel_se is None:
            continue  # may legitimately be ~0; covered by the rank/correlation checks
        if rel > thr:
            flags.append(f"{n} not identifiable: relative standard error {rel:.3g} > {thr:g}")
    d = np.sqrt(np.diag(cov))
    d[d == 0] = 1.0
    corr = cov / np.outer(d, d)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            if abs(corr[i, j]) > IDENTIFIABILITY["max_abs_corr"]:
                flags.append(f"{names[i]} and {names[j]} are degenerate: correlation {corr[i, j]:+.5f}")
    not_id = sorted({n for n in names for f in flags if f.startswith(n + " ") or f"and {n}" in f or f"{n} and" in f})
    if rcond < IDENTIFIABILITY["rcond"] and not not_id:
        not_id = list(names)
    return dict(identifiable=not flags, flags=flags, not_identifiable=not_id, rcond=rcond, correlation=corr.tolist())


def default_starts(x0, names, n_delta=(0.0, math.log(10.0), -math.log(10.0)), q_rel=(0.0, 0.2, -0.2)):
    """Grid of starts: ln Delta_ref +- ln 10, Q_b x (1 +- 0.2); other parameters at x0."""
    starts = []
    for dl in n_delta if "log_delta_ref" in names else (0.0,):
        for dq in q_rel if "Q_b" in names else (0.0,):
            x = np.array(x0, float)
            if "log_delta_ref" in names:
                x[names.index("log_delta_ref")] += dl
            if "Q_b" in names:
                x[names.index("Q_b")] *= 1.0 + dq
            starts.append(x)
    return starts


@dataclasses.dataclass
class FitResult:
    names: tuple
    x: np.ndarray  # internal
    values: dict  # physical (fitted + fixed)
    cov_internal: np.ndarray
    se: dict  # physical, Gauss-Newton
    s2: float
    n_data: int
    identifiability: dict
    starts: list
    residual: np.ndarray  # density residuals (model - measured), unweighted
    residual_weighted: np.ndarray = None  # all residuals divided by the stated uncertainty
    quality: dict = dataclasses.field(default_factory=dict)  # lack of fit, unphysical values, extrapolation

    def correlation(self, a, b):
        c = np.asarray(self.identifiability["correlation"])
        return float(c[self.names.index(a), self.names.index(b)])


def fit_master(runs, master: mdl.MasterCurve, names, initial: dict, fixed: dict, T_ref: float, *,
               starts=None, adam_steps: int = 150, lm_max_iter: int = 60, strain_weight: float = 0.0,
               warn: bool = True, problem: Problem | None = None) -> FitResult:
    """Fit ``names`` on ``runs`` with the Theta-surrogate of one master curve (multi-start:
    Adam then Levenberg-Marquardt from each start; the lowest loss wins)."""
    names = check_names(names)
    fixed = {k: v for k, v in mdl.full_params({**initial, **fixed}).items() if k not in names}
    pb = problem or Problem(runs, names, fixed, T_ref, strain_weight)
    marr = master.arrays()
    rj = pb.res_and_jac(marr)
    x0 = to_internal(initial, names)
    starts = default_starts(x0, names) if starts is None else [np.asarray(s, float) for s in starts]
    report, best = [], None
    for s in starts:
        xa, ainfo = pb.adam(s, marr, adam_steps) if adam_steps > 0 else (s, {})
        x, r, J, info = levenberg_marquardt(rj, xa, lm_max_iter)
        rep = dict(start=to_physical(s, names, {}), adam=ainfo, lm=info, x=to_physical(x, names, {}),
                   loss=info["loss"])
        report.append(rep)
        if best is None or info["loss"] < best[3]["loss"]:
            best = (x, r, J, info)
    x, r, J, info = best
    for rep in report:
        rep["reached_best"] = bool(rep["loss"] <= best[3]["loss"] * (1 + 1e-6) + 1e-18)
    cov, s2, rcond = covariance(J, r, names)
    scale = np.array([mdl.PARAMETERS[n].scale for n in names])
    se = {n: float(np.sqrt(cov[i, i]) * scale[i]) for i, n in enumerate(names)}
    ident = identifiability(names, x, cov, rcond)
    if warn and not ident["identifiable"]:
        warnings.warn("calibration: " + "; ".join(ident["flags"]), UserWarning, stacklevel=2)
    values = to_physical(x, names, fixed)
    q = fit_quality(pb, x, r, marr, master, values, names)
    if warn and q["warnings"]:
        warnings.warn("calibration: " + "; ".join(q["warnings"]), UserWarning, stacklevel=2)
    return FitResult(names, x, values, cov, se, s2, int(r.size), ident, report, pb.density_residual(r), r, q)


def fit_quality(pb: Problem, x, r_weighted, marr, master, values, names) -> dict:
    """Lack of fit against the stated noise, unphysical values and points beyond the master curve."""
    lof = quality.lack_of_fit(r_weighted, len(names), pb.stated_sigma)
    thetas = [np.asarray(th) for th in pb.thetas(jnp.asarray(x), marr)]
    ext = quality.extrapolation_report([run.name for run in pb.runs], thetas, float(master.log_theta[-1]))
    unphys = quality.unphysical(values, names)
    warns = ([lof["warning"]] if lof.get("warning") else []) + unphys
    w = quality.extrapolation_warning(ext)
    if w:
        warns.append(w)
    return dict(lack_of_fit=lof, unphysical=unphys, extrapolation=ext, warnings=warns)


# --------------------------------------------------------------------------------------------
# full calibration over packing realisations
# --------------------------------------------------------------------------------------------
@dataclasses.dataclass
class CalibrationResult:
    """Fit on the seed-mean master curve + per-seed fits (spread) + uncertainty and flags."""

    fit: FitResult
    per_seed: list
    seeds: list
    masters: list
    mean_master: mdl.MasterCurve
    T_ref: float
    runs: list
    n_simulations: int
    timings: dict

    def rms_per_run(self) -> dict:
        out, i = {}, 0
        for r in self.runs:
            out[r.name] = float(np.sqrt(np.mean(self.fit.residual[i:i + r.n] ** 2)))
            i += r.n
        return out

    def summary(self) -> dict:
        names = self.fit.names
        k = len(self.per_seed)
        vals = np.array([[f.values[n] for n in names] for f in self.per_seed])
        spread = vals.std(axis=0, ddof=1) if k > 1 else np.zeros(len(names))
        out = {}
        for i, n in enumerate(names):
            p = mdl.PARAMETERS[n]
            se = self.fit.se[n]
            out[n] = dict(value=float(self.fit.values[n]), unit=p.unit, se_gauss_newton=se,
                          seed_spread=float(spread[i]), per_seed=vals[:, i].tolist(),
                          se_total=float(np.sqrt(se**2 + spread[i] ** 2 * (1 + 1.0 / max(k, 1)))),
                          se_total_macroscopic=float(np.sqrt(se**2 + spread[i] ** 2 / max(k, 1))),
                          description=p.description)
        if "log_delta_ref" in names:
            L = out["log_delta_ref"]
            out["delta_ref"] = dict(value=float(np.exp(L["value"])), unit="m^6 J^-1 s^-1",
                                    relative_se_gauss_newton=L["se_gauss_newton"], relative_se_total=L["se_total"],
                                    note="Delta_ref = exp(log_delta_ref); its relative SE is the SE of log_delta_ref")
        if "Q_b" in names:
            out["Q_b_kJ_per_mol"] = dict(value=out["Q_b"]["value"] / 1e3, se_gauss_newton=out["Q_b"]["se_gauss_newton"] / 1e3,
                                         se_total=out["Q_b"]["se_total"] / 1e3, unit="kJ/mol")
        fixed = {n: float(v) for n, v in self.fit.values.items() if n not in names}
        corr = {}
        if "log_delta_ref" in names and "Q_b" in names:
            corr["log_delta_ref,Q_b"] = self.fit.correlation("log_delta_ref", "Q_b")
        q = self.fit.quality
        warns = list(q.get("warnings", [])) + (["calibration: " + f for f in self.fit.identifiability["flags"]])
        schedule = {r.name: r.schedule_check for r in self.runs if r.schedule_check is not None}
        return dict(parameters=out, fixed=fixed, T_ref_K=self.T_ref, correlation=corr,
                    warnings=warns, lack_of_fit=q.get("lack_of_fit"), unphysical=q.get("unphysical", []),
                    extrapolation=q.get("extrapolation"),
                    rms_residual_density_per_run=self.rms_per_run(),
                    temperature=dict(used="the measured temperature column of each run",
                                     declared_schedule_minus_measured=schedule or None),
                    standard_errors_note=(quality.MODEL_ERROR_NOTE if (q.get("lack_of_fit") or {}).get("poor_fit")
                                          else "Gauss-Newton (scaled by the reduced chi^2) and packing-seed spread"),
                    rms_residual_density=float(np.sqrt(np.mean(self.fit.residual**2))),
                    sigma_estimate=float(np.sqrt(np.sum(self.fit.residual**2) / max(self.fit.residual.size - len(names), 1))),
                    n_data=self.fit.n_data,
                    identifiability={k: v for k, v in self.fit.identifiability.items() if k != "correlation"},
                    convergence=dict(starts=[dict(start=s["start"], x=s["x"], loss=s["loss"],
                                                  lm_iterations=s["lm"]["iterations"], converged=s["lm"]["converged"],
                                                  reason=s["lm"]["reason"], reached_best=s["reached_best"])
                                             for s in self.fit.starts],
                                     n_reached_best=int(sum(s["reached_best"] for s in self.fit.starts)),
                                     n_starts=len(self.fit.starts)),
                    seeds=self.seeds, n_simulations=self.n_simulations, runs=[r.name for r in self.runs],
                    master_curves=[m.info for m in self.masters], timings_s=self.timings)


def calibrate(runs, masters, names=("log_delta_ref", "Q_b"), initial: dict | None = None, fixed: dict | None = None,
              T_ref: float = 1323.0, seeds=None, n_simulations=None, timings=None, **fit_kw) -> CalibrationResult:
    """Fit on the seed-mean master curve (multi-start), then each seed alone (from the best point)."""
    import time

    t0 = time.time()
    masters = list(masters)
    mean = mdl.MasterCurve.mean(masters) if len(masters) > 1 else masters[0]
    names = check_names(names)
    fx = {k: v for k, v in mdl.full_params({**(initial or {}), **(fixed or {})}).items() if k not in names}
    pb = Problem(runs, names, fx, T_ref, fit_kw.get("strain_weight", 0.0))
    fit = fit_master(runs, mean, names, initial or {}, fixed or {}, T_ref, problem=pb, **fit_kw)
    best = fit.values
    per = []
    for m in masters:
        kw = dict(fit_kw)
        kw.update(starts=[fit.x], adam_steps=0, warn=False)
        per.append(fit_master(runs, m, names, best, fixed or {}, T_ref, problem=pb, **kw))
    tm = dict(timings or {})
    tm["fit_s"] = time.time() - t0
    return CalibrationResult(fit, per, list(seeds or []), masters, mean, T_ref, list(runs),
                             int(n_simulations if n_simulations is not None else len(masters)), tm)


def held_out_runs(runs, masters, names, initial: dict, T_ref: float, **fit_kw) -> dict:
    """Leave one schedule out: per run, ``names`` fitted on the other runs (seed-mean master
    curve, one start from ``initial``: the held-out fits share the master curve, so each is a
    surrogate refit, not a simulation) and the run predicted. Returns per held-out run the RMS and
    max density error (1), the fitted values and the runs fitted on."""
    masters = list(masters)
    mean = mdl.MasterCurve.mean(masters) if len(masters) > 1 else masters[0]
    names = check_names(names)
    fixed = {k: v for k, v in mdl.full_params(initial).items() if k not in names}
    kw = dict(dict(adam_steps=0), **fit_kw)
    out = {}
    for k, run in enumerate(runs):
        rest = list(runs[:k]) + list(runs[k + 1:])
        f = fit_master(rest, mean, names, initial, fixed, T_ref, starts=[to_internal(initial, names)], warn=False,
                       **kw)
        pred = np.asarray(mdl.observe(mean.arrays(), run.time_s, run.temperature_K, f.values, T_ref)["relative_density"])
        err = pred - run.relative_density
        out[run.name] = dict(rms=float(np.sqrt(np.mean(err**2))), max=float(np.max(np.abs(err))),
                             values={n: float(f.values[n]) for n in names}, fitted_on=sorted(r.name for r in rest))
    return out


# --------------------------------------------------------------------------------------------
# general path: Jacobian from engine tangents (forward mode through the simulation)
# --------------------------------------------------------------------------------------------
ENGINE_SCALES = {"log_delta_ref": 1.0, "Q_b": 1e5, "gamma_s": 1.0, "psi": 0.1, "eta": 0.01}


def _with_pair(params, name, value):
    pair = params.pair._replace(**{name: jnp.full_like(getattr(params.pair, name), value)})
    return params._replace(pair=pair)


def engine_tangents(params, names):
    """SinterParams-shaped tangents with a leading axis of directions (one per name, scaled)."""
    k = len(names)
    zero = jax.tree_util.tree_map(lambda x: jnp.zeros((k,) + jnp.shape(x), jnp.asarray(x).dtype), params)
    pair = zero.pair
    for i, n in enumerate(names):
        if n not in ENGINE_SCALES:
            raise InputError("fit", n, f"engine parameter must be one of {sorted(ENGINE_SCALES)}")
        leaf = getattr(pair, n).at[i].set(ENGINE_SCALES[n])
        pair = pair._replace(**{n: leaf})
    return zero._replace(pair=pair)


def engine_residuals_and_jacobian(packing, runs, params, names, options=None):
    """Density residuals at the measured times and their Jacobian w.r.t. scaled ``names``.

    One batched engine run (one variant per measured run) with forward-mode tangents. The total
    derivative at a fixed time corrects for the parameter dependence of the step times:
    d rho(t_i)/dp = rho_p(step) - (d rho/dt) t_p(step), interpolated at t_i.
    Returns (r (n,), J (n, k), results).
    """
    from jaxsinter.core.engine import StepOptions
    from jaxsinter.core.schedule import Schedule
    from jaxsinter.run.simulate import simulate_batch

    names = tuple(names)
    tan = engine_tangents(params, names)
    scheds = [Schedule(r.time_s - r.time_s[0], r.temperature_K) for r in runs]
    res = simulate_batch([packing] * len(runs), [params] * len(runs), scheds, tangents=[tan] * len(runs),
                         options=options or StepOptions())
    rs, Js = [], []
    for run, out in zip(runs, res):
        o, tg = out.observables, out.tangents
        t = np.asarray(o["time_s"])
        keep = np.concatenate([[True], np.diff(t) > 0])  # drop repeated times (idle/final rows)
        t = t[keep]
        rho = np.asarray(o["relative_density"])[keep]
        tg = {n: np.asarray(v)[:, keep] for n, v in tg.items() if n in ("relative_density", "time_s")}
        ti = run.time_s - run.time_s[0]
        rs.append(np.interp(ti, t, rho) - run.relative_density)
        drdt = np.gradient(rho, t)
        cols = []
        for i in range(len(names)):
            d = tg["relative_density"][i] - drdt * tg["time_s"][i]
            cols.append(np.interp(ti, t, d))
        Js.append(np.stack(cols, axis=1))
    return np.concatenate(rs), np.concatenate(Js), res


def engine_gauss_newton(packing, runs, params, names, max_iter: int = 4, options=None, lam0: float = 1e-3):
    """Levenberg-Marquardt on engine runs with the forward-mode Jacobian (few iterations; each
    evaluation is a full simulation with tangents). Returns (params, info)."""
    names = tuple(names)
    base = params

    def set_x(x):
        p = base
        for i, n in enumerate(names):
            p = _with_pair(p, n, x[i] * ENGINE_SCALES[n])
        return p

    x0 = np.array([float(getattr(base.pair, n)[0, 0]) / ENGINE_SCALES[n] for n in names])
    rj = lambda x: engine_residuals_and_jacobian(packing, runs, set_x(x), names, options)[:2]
    x, r, J, info = levenberg_marquardt(rj, x0, max_iter=max_iter, lam0=lam0)
    cov, s2, rcond = covariance(J, r, names)
    info.update(se={n: float(np.sqrt(cov[i, i]) * ENGINE_SCALES[n]) for i, n in enumerate(names)},
                values={n: float(x[i] * ENGINE_SCALES[n]) for i, n in enumerate(names)}, rcond=rcond)
    return set_x(x), info


# --------------------------------------------------------------------------------------------
# configuration files (TOML) and the end-to-end calibration
# --------------------------------------------------------------------------------------------
EFFECT_CONFIG_KEYS = {p.config_key: n for n, p in mdl.PARAMETERS.items() if p.config_key}  # key -> parameter
CONFIG_SECTIONS = {
    "data": {"sample", "runs"},
    "model": {"T_ref_K", "gamma_s_J_m2", "psi_deg", "eta", "fit", *EFFECT_CONFIG_KEYS},
    "initial": {"delta_ref_m6_per_J_s", "Q_b_kJ_per_mol", *EFFECT_CONFIG_KEYS},
    "discover": {"candidates", "margin_bic", "margin_held_out", "max_autocorr_z"},
    "simulation": {"seeds", "n_particles", "max_delta_fraction", "step_options", "stop_density", "cache_dir",
                   "workers"},
    "fit": {"adam_steps", "lm_max_iter", "strain_weight"},
    "band": {"n_draws", "level"},
}


def load_config(path) -> dict:
    """Read a TOML config; unknown sections/keys raise InputError naming them. Paths are made
    absolute relative to the config file."""
    import pathlib

    from jaxsinter.io.toml import check_tables, parse_toml

    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError("config", str(path), "file not found")
    cfg = parse_toml(path.read_text(), path.name)
    check_tables(cfg, CONFIG_SECTIONS, f"{path.name}: ")
    if "sample" not in cfg.get("data", {}):
        raise InputError(f"{path.name}: [data].sample", None, "missing: the sample description JSON")
    cfg["data"]["sample"] = str((path.parent / cfg["data"]["sample"]).resolve())
    cfg["_path"] = str(path.resolve())
    return cfg


def config_seeds(cfg: dict) -> list[int]:
    """The fitter's packing seeds of a config (``[simulation].seeds``; default
    :data:`fitting.production.DEFAULT_SEEDS`)."""
    from .production import DEFAULT_SEEDS

    given = cfg.get("simulation", {}).get("seeds", DEFAULT_SEEDS)
    try:
        seeds = [int(s) for s in given]
    except (TypeError, ValueError):
        raise InputError("[simulation].seeds", given, "must be a list of integer packing seeds") from None
    if len(seeds) < 1:
        raise InputError("[simulation].seeds", seeds, "need at least one packing seed")
    return seeds


def engine_settings(cfg: dict, T_ref_K: float | None = None) -> "mdl.EngineSettings":
    """EngineSettings of a config; ``T_ref_K`` (chosen from the data) where [model] gives none."""
    from .production import step_options_from_config

    m, s = cfg.get("model", {}), cfg.get("simulation", {})
    cache = s.get("cache_dir", "")
    cache = "" if cache == "none" else (cache or mdl.default_cache_dir())
    n = int(s.get("n_particles", 0)) or None
    T_ref = float(m.get("T_ref_K", T_ref_K if T_ref_K is not None else 1323.0))
    from jaxsinter.core.schedule import check_kelvin

    check_kelvin("[model].T_ref_K", T_ref)
    opts = step_options_from_config(s.get("step_options", {}))
    if "max_delta_fraction" in s:
        opts = opts._replace(max_delta_fraction=float(s["max_delta_fraction"]))
    workers = s.get("workers", 0)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 0:
        raise InputError("[simulation].workers", workers, "must be an integer >= 0 (0 = one process per CPU core)")
    return mdl.EngineSettings(gamma_s=float(m.get("gamma_s_J_m2", 1.72)), psi_deg=float(m.get("psi_deg", 146.0)),
                              eta=float(m.get("eta", 0.01)), T_ref_K=T_ref, n_particles=n, options=opts,
                              stop_density=float(s.get("stop_density", 0.92)), cache_dir=cache, workers=workers)


def initial_values(cfg: dict) -> dict:
    i, m = cfg.get("initial", {}), cfg.get("model", {})
    d = float(i.get("delta_ref_m6_per_J_s", 1e-27))
    if not (np.isfinite(d) and d > 0):
        raise InputError("[initial].delta_ref_m6_per_J_s", d, "must be > 0 (m^6 J^-1 s^-1)")
    q = float(i.get("Q_b_kJ_per_mol", 100.0))
    if not (np.isfinite(q) and 0 < q < 2000):
        raise InputError("[initial].Q_b_kJ_per_mol", q, "must be in (0, 2000) kJ/mol (kJ, not J)")
    out = dict(log_delta_ref=math.log(d), Q_b=q * 1e3)
    fitted = set(m.get("fit", ()))
    for e in effects.EFFECTS.values():  # an effect given a value or fitted starts at its null values
        given = {n: float(i.get(p.config_key, m[p.config_key] if p.config_key in m else p.default))
                 for n, p in e.parameters.items()}
        if fitted & set(given) or any(p.config_key in i or p.config_key in m for p in e.parameters.values()):
            out.update(given)
    return out


def run_calibration(cfg: dict | str, log=print) -> CalibrationResult:
    """Read the data, simulate the fitter's packing realisations (cached) and calibrate."""
    import time

    from .measured import read_sample

    if not isinstance(cfg, dict):
        cfg = load_config(cfg)
    from .measured import reference_temperature

    t0 = time.time()
    sample = read_sample(cfg["data"]["sample"], cfg["data"].get("runs"))
    T_choice = None
    if "T_ref_K" not in cfg.get("model", {}):
        T_choice = reference_temperature(sample.runs)
        if log:
            log(f"T_ref = {T_choice['T_ref_K']:g} K: {T_choice['why']}")
    st = engine_settings(cfg, None if T_choice is None else T_choice["T_ref_K"])
    seeds = config_seeds(cfg)
    rho_max = max(float(r.relative_density.max()) for r in sample.runs)
    if st.stop_density < rho_max + 0.02:
        st = dataclasses.replace(st, stop_density=min(STOP_DENSITY_MAX, rho_max + 0.04))
    names = tuple(cfg.get("model", {}).get("fit", ["log_delta_ref", "Q_b"]))
    init = initial_values(cfg)
    fit = cfg.get("fit", {})
    kw = dict(adam_steps=int(fit.get("adam_steps", 150)), lm_max_iter=int(fit.get("lm_max_iter", 60)),
              strain_weight=float(fit.get("strain_weight", 0.0)))
    runs, excluded, sim_s, masters = list(sample.runs), {}, 0.0, None
    for attempt in range(4):  # up to two extensions of the master curves, then one exclusion
        if masters is None:
            ts = time.time()
            masters = mdl.simulate_master_curves(sample.meta, seeds, st, log=log)
            sim_s += time.time() - ts
        if log:
            log(f"fitting {list(names)} on {len(runs)} run(s), {sum(r.n for r in runs)} points")
        res = calibrate(runs, masters, names, init, {}, st.T_ref_K, seeds=seeds, n_simulations=len(masters),
                        timings=dict(simulate_s=sim_s), warn=False, **kw)
        ext = res.fit.quality["extrapolation"]
        if excluded or not any(v["n_beyond"] for v in ext.values()):
            break  # covered, or excluded once already (what is left beyond is reported)
        if st.stop_density < STOP_DENSITY_MAX - 1e-9:  # extend the master curves and refit
            st = dataclasses.replace(st, stop_density=min(STOP_DENSITY_MAX, st.stop_density + 0.5 * (1 - st.stop_density)))
            masters = None
            if log:
                log(f"{quality.extrapolation_warning(ext)}: extending the simulation to density {st.stop_density:.3f}")
            continue
        # at the stop-density cap: the points beyond the master curve leave the fit (reported)
        runs = [_truncate(r, v["first_index"], excluded) for r, v in zip(runs, ext.values())]
        if log:
            log(f"excluding the points beyond the simulated master curve: {excluded}")
    res.excluded_beyond_master = excluded
    for w in res.fit.quality["warnings"] + ["calibration: " + f for f in res.fit.identifiability["flags"]] + (
            [excluded_warning(excluded, st.stop_density)] if excluded else []):
        warnings.warn(w, UserWarning, stacklevel=2)
    res.timings["total_s"] = time.time() - t0
    res.sample = sample
    res.settings = st
    res.T_ref_choice = T_choice
    return res


STOP_DENSITY_MAX = 0.975  # master curves are extended at most to this density


def excluded_warning(excluded: dict, stop_density: float) -> str:
    return (f"fit points excluded beyond the simulated master curve (simulated to density {stop_density:.3f}): "
            + ", ".join(f"{k}: {n}" for k, n in excluded.items()))


def _truncate(run, first_index, excluded: dict):
    """The run without its points from ``first_index`` on (None: unchanged); logs the count."""
    if first_index is None:
        return run
    excluded[run.name] = excluded.get(run.name, 0) + run.n - int(first_index)
    k = max(int(first_index), 2)
    cut = lambda a: None if a is None else a[:k]
    return dataclasses.replace(run, time_s=run.time_s[:k], temperature_K=run.temperature_K[:k],
                               relative_density=run.relative_density[:k], strain_axial=cut(run.strain_axial),
                               strain_radial=cut(run.strain_radial))


def result_json(res: CalibrationResult) -> dict:
    """The RESULT.json content: summary + covariance (physical units) for :mod:`fitting.predict`."""
    names = res.fit.names
    scale = np.array([mdl.PARAMETERS[n].scale for n in names])
    cov = res.fit.cov_internal * np.outer(scale, scale)
    vals = np.array([[f.values[n] for n in names] for f in res.per_seed])
    seed_cov = np.cov(vals.T, ddof=1).reshape(len(names), len(names)) if len(res.per_seed) > 1 else np.zeros((len(names),) * 2)
    out = res.summary()
    excluded = getattr(res, "excluded_beyond_master", {})
    if excluded:
        out["warnings"].append(excluded_warning(excluded, res.settings.stop_density))
    out.update(names=list(names), covariance_gauss_newton=cov.tolist(), covariance_seed=seed_cov.tolist(),
               n_seeds=len(res.per_seed),
               engine=getattr(res, "settings", mdl.EngineSettings()).to_json(),
               sample=getattr(getattr(res, "sample", None), "path", ""),
               T_ref_choice=getattr(res, "T_ref_choice", None),
               excluded_beyond_master_curve=excluded)
    return out
