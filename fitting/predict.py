"""Predict another sample (e.g. the porous one) with calibrated parameters, without refitting.

The sample's own packing realisations (fitter's seeds) give its master curves rho(Theta); the
calibrated (ln Delta_ref, Q_b, ...) map the measured schedules to Theta. The prediction is the
seed mean; the band combines parameter uncertainty (draws from the Gauss-Newton covariance plus
the seed-to-seed covariance of the calibration, x (1 + 1/k)) and the realisation spread of the
predicted sample (every draw is evaluated on every seed's master curve).

A predicted point whose Theta lies beyond the end of a simulated master curve is outside what
the engine computed: it is flagged per run (``beyond_master_curve``), warned about, and marked in
the CSV; the master curve's bounded extension keeps its density below 1.
"""
from __future__ import annotations

import csv
import dataclasses
import functools
import json
import pathlib
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxsinter.errors import InputError

from . import model as mdl
from . import quality
from .calibrate import engine_settings, load_config
from .measured import read_sample


@dataclasses.dataclass
class Prediction:
    """Per run: times, measured and predicted densities, band, per-seed curves; RMS errors."""

    runs: list
    predicted: list  # (n,) seed-mean prediction per run
    per_seed: list  # (k, n) per run
    band_lo: list
    band_hi: list
    rms: dict  # run -> RMS density error; "all" -> pooled
    params: dict
    masters: list
    level: float
    timings: dict
    beyond: list = dataclasses.field(default_factory=list)  # (n,) bool per run: Theta beyond a master curve

    def extrapolation(self) -> dict:
        return {r.name: dict(n_beyond=int(b.sum()), n=int(b.size), first_index=int(np.argmax(b)) if b.any() else None)
                for r, b in zip(self.runs, self.beyond)}

    def summary(self) -> dict:
        ext = self.extrapolation()
        w = quality.extrapolation_warning(ext, "predicted points")
        return dict(rms_density_error=self.rms, params=self.params, band_level=self.level,
                    beyond_master_curve=ext, warnings=[w] if w else [],
                    runs=[r.name for r in self.runs],
                    max_band_halfwidth={r.name: float(np.max(hi - lo) / 2) for r, lo, hi in
                                        zip(self.runs, self.band_lo, self.band_hi)},
                    master_curves=[m.info for m in self.masters], timings_s=self.timings)


def load_params(path) -> dict:
    """Read a calibration RESULT.json: values, names, covariances."""
    path = pathlib.Path(path)
    if not path.is_file():
        raise InputError("--params", str(path), "calibration result not found")
    d = json.loads(path.read_text())
    for k in ("parameters", "names", "covariance_gauss_newton", "T_ref_K"):
        if k not in d:
            raise InputError(f"{path.name}: {k}", None, "missing; not a calibration result of `fitting calibrate`")
    return d


@functools.partial(jax.jit, static_argnums=(4,))
def _observe_draws(master: dict, t, T, draws: dict, T_ref: float):
    """((n_draws, n) densities, (n_draws, n) Theta) of one run on one master curve, one compiled
    and vmapped evaluation for all parameter draws (``draws``: parameter -> (n_draws,) values)."""
    def one(p):
        o = mdl.observe(master, t, T, p, T_ref)
        return o["relative_density"], o["theta"]

    return jax.vmap(one)(draws)


