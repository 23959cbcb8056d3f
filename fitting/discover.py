"""Discrepancy workflow: find where the model and the data disagree, name the missing effect,
add it and show the gap shrink (``fitting discover``).

Steps (docs/physics.md: the Theta collapse is exact for the base model, so any structured
departure is information):

1. Base fit of (ln Delta_ref, Q_b) on all schedules (multi-start Levenberg-Marquardt).
2. Detection, against the stated noise sigma (the sample's ``density_uncertainty``): reduced
   chi^2; lag-1 autocorrelation and Wald-Wolfowitz runs test of the residual signs within each
   run (z scores); the Theta-collapse test (a free ln Delta_ref offset per schedule: a
   significant chi^2 drop means no single Theta maps the schedules onto one curve); and
   non-parametric probes: a smooth multiplier exp(c(u)) on dTheta/dt (piecewise linear in u
   with a second-difference roughness penalty, fitted by Gauss-Newton) with u = temperature,
   time since the start of the run, or density; their shapes point at a class of effect.
3. Naming: base + each applicable library effect (and, when the best one leaves structure,
   pairs with it) refitted in one batch (``jax.vmap`` over candidates x starts x folds: every
   candidate is the same model with all effects present and the inactive ones held at their
   null values, which give the base model exactly). Each is scored by BIC = chi^2 + k ln n
   (known sigma) and by the leave-one-schedule-out RMS density error (fit on the other
   schedules, predict the held-out one). A candidate is named only when it beats the reference
   (the base, or the single for a pair) by both margins (delta BIC < -margin_bic and held-out
   RMS < (1 - margin_held_out) x the reference's) AND its residual is consistent with the noise
   (chi^2 below the lack-of-fit limit of :mod:`fitting.quality`, |z| of autocorrelation and
   runs below ``max_autocorr_z``). Otherwise the verdict is "no missing effect" (the base
   residual is consistent with the noise) or "unexplained structured residual".
   The workflow never reads a ground truth.
4. Uncertainty of the final parameters: Gauss-Newton standard errors (inflated by chi^2_red
   when it exceeds 1) combined with the spread of refits on each of the fitter's packing seeds,
   se_total = sqrt(se_gn^2 + spread^2 (1 + 1/k)) as in :mod:`fitting.calibrate`.
"""
from __future__ import annotations

import dataclasses
import itertools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxsinter.errors import InputError

from . import effects as fx
from . import model as mdl
from .quality import chi2_limit

VERDICTS = ("missing effect named", "no missing effect", "unexplained structured residual")


@dataclasses.dataclass(frozen=True)
class Margins:
    """Stated margins of the naming rule (see the module docstring)."""

    margin_bic: float = 10.0
    margin_held_out: float = 0.15
    max_autocorr_z: float = 3.5
    lm_iterations: int = 40
    probe_knots: int = 8
    probe_roughness: float = 30.0


# --------------------------------------------------------------------------------------------
# the batched model: base + every applicable effect, inactive ones at their null values
# --------------------------------------------------------------------------------------------
def applicable(effects, use_strains: bool):
    """(usable effects, {name: reason skipped})."""
    ok, skipped = [], {}
    for e in effects:
        if e.needs_strains and not use_strains:
            skipped[e.name] = "needs strain columns (strain_axial, strain_radial) and a stated strain_uncertainty"
        else:
            ok.append(e)
    return ok, skipped