def predict_runs(runs, masters, values: dict, T_ref: float, cov=None, names=(), n_draws: int = 200,
                 level: float = 0.95, seed: int = 0) -> Prediction:
    """Predict ``runs`` from master curves and physical parameter values (no fitting)."""
    t0 = time.time()
    values = mdl.full_params(values)
    arrs = [m.arrays() for m in masters]
    draws = [values]
    if cov is not None and n_draws > 0 and len(names):
        rng = np.random.default_rng(seed)
        c = np.asarray(cov)
        mu = np.array([values[n] for n in names])
        try:
            L = np.linalg.cholesky(c + 1e-30 * np.eye(len(names)))
            z = rng.standard_normal((n_draws, len(names)))
            X = mu + z @ L.T
        except np.linalg.LinAlgError:
            X = rng.multivariate_normal(mu, c, n_draws)
        for x in X:
            v = dict(values)
            v.update({n: float(x[i]) for i, n in enumerate(names)})
            draws.append(v)
    stacked = {k: jnp.asarray([v[k] for v in draws]) for k in draws[0]}  # row 0: the values themselves
    pred, per, lo, hi, rms, beyond = [], [], [], [], {}, []
    sq = []
    for r in runs:
        t, T = jnp.asarray(r.time_s), jnp.asarray(r.temperature_K)
        obs = [tuple(np.asarray(x) for x in _observe_draws(a, t, T, stacked, float(T_ref))) for a in arrs]
        ps = np.array([rho[0] for rho, _ in obs])
        beyond.append(np.any([quality.beyond_master(theta[0], m.log_theta[-1]) for (_, theta), m in zip(obs, masters)],
                             axis=0))
        mean = ps.mean(axis=0)
        allc = np.concatenate([rho for rho, _ in obs])
        q = (1 - level) / 2
        lo.append(np.quantile(allc, q, axis=0))
        hi.append(np.quantile(allc, 1 - q, axis=0))
        pred.append(mean)
        per.append(ps)
        e = mean - r.relative_density
        rms[r.name] = float(np.sqrt(np.mean(e**2)))
        sq.append(e**2)
    rms["all"] = float(np.sqrt(np.mean(np.concatenate(sq))))
    out = Prediction(list(runs), pred, per, lo, hi, rms, dict(values), list(masters), level,
                     dict(predict_s=time.time() - t0), beyond)
    w = quality.extrapolation_warning(out.extrapolation(), "predicted points")
    if w:
        warnings.warn("prediction: " + w, UserWarning, stacklevel=2)
    return out


def parameter_covariance(res_json: dict) -> np.ndarray:
    """Gauss-Newton covariance + seed covariance x (1 + 1/k) (physical units)."""
    cov = np.asarray(res_json["covariance_gauss_newton"])
    k = int(res_json.get("n_seeds", 1))
    if k > 1 and "covariance_seed" in res_json:
        cov = cov + np.asarray(res_json["covariance_seed"]) * (1 + 1 / k)
    return cov


def run_prediction(cfg, params, log=print, override: dict | None = None) -> Prediction:
    """Simulate the target sample's realisations (cached) and predict its runs.

    Args:
      cfg: predict config (path or dict); params: RESULT.json path or dict.
      override: physical parameter values replacing the calibrated ones (e.g. for a sensitivity check).
    """
    t0 = time.time()
    if not isinstance(cfg, dict):
        cfg = load_config(cfg)
    if not isinstance(params, dict):
        params = load_params(params)
    sample = read_sample(cfg["data"]["sample"], cfg["data"].get("runs"))
    st = engine_settings(cfg)
    T_ref = float(params["T_ref_K"])
    if abs(T_ref - st.T_ref_K) > 1e-9:
        st = dataclasses.replace(st, T_ref_K=T_ref)
    seeds = [int(s) for s in cfg.get("simulation", {}).get("seeds", [21, 22, 23])]
    masters = mdl.simulate_master_curves(sample.meta, seeds, st, log=log)
    t1 = time.time()
    names = list(params["names"])
    values = {n: params["parameters"][n]["value"] for n in names}
    values.update(params.get("fixed", {}))
    if override:
        values.update(override)
    band = cfg.get("band", {})
    pred = predict_runs(sample.runs, masters, values, T_ref, parameter_covariance(params), names,
                        int(band.get("n_draws", 200)), float(band.get("level", 0.95)))
    pred.timings.update(simulate_s=t1 - t0, total_s=time.time() - t0)
    pred.sample = sample
    return pred


def write_prediction_csv(pred: Prediction, path) -> None:
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["run", "time_s", "temperature_K", "measured_relative_density", "predicted_relative_density",
                    f"band_lo_{int(round(pred.level * 100))}", f"band_hi_{int(round(pred.level * 100))}",
                    "seed_min", "seed_max", "beyond_master_curve"])
        for r, m, lo, hi, ps, b in zip(pred.runs, pred.predicted, pred.band_lo, pred.band_hi, pred.per_seed,
                                       pred.beyond):
            for i in range(r.n):
                w.writerow([r.name, f"{r.time_s[i]:.3f}", f"{r.temperature_K[i]:.3f}", f"{r.relative_density[i]:.6f}",
                            f"{m[i]:.6f}", f"{lo[i]:.6f}", f"{hi[i]:.6f}", f"{ps[:, i].min():.6f}",
                            f"{ps[:, i].max():.6f}", int(b[i])])