class Model:
    """Whitened residuals (model - data)/sigma of all runs as a function of the internal vector
    x = [ln Delta_ref, Q_b/1e5, effect parameters / scale..., per-run ln Delta offsets].

    All runs are concatenated into one ``lax.scan`` (Theta restarts at each run). The per-run
    offsets scale Theta of a run by exp(offset): exact for the base model, the only place they
    are freed (the Theta-collapse test). Residual order: density of every run, then (with
    strains) axial and radial strains; ``run_of`` and ``kind`` (0 density, 1 strain) label them.
    """

    def __init__(self, runs, effects, T_ref, sigma, sigma_strain=None, penalty=None):
        self.runs, self.effects, self.T_ref = list(runs), list(effects), float(T_ref)
        self.names = list(mdl.BASE_PARAMETERS) + [n for e in self.effects for n in e.parameters]
        self.n_model = len(self.names)
        self.names += [f"offset[{r.name}]" for r in self.runs]
        pars = {**mdl.BASE_PARAMETERS, **{n: p for e in self.effects for n, p in e.parameters.items()}}
        self.params = pars
        nm = self.n_model
        self.scale = np.array([pars[n].scale for n in self.names[:nm]] + [1.0] * len(self.runs))
        self.null = np.array([0.0, 0.0] + [pars[n].default / pars[n].scale for n in self.names[2:nm]]
                             + [0.0] * len(self.runs))
        self.lo = np.array([-np.inf] + [pars[n].bounds[0] / pars[n].scale for n in self.names[1:nm]]
                           + [-np.inf] * len(self.runs))
        self.hi = np.array([np.inf] + [pars[n].bounds[1] / pars[n].scale for n in self.names[1:nm]]
                           + [np.inf] * len(self.runs))
        self.use_strains = sigma_strain is not None
        self.sigma = float(sigma)
        self.sigma_strain = None if sigma_strain is None else float(sigma_strain)
        cat = lambda f: np.concatenate([f(r) for r in self.runs])
        T = cat(lambda r: r.temperature_K)
        T0 = cat(lambda r: np.full(r.n, r.temperature_K[0]))
        point_run = cat(lambda r: np.full(r.n, self.runs.index(r)))
        rho = cat(lambda r: r.relative_density)
        t = cat(lambda r: r.time_s - r.time_s[0])
        starts = cat(lambda r: np.arange(r.n) == 0)
        blocks = 3 if self.use_strains else 1
        self.run_of = np.tile(point_run, blocks)
        self.kind = np.repeat(np.arange(blocks) > 0, point_run.size).astype(int)
        self.n_data = self.run_of.size
        obs = [rho] + ([cat(lambda r: r.strain_axial), cat(lambda r: r.strain_radial)] if self.use_strains else [])
        sig = [self.sigma] + ([self.sigma_strain] * 2 if self.use_strains else [])
        # the data are an argument of the compiled functions: runs with the same times,
        # temperatures and effects (other noise seeds, other hidden effects) reuse one compilation
        self.data = (jnp.concatenate([jnp.asarray(o) for o in obs]),
                     jnp.concatenate([jnp.full(o.size, s_) for o, s_ in zip(obs, sig)]))
        key = (t.tobytes(), T.tobytes(), point_run.tobytes(), tuple(e.name for e in self.effects),
               tuple(tuple(e.parameters) for e in self.effects), tuple(e.summary for e in self.effects),
               self.use_strains, self.T_ref,
               None if penalty is None else np.asarray(penalty).tobytes())
        if key not in _COMPILED:
            _COMPILED[key] = _compile(self, t, T, T0, starts, point_run, penalty)
        self._fns = _COMPILED[key]

    def x_from(self, values: dict) -> np.ndarray:
        x = self.null.copy()
        for i, n in enumerate(self.names[:self.n_model]):
            if n in values:
                x[i] = values[n] / self.scale[i]
        return x

    def values(self, x) -> dict:
        return {n: float(x[i] * self.scale[i]) for i, n in enumerate(self.names[:self.n_model])}

    def mask(self, free_names) -> np.ndarray:
        return np.array([float(n in free_names) for n in self.names])

    def fit(self, x0, free, w, marr, n_iter):
        """Batched Levenberg-Marquardt (rows of x0, free, w); ``marr``: one master curve (arrays)
        for every row, or a list of them, one per row. Returns (x, loss) per row."""
        rows = [np.atleast_2d(a) for a in (x0, free, w)]
        n = rows[0].shape[0]
        if isinstance(marr, (list, tuple)):  # one master per row: one call per master (rows are few)
            out = [self.fit(*(a[i:i + 1] for a in rows), m, n_iter) for i, m in enumerate(marr)]
            return np.concatenate([o[0] for o in out]), np.concatenate([o[1] for o in out])
        x, f = self._fns["fit"](*(jnp.asarray(_pad(a)) for a in rows), marr, self.data, n_iter)
        return np.asarray(x)[:n], np.asarray(f)[:n]

    def residuals(self, X, marr) -> np.ndarray:
        X = np.atleast_2d(X)
        return np.asarray(self._fns["res"](jnp.asarray(_pad(X)), marr, self.data))[:X.shape[0]]

    def jacobian(self, x, marr) -> np.ndarray:
        return np.asarray(self._fns["jac"](jnp.asarray(x), marr, self.data))


_COMPILED: dict = {}
BATCH_BUCKETS = (16, 64)  # batches are padded to these sizes (then to multiples of 64): few compilations


def _pad(a):
    n = a.shape[0]
    size = next((b for b in BATCH_BUCKETS if n <= b), -(-n // BATCH_BUCKETS[-1]) * BATCH_BUCKETS[-1])
    return np.concatenate([a, np.repeat(a[-1:], size - n, axis=0)]) if size > n else a


def _compile(model, t, T, T0, starts, point_run, penalty) -> dict:
    """Jitted residual, Jacobian and batched Levenberg-Marquardt of a model layout."""
    nm, names, effs, Tr, strains = model.n_model, model.names, model.effects, model.T_ref, model.use_strains
    scale, lo, hi = jnp.asarray(model.scale), jnp.asarray(model.lo), jnp.asarray(model.hi)
    t, T, T0, starts, point_run = (jnp.asarray(v) for v in (t, T, T0, starts, point_run))

    def res(x, marr, data):
        obs, sig = data
        v = x * scale
        p = {k: v[i] for i, k in enumerate(names[:nm])}
        theta = mdl.effective_theta(marr, t, T, p, Tr, effs, starts=starts) * jnp.exp(v[nm:][point_run])
        o = mdl.observe_at_theta(marr, theta, T, T0, p, effs, strains)
        pred = [o["relative_density"]] + ([o["strain_axial"], o["strain_radial"]] if strains else [])
        r = (jnp.concatenate(pred) - obs) / sig
        return r if penalty is None else jnp.concatenate([r, jnp.asarray(penalty) @ x])

    def one(x0, free, w, m, data, n_iter):
        wf = jnp.concatenate([w, jnp.ones(res(x0, m, data).size - w.size)])

        def loss(x):
            r = res(x, m, data) * wf
            return jnp.where(jnp.all(jnp.isfinite(r)), r @ r, jnp.inf)

        def body(c, _):
            x, lam, f = c
            r = res(x, m, data) * wf
            J = jax.jacfwd(res)(x, m, data) * wf[:, None] * free[None, :]
            g, A = J.T @ r, J.T @ J
            d = jnp.where(free > 0, jnp.maximum(jnp.diag(A), 1e-12), 1.0)
            step = -jnp.linalg.solve(A + lam * jnp.diag(d) + jnp.diag(1.0 - free), g)
            xn = jnp.clip(x + step * free, lo, hi)
            fn = loss(xn)
            ok = jnp.isfinite(fn) & (fn < f)
            return (jnp.where(ok, xn, x), jnp.where(ok, lam * 0.3, lam * 10.0), jnp.where(ok, fn, f)), None

        (x, _, f), _ = jax.lax.scan(body, (x0, jnp.asarray(1e-3), loss(x0)), None, length=n_iter)
        return x, f

    return dict(fit=jax.jit(jax.vmap(one, in_axes=(0, 0, 0, None, None, None)), static_argnums=5),
                res=jax.jit(jax.vmap(res, in_axes=(0, None, None))), jac=jax.jit(jax.jacfwd(res)))


# --------------------------------------------------------------------------------------------
# structure of a residual against the stated noise
# --------------------------------------------------------------------------------------------
def structure(z, run_of, n_params: int, max_z: float) -> dict:
    """Reduced chi^2, pooled lag-1 autocorrelation z and runs-test z of whitened residuals z
    (per run, in time order). ``consistent`` when chi^2 <= the lack-of-fit limit and both |z| <=
    ``max_z``."""
    z = np.asarray(z, float)
    dof = max(z.size - n_params, 1)
    chi2 = float(z @ z) / dof
    num = den = 0.0
    n_pairs, runs_obs, runs_exp, runs_var = 0, 0.0, 0.0, 0.0
    for k in np.unique(run_of):
        r = z[run_of == k]
        r = r - r.mean()
        num += float(r[1:] @ r[:-1])
        den += float(r @ r)
        n_pairs += r.size - 1
        s = r > 0
        n1, n2 = int(s.sum()), int((~s).sum())
        n = n1 + n2
        runs_obs += 1 + int(np.sum(s[1:] != s[:-1]))
        if n1 and n2:
            runs_exp += 2.0 * n1 * n2 / n + 1
            runs_var += 2.0 * n1 * n2 * (2.0 * n1 * n2 - n) / (n * n * (n - 1))
        else:
            runs_exp += 1
    ac = num / den if den > 0 else 0.0
    ac_z = ac * math.sqrt(max(n_pairs, 1))
    runs_z = (runs_obs - runs_exp) / math.sqrt(runs_var) if runs_var > 0 else 0.0
    lim = chi2_limit(dof)
    ok = chi2 <= lim and ac_z <= max_z and runs_z >= -max_z
    return dict(chi2_reduced=chi2, chi2_limit=lim, dof=dof, lag1_autocorrelation=ac, autocorrelation_z=ac_z,
                runs_z=runs_z, consistent_with_noise=bool(ok))


# --------------------------------------------------------------------------------------------
# probes: a smooth multiplier on dTheta/dt against temperature, time or density
# --------------------------------------------------------------------------------------------
def _hat(z, n: int):
    """Piecewise-linear interpolation weights of z (in knot units 0 .. n-1, clamped) on n knots."""
    z = jnp.clip(z, 0.0, n - 1.0)
    return jnp.maximum(0.0, 1.0 - jnp.abs(z[..., None] - jnp.arange(n)))


PROBE_UNITS = {"T": "K", "t": "s", "rho": "1"}


def probe_effect(kind: str, n_knots: int) -> fx.Effect:
    """Effect with the factor exp(c(u)) on dTheta/dt, c piecewise linear on ``n_knots``
    equidistant knots from probe_<kind>_lo to probe_<kind>_hi (u: 'T' in K, 't' in s since the
    start of the run, 'rho' the relative density). The knot range is a parameter held fixed (data
    of the compiled fit, not a constant of it: data sets with other ranges share a compilation)."""
    names = [f"probe_{kind}_{i}" for i in range(n_knots)]
    pars = {n: fx.Parameter("1", 1.0, 0.0, f"ln multiplier at knot {i}", (-5.0, 5.0), None)
            for i, n in enumerate(names)}
    lo, hi = f"probe_{kind}_lo", f"probe_{kind}_hi"
    pars[lo] = fx.Parameter(PROBE_UNITS[kind], 1.0, 0.0, f"first knot ({PROBE_UNITS[kind]}), held fixed", max_rel_se=None)
    pars[hi] = fx.Parameter(PROBE_UNITS[kind], 1.0, 1.0, f"last knot ({PROBE_UNITS[kind]}), held fixed", max_rel_se=None)

    def c_of(p, u):
        z = (u - p[lo]) / (p[hi] - p[lo]) * (n_knots - 1)
        return _hat(z, n_knots) @ jnp.stack([p[n] for n in names])

    if kind == "T":
        return fx.Effect("probe_T", pars, rate_factor=lambda p, Ts, s, rho, Tr: jnp.exp(c_of(p, Ts)))
    if kind == "t":
        return fx.Effect("probe_t", pars, rate_factor=lambda p, Ts, s, rho, Tr: jnp.exp(c_of(p, s)),
                         state_rate=lambda p, Ts, Tr: jnp.ones_like(Ts))
    return fx.Effect("probe_rho", pars, rate_factor=lambda p, Ts, s, rho, Tr: jnp.exp(c_of(p, rho)),
                     uses_density=True)


def run_probes(runs, marr, base_values, T_ref, sigma, margins: Margins, rho_max: float, log=print) -> dict:
    """Fit each probe's coefficients (base parameters fixed at the base fit) with a roughness
    penalty sqrt(lambda) x second differences; returns knots, multipliers and the chi^2 drop."""
    K = margins.probe_knots
    Tmax = max(float(r.temperature_K.max()) for r in runs)
    Tmin = min(float(r.temperature_K.min()) for r in runs)
    tmax = max(float(r.time_s[-1] - r.time_s[0]) for r in runs)
    rho0 = min(float(r.relative_density[0]) for r in runs)
    grids = {"T": np.linspace(max(Tmin, Tmax - 400.0), Tmax, K), "t": np.linspace(0.0, tmax, K),
             "rho": np.linspace(rho0, rho_max, K)}
    D2 = np.diff(np.eye(K), 2, axis=0) * math.sqrt(margins.probe_roughness)
    # the three probes in one model (each at zero, i.e. a factor 1, while another is fitted): one
    # compilation and one batched fit for all three
    probes = [probe_effect(kind, K) for kind in grids]
    pen = np.zeros((len(probes) * (K - 2), 2 + len(probes) * (K + 2) + len(runs)))
    for i in range(len(probes)):
        pen[i * (K - 2):(i + 1) * (K - 2), 2 + i * (K + 2):2 + i * (K + 2) + K] = D2
    m = Model(runs, probes, T_ref, sigma, penalty=jnp.asarray(pen))
    x0 = m.x_from(dict(base_values, **{f"probe_{k}_{end}": float(g[j]) for k, g in grids.items()
                                       for end, j in (("lo", 0), ("hi", -1))}))
    free = np.stack([m.mask([n for n in e.parameters if not n.endswith(("_lo", "_hi"))]) for e in probes])
    x, f = m.fit(np.tile(x0, (len(probes), 1)), free, np.ones((len(probes), m.n_data)), marr, margins.lm_iterations)
    z0 = m.residuals(x0[None], marr)[0][:m.n_data]
    Z = m.residuals(x, marr)[:, :m.n_data]
    out = {}
    for i, kind in enumerate(grids):
        c = x[i][2 + i * (K + 2):2 + i * (K + 2) + K]
        mult = np.exp(c - c.mean())
        out[kind] = dict(knots=grids[kind].tolist(), unit={"T": "K", "t": "s", "rho": "1"}[kind],
                         multiplier=mult.tolist(), chi2_drop=float(z0 @ z0 - Z[i] @ Z[i]),
                         trend="rising" if mult[-1] > 1.1 * mult[0] else "falling" if mult[-1] < mult[0] / 1.1
                         else "flat")
        if log:
            log(f"  probe vs {kind}: multiplier {np.round(mult, 2).tolist()} (chi^2 drop {out[kind]['chi2_drop']:.1f})")
    hints = []
    if out["T"]["trend"] == "rising" and out["T"]["chi2_drop"] > margins.margin_bic:
        hints.append("rising with T: a second mechanism (or a temperature lag)")
    if out["t"]["trend"] == "falling" and out["t"]["chi2_drop"] > margins.margin_bic:
        hints.append("falling with time: coarsening")
    if out["rho"]["multiplier"][-1] < 0.5 * max(out["rho"]["multiplier"]) and out["rho"]["chi2_drop"] > margins.margin_bic:
        hints.append("collapsing near a density: trapped gas")
    out["points_at"] = hints
    return out


# --------------------------------------------------------------------------------------------
# candidates
# --------------------------------------------------------------------------------------------
def _fit_candidates(model, cands, base_x, marr, margins, extra=()):
    """Fit every candidate (tuple of effects) on all data and with each schedule held out, in one
    batch with the ``extra`` rows (x0, free) fitted on all data.

    Returns per candidate: best x on all data, its loss, and the held-out density residuals;
    and (x, loss) of each extra row."""
    n_runs = len(model.runs)
    rows, meta = [], []
    for ci, effs in enumerate(cands):
        free = model.mask(list(mdl.BASE_PARAMETERS) + [n for e in effs for n in e.parameters])
        starts = [dict()]
        if effs:
            sp = [e.start_points() for e in effs]
            starts = [dict(kv for d in combo for kv in d.items())
                      for combo in (zip(*[itertools.islice(itertools.cycle(s), max(map(len, sp))) for s in sp]))]
        for st in starts:
            x0 = base_x.copy()
            for n, v in st.items():
                x0[model.names.index(n)] = v / model.scale[model.names.index(n)]
            for fold in range(n_runs + 1):
                w = np.ones(model.n_data) if fold == 0 else (model.run_of != fold - 1).astype(float)
                rows.append((x0, free, w))
                meta.append((ci, fold))
    n_cand = len(rows)
    rows += [(x0, free, np.ones(model.n_data)) for x0, free in extra]
    X0, F, W = (np.stack([r[i] for r in rows]) for i in range(3))
    x, f = model.fit(X0, F, W, marr, margins.lm_iterations)
    extra_fits = [(x[j], float(f[j])) for j in range(n_cand, len(rows))]
    x, f, F = x[:n_cand], f[:n_cand], F[:n_cand]
    Z = model.residuals(x, marr)
    out = []
    for ci in range(len(cands)):
        best = {}
        for j, (c, fold) in enumerate(meta):
            if c == ci and (fold not in best or f[j] < f[best[fold]]):
                best[fold] = j
        held = []
        for fold in range(1, n_runs + 1):
            z = Z[best[fold]]
            sel = (model.run_of == fold - 1) & (model.kind == 0)
            held.append(z[sel] * model.sigma)
        out.append(dict(x=x[best[0]], loss=float(f[best[0]]), z=Z[best[0]], held_out=np.concatenate(held),
                        free=F[best[0]]))
    return out, extra_fits


def _summarise(model, effs, fit, n, base, margins, mean_z_kind=0):
    k = int(fit["free"].sum())
    bic = fit["loss"] + k * math.log(n)
    dens = (model.kind == 0)
    z = fit["z"][:model.n_data]
    st = structure(z[dens], model.run_of[dens], k, margins.max_autocorr_z)
    if model.use_strains:
        st_e = structure(z[~dens], model.run_of[~dens], k, margins.max_autocorr_z)
        st["strains"] = st_e
        st["consistent_with_noise"] = st["consistent_with_noise"] and st_e["consistent_with_noise"]
    r = z[dens] * model.sigma
    ends = np.cumsum([run.n for run in model.runs])[:-1]
    per_run = {run.name: float(np.sqrt(np.mean(h**2))) for run, h in zip(model.runs, np.split(fit["held_out"], ends))}
    d = dict(name="+".join(e.name for e in effs) or "base", effects=[e.name for e in effs], bic=bic, n_params=k,
             chi2=fit["loss"], held_out_rms=float(np.sqrt(np.mean(fit["held_out"] ** 2))),
             held_out_rms_per_run=per_run,
             rms=float(np.sqrt(np.mean(r**2))), max=float(np.max(np.abs(r))), structure=st,
             values=model.values(fit["x"]), _fit=fit)
    if model.use_strains:
        d["rms_strain"] = float(np.sqrt(np.mean((z[~dens] * model.sigma_strain) ** 2)))
    if base is not None:
        d["delta_bic"] = bic - base["bic"]
    return d


def _beats(c, ref, margins):
    return (c["bic"] - ref["bic"] < -margins.margin_bic
            and c["held_out_rms"] < (1.0 - margins.margin_held_out) * ref["held_out_rms"])


def _se_gauss_newton(model, fit, marr):
    """Gauss-Newton standard errors (physical units) of the free parameters, x sqrt(max(1, chi^2_red))."""
    free = fit["free"] > 0
    J = model.jacobian(fit["x"], marr)[:model.n_data][:, free]
    chi2r = max(1.0, fit["loss"] / max(model.n_data - free.sum(), 1))
    return np.sqrt(np.diag(np.linalg.pinv(J.T @ J) * chi2r)) * model.scale[free]


def _uncertainty(model, fit, masters, mean_marr, margins):
    """Gauss-Newton SE and the seed spread of refits on each master."""
    free = fit["free"] > 0
    se_gn = _se_gauss_newton(model, fit, mean_marr)
    k = len(masters)
    x, _ = model.fit(np.tile(fit["x"], (k, 1)), np.tile(fit["free"], (k, 1)), np.ones((k, model.n_data)),
                     [m.arrays() for m in masters], margins.lm_iterations)
    per_seed = x[:, free] * model.scale[free]
    k = len(masters)
    spread = per_seed.std(axis=0, ddof=1) if k > 1 else np.zeros(free.sum())
    names = [n for n, f in zip(model.names, free) if f]
    out = {}
    for i, n in enumerate(names):
        p = model.params[n]
        out[n] = dict(value=float(fit["x"][model.names.index(n)] * model.scale[model.names.index(n)]), unit=p.unit,
                      se=float(np.sqrt(se_gn[i] ** 2 + spread[i] ** 2 * (1 + 1.0 / max(k, 1)))),
                      se_kind="gauss_newton and packing-seed spread",
                      se_gauss_newton=float(se_gn[i]), seed_spread=float(spread[i]), per_seed=per_seed[:, i].tolist(),
                      description=p.description)
    return out


def discover(runs, masters, T_ref: float, sigma: float, initial: dict, *, sigma_strain: float | None = None,
             candidates=None, margins: Margins = Margins(), log=print) -> dict:
    """The discrepancy workflow on measured ``runs`` with the fitter's own master curves.

    Args:
      runs: MeasuredRun list (>= 2 schedules; a hold and several heating rates separate lag,
        Q_b and coarsening).
      masters: the fitter's master curves (one per packing seed); the fit uses their mean.
      T_ref: reference temperature (K). sigma: stated density noise (1).
      initial: starting ln Delta_ref and Q_b (physical units).
      sigma_strain: stated strain noise (1); None = strains unused (effects needing them skipped).
      candidates: effect names to consider (default: the whole registry).
    Returns the report (a JSON-able dict; see ``fitting discover``).
    """
    t0 = time.time()
    if not sigma or not sigma > 0:
        raise InputError("density_uncertainty", sigma, "discover needs the stated density noise sigma > 0")
    masters = list(masters)
    mean = mdl.MasterCurve.mean(masters) if len(masters) > 1 else masters[0]
    marr = mean.arrays()
    use_strains = sigma_strain is not None and all(r.strain_axial is not None for r in runs)
    effs, skipped = applicable(fx.by_name(candidates or list(fx.EFFECTS)), use_strains)
    model = Model(runs, effs, T_ref, sigma, sigma_strain if use_strains else None)
    n = model.n_data
    say = log or (lambda *a: None)
    say(f"discover: {len(runs)} runs, {n} residuals, sigma {sigma:g}; candidates {[e.name for e in effs]}"
        + (f"; skipped {sorted(skipped)}" if skipped else ""))

    # 1. base fit (multi-start grid around the initial values)
    base_free = model.mask(list(mdl.BASE_PARAMETERS))
    starts = []
    for dl in (0.0, math.log(10.0), -math.log(10.0)):
        for dq in (1.0, 0.8, 1.2):
            starts.append(model.x_from(dict(log_delta_ref=initial["log_delta_ref"] + dl, Q_b=initial["Q_b"] * dq)))
    xb, fb = model.fit(np.stack(starts), np.tile(base_free, (len(starts), 1)), np.ones((len(starts), n)), marr,
                       margins.lm_iterations)
    base_x = xb[int(np.argmin(fb))]
    t_base = time.time()
    say(f"[1/4] base fit: chi^2 {fb.min():.1f} for {n} points ({time.time() - t0:.1f} s)")

    # 2. candidates: base, each effect, the Theta-collapse test (per-run offsets)
    cands = [()] + [(e,) for e in effs]
    off_free = base_free + model.mask([nm for nm in model.names if nm.startswith("offset[")])
    off_free[model.names.index(f"offset[{runs[0].name}]")] = 0.0
    fits, ((xo, fo),) = _fit_candidates(model, cands, base_x, marr, margins, extra=[(base_x, off_free)])
    base = _summarise(model, (), fits[0], n, None, margins)
    base["delta_bic"] = 0.0
    singles = [_summarise(model, c, f, n, base, margins) for c, f in zip(cands[1:], fits[1:])]
    from scipy.stats import chi2 as chi2_dist

    d_chi2 = base["chi2"] - fo
    collapse = dict(chi2_drop=d_chi2, dof=len(runs) - 1, p_value=float(chi2_dist.sf(d_chi2, max(len(runs) - 1, 1))),
                    offsets_ln_delta={r.name: float(xo[model.names.index(f"offset[{r.name}]")]) for r in runs})
    collapse["collapses"] = bool(collapse["p_value"] > 1e-3)
    say(f"[2/4] detection: chi^2_red {base['structure']['chi2_reduced']:.2f} (limit {base['structure']['chi2_limit']:.2f}), "
        f"autocorrelation z {base['structure']['autocorrelation_z']:.1f}, runs z {base['structure']['runs_z']:.1f}, "
        f"Theta collapse p = {collapse['p_value']:.2g}")
    for c in singles:
        say(f"  {c['name']:18s} delta BIC {c['delta_bic']:9.1f}  held-out RMS {c['held_out_rms']:.4f} "
            f"(base {base['held_out_rms']:.4f})  chi^2_red {c['structure']['chi2_reduced']:.2f}")
    rho_max = float(np.max(mean.relative_density))
    probes = run_probes(runs, marr, model.values(base_x), T_ref, sigma, margins,
                        min(rho_max, max(float(r.relative_density.max()) for r in runs)), log=say)

    # 3. naming
    elig = sorted([c for c in singles if _beats(c, base, margins)], key=lambda c: c["bic"])
    final, all_cands = (elig[0] if elig else base), [base] + singles
    if not final["structure"]["consistent_with_noise"] and len(singles) > 1:
        # one effect alone leaves structure: pairs with the single of lowest BIC (eligible or not:
        # two effects can compensate each other so that neither alone predicts a held-out run)
        lead = fx.EFFECTS[min(singles, key=lambda c: c["bic"])["effects"][0]]
        pairs = [tuple(e for e in effs if e in (lead, o)) for o in effs if o is not lead]
        say(f"[3/4] {final['name']} leaves structure: fitting {len(pairs)} pairs with {lead.name}")
        pf, _ = _fit_candidates(model, pairs, base_x, marr, margins)
        pcs = [_summarise(model, c, f, n, base, margins) for c, f in zip(pairs, pf)]
        all_cands += pcs
        for c in pcs:
            say(f"  {c['name']:32s} delta BIC {c['delta_bic']:9.1f}  held-out RMS {c['held_out_rms']:.4f}  "
                f"chi^2_red {c['structure']['chi2_reduced']:.2f}")
        pel = sorted([c for c in pcs if _beats(c, base, margins) and (final is base or _beats(c, final, margins))],
                     key=lambda c: c["bic"])
        if pel:
            final = pel[0]
    consistent = final["structure"]["consistent_with_noise"]
    if final is base:
        verdict = VERDICTS[1] if consistent else VERDICTS[2]
    else:
        verdict = VERDICTS[0] if consistent else VERDICTS[2]
    if verdict != VERDICTS[0]:
        final = base  # nothing named: the final model is the base (the candidates stay in the report)
    named = final["effects"]
    say(f"[3/4] verdict: {verdict}" + (f": {named}" if named else ""))

    # 4. parameters with standard errors (Gauss-Newton + packing-seed spread)
    for c in all_cands:  # Gauss-Newton SE here; the final model's also include the packing-seed spread
        free = c["_fit"]["free"]
        se = iter(_se_gauss_newton(model, c["_fit"], marr))
        c["parameters"] = {nm: dict(value=v, unit=model.params[nm].unit, se=float(next(se)), se_kind="gauss_newton")
                           for nm, v in c["values"].items() if free[model.names.index(nm)] > 0}
    say("[4/4] standard errors: refits on each packing seed")
    final["parameters"] = _uncertainty(model, final["_fit"], masters, marr, margins)
    if final is not base:
        base["parameters"] = _uncertainty(model, base["_fit"], masters, marr, margins)
    report = dict(
        verdict=verdict, named=named,
        candidates=[dict(name=c["name"], effects=c["effects"], delta_bic=c["delta_bic"], held_out_rms=c["held_out_rms"],
                         held_out_rms_per_run=c["held_out_rms_per_run"],
                         rms=c["rms"], max=c["max"], chi2_reduced=c["structure"]["chi2_reduced"],
                         consistent_with_noise=c["structure"]["consistent_with_noise"],
                         beats_base=bool(c is not base and _beats(c, base, margins)), parameters=c["parameters"])
                    for c in all_cands],
        gap_before=dict(rms=base["rms"], max=base["max"], held_out_rms=base["held_out_rms"],
                        held_out_rms_per_run=base["held_out_rms_per_run"],
                        **({"rms_strain": base["rms_strain"]} if "rms_strain" in base else {})),
        gap_after=dict(rms=final["rms"], max=final["max"], held_out_rms=final["held_out_rms"],
                       held_out_rms_per_run=final["held_out_rms_per_run"],
                       **({"rms_strain": final["rms_strain"]} if "rms_strain" in final else {})),
        final=dict(effects=final["effects"], parameters=final["parameters"]),
        detection=dict(base=base["structure"], final=final["structure"], theta_collapse=collapse),
        probes=probes, skipped=skipped, noise=dict(density=sigma, strain=sigma_strain if use_strains else None),
        margins=dataclasses.asdict(margins), T_ref_K=T_ref, n_data=n, runs=[r.name for r in runs],
        master_curves=[m.info for m in masters],
        timings_s=dict(base_fit=t_base - t0, total=time.time() - t0))
    say(f"[4/4] gap: RMS {report['gap_before']['rms']:.4f} -> {report['gap_after']['rms']:.4f}, held-out "
        f"{report['gap_before']['held_out_rms']:.4f} -> {report['gap_after']['held_out_rms']:.4f} "
        f"({time.time() - t0:.0f} s)")
    return report


def curves(report: dict, runs, masters) -> dict:
    """Base and final model curves at the measured times (for the figure)."""
    mean = mdl.MasterCurve.mean(masters) if len(masters) > 1 else masters[0]
    marr = mean.arrays()
    out = {}
    for key, effs in (("base", []), ("final", report["final"]["effects"])):
        cand = next(c for c in report["candidates"] if c["effects"] == list(effs))
        vals = {n: v["value"] for n, v in cand["parameters"].items()}
        out[key] = [np.asarray(mdl.observe(marr, r.time_s, r.temperature_K, vals, report["T_ref_K"])["relative_density"])
                    for r in runs]
    return out
