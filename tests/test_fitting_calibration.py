"""End-to-end calibration on data_synthetic/ (slow: engine runs, cached on disk under
$JAXSINTER_FITTING_CACHE or ~/.cache/jaxsinter/fitting; the cache key contains a hash of the
engine sources, so a changed engine re-simulates).

The measured curves are engine runs (data_synthetic/make_data.py) of one packing realisation per
data set at N = 1 000, made at an eighth of the fitter's step; the fitter runs its own seeds at its own N
(the settings of data_synthetic/calibrate.toml and predict.toml, what `fitting demo` runs, so in
one CI job these master curves come from the demo's cache). Why (a) is not run on the data's own
packing: a DEM trajectory bifurcates at contact events, so the same packing simulated with other
floating-point rounding (another CPU's vector instructions, XLA_FLAGS=--xla_cpu_max_isa) is another
realisation: at N = 1 000 the data's packing re-run on an AVX2 CPU lies 0.0016-0.0022 below the
noise-free data in mean (RMS 0.0018-0.0022, max 0.0028) and gives Delta_ref 3.8 % high, where the
CPU that made the data gave agreement within the noise. The realisation error belongs to (b),
whose se_total carries the seed spread. Two recovery checks:

  (a) machinery check: curves the fitter's model describes exactly (its own seed-mean master
      curve at the true Delta_ref and Q_b, plus the data's own noise draw, measured - noise-free
      in ground_truth.json): from Delta_ref/10 and 0.8 Q_b the fit recovers both parameters
      within 3 Gauss-Newton standard errors and estimates the noise sigma = 0.002;
  (b) transfer check: the fitter's own seeds at its default N: the truth lies within 2 se_total for
      both parameters, with se_total including the seed spread, and the reported Delta_ref-Q_b
      correlation agrees with one measured by profiling.

The issue's bounds on three data sets (Delta_ref within 5 %, Q_b within 3 %) and on the porous
prediction (RMS <= 0.004) are tests/test_fitting_representative.py.
"""
import copy
import dataclasses
import json
import math
import pathlib

import numpy as np
import pytest

from fitting import calibrate as cal
from fitting import model as mdl
from fitting import predict as prd
from fitting.measured import read_sample

DATA = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic"
pytestmark = pytest.mark.slow

NAMES = ("log_delta_ref", "Q_b")


@pytest.fixture(scope="module")
def truth():
    return json.loads((DATA / "ground_truth.json").read_text())


@pytest.fixture(scope="module")
def configs():
    return cal.load_config(DATA / "calibrate.toml"), cal.load_config(DATA / "predict.toml")


@pytest.fixture(scope="module")
def samples():
    return read_sample(DATA / "regular.json"), read_sample(DATA / "porous.json")


def _initial(truth):
    return dict(log_delta_ref=truth["log_delta_ref"] - math.log(10.0), Q_b=0.8 * truth["Q_b_J_per_mol"])


@pytest.fixture(scope="module")
def fitter_masters(configs, samples):
    """The fitter's own (independent) seeds at its default N and step (the configs as they are)."""
    cr, cp = configs
    reg, por = samples
    return (mdl.simulate_master_curves(reg.meta, _seeds(cr), cal.engine_settings(cr), log=None),
            mdl.simulate_master_curves(por.meta, _seeds(cp), cal.engine_settings(cp), log=None))


def _seeds(cfg):
    return [int(x) for x in cfg["simulation"]["seeds"]]


def _true_theta(truth, run):
    """Reduced time (m^6/J) of a run at the true Delta_ref and Q_b."""
    return mdl.theta_on_times(run.time_s, run.temperature_K, truth["log_delta_ref"], truth["Q_b_J_per_mol"],
                              truth["T_ref_K"])


def _exact_model_runs(truth, masters, runs):
    """The runs with the density the fitter's own seed-mean master curve gives at the true
    parameters, plus the data's own noise draw (measured - noise-free)."""
    m = mdl.MasterCurve.mean(masters).arrays()
    out = []
    for run in runs:
        v = truth["samples"]["regular"][run.name]
        theta = _true_theta(truth, run)
        noise = run.relative_density - np.asarray(v["relative_density_noise_free"])
        out.append(dataclasses.replace(run, relative_density=np.asarray(mdl.master_at_theta(m, theta)) + noise))
    return out


@pytest.fixture(scope="module")
def exact_model_fit(truth, configs, fitter_masters, samples):
    runs = _exact_model_runs(truth, fitter_masters[0], samples[0].runs)
    res = cal.calibrate(runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"], seeds=_seeds(configs[0]))
    return res, cal.result_json(res)


@pytest.fixture(scope="module")
def transfer_fit(truth, configs, fitter_masters, samples):
    res = cal.calibrate(samples[0].runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"],
                        seeds=_seeds(configs[0]))
    return res, cal.result_json(res)


def test_machinery_recovers_delta_ref_and_q_b_from_curves_the_model_describes(exact_model_fit, truth, samples):
    # the fitter's reduced time at the truth is the data generator's (integrated independently)
    for run in samples[0].runs:
        theta = _true_theta(truth, run)
        assert float(theta[-1]) == pytest.approx(truth["samples"]["regular"][run.name]["theta_end_m6_per_J"], rel=1e-4)
    res, d = exact_model_fit
    p = d["parameters"]
    z = {n: abs(p[n]["value"] - t) / p[n]["se_gauss_newton"]
         for n, t in (("log_delta_ref", truth["log_delta_ref"]), ("Q_b", truth["Q_b_J_per_mol"]))}
    print(f"\n(a) exact model: Delta_ref/true = {p['delta_ref']['value'] / truth['delta_ref_m6_per_J_s']:.4f} "
          f"(SE {p['log_delta_ref']['se_gauss_newton']:.4f}), Q_b/true = {p['Q_b']['value'] / truth['Q_b_J_per_mol']:.4f} "
          f"(SE {p['Q_b']['se_gauss_newton'] / 1e3:.2f} kJ/mol), |err|/se {z}, sigma {d['sigma_estimate']:.4f}")
    # the errors are the noise's alone: 3 standard errors (a Gaussian error beyond 3 se has odds 0.3 %)
    assert all(v < 3.0 for v in z.values()), z
    assert d["identifiability"]["identifiable"], d["identifiability"]
    assert d["convergence"]["n_reached_best"] >= 2
    # the residual is the measurement noise
    assert 0.0015 < d["sigma_estimate"] < 0.0026, d["sigma_estimate"]


def test_transfer_with_independent_seeds_truth_within_two_se_total(transfer_fit, truth):
    res, d = transfer_fit
    p = d["parameters"]
    assert d["n_simulations"] == len(d["seeds"]) >= 3
    msg = []
    for name, true in (("log_delta_ref", truth["log_delta_ref"]), ("Q_b", truth["Q_b_J_per_mol"])):
        se = p[name]["se_total"]
        msg.append(f"{name}: value {p[name]['value']:.6g}, true {true:.6g}, |err|/se_total "
                   f"{abs(p[name]['value'] - true) / se:.2f}, se_gn {p[name]['se_gauss_newton']:.3g}, "
                   f"spread {p[name]['seed_spread']:.3g}")
        assert se > 0 and np.isfinite(se)
        assert p[name]["seed_spread"] > 0  # se_total contains the realisation spread
        assert se > p[name]["se_gauss_newton"]
        assert abs(p[name]["value"] - true) <= 2 * se, msg
    print("\n(b) transfer (seeds %s):\n  " % d["seeds"] + "\n  ".join(msg))
    # and the error model is not absurdly loose: below a factor ~1.6 on Delta, < 15 kJ/mol on Q_b
    assert p["log_delta_ref"]["se_total"] < 0.5
    assert p["Q_b"]["se_total"] < 15e3
    # the reported Delta_ref-Q_b correlation, measured independently by profiling: refit ln Delta_ref
    # with Q_b held at Q +- se(Q) on the same master curve; for a locally quadratic loss the refit
    # moves ln Delta_ref by corr * se(ln Delta) per se(Q) (conditional mean of a Gaussian)
    corr = d["correlation"]["log_delta_ref,Q_b"]
    se_l, se_q = p["log_delta_ref"]["se_gauss_newton"], p["Q_b"]["se_gauss_newton"]
    q_hat, l_hat = p["Q_b"]["value"], p["log_delta_ref"]["value"]
    profile = [cal.fit_master(res.runs, res.mean_master, ("log_delta_ref",), {"log_delta_ref": l_hat},
                              {"Q_b": q_hat + sign * se_q}, res.T_ref, warn=False).values["log_delta_ref"]
               for sign in (1.0, -1.0)]
    corr_profile = (profile[0] - profile[1]) / (2.0 * se_l)
    print(f"  correlation ln Delta_ref-Q_b: reported {corr:+.4f}, by profiling {corr_profile:+.4f}")
    assert abs(corr_profile - corr) < 0.05, (corr, corr_profile)
    # positive: a higher Q_b slows the ramps below T_ref, which a higher Delta_ref makes up for
    assert corr > 0.1, corr
    assert d["convergence"]["n_reached_best"] >= 2


def _predict(runs, masters, d, override=None):
    names = list(d["names"])
    values = {n: d["parameters"][n]["value"] for n in names}
    values.update(d.get("fixed", {}))
    values.update(override or {})
    return prd.predict_runs(runs, masters, values, d["T_ref_K"], prd.parameter_covariance(d), names, 100, 0.95)


def test_porous_prediction_band_and_sensitivity(transfer_fit, fitter_masters, samples):
    """The porous sample predicted without refit from (b), on the fitter's own porous seeds: the band
    holds the measured points (within twice the noise), and Delta_ref doubled predicts clearly
    worse (the prediction tests the parameters, not only the powder)."""
    _, d = transfer_fit
    runs = samples[1].runs
    pred = _predict(runs, fitter_masters[1], d)
    doubled = _predict(runs, fitter_masters[1], d, {"log_delta_ref": d["parameters"]["log_delta_ref"]["value"] + math.log(2)})
    print(f"\nporous RMS {pred.rms['all']:.4f} (Delta_ref x2: {doubled.rms['all']:.4f})")
    assert doubled.rms["all"] > 2 * pred.rms["all"] and doubled.rms["all"] > 0.01, (pred.rms, doubled.rms)
    for r, lo, hi in zip(pred.runs, pred.band_lo, pred.band_hi):
        assert np.all(hi >= lo) and np.max(hi - lo) > 0
        inside = np.mean((r.relative_density >= lo - 0.004) & (r.relative_density <= hi + 0.004))
        assert inside > 0.8, (r.name, inside)


def test_isothermal_alone_flags_q_b(truth, configs, fitter_masters, samples):
    runs = [r for r in samples[0].runs if r.name == "iso1323"]
    with pytest.warns(UserWarning, match="Q_b"):
        res = cal.calibrate(runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"], seeds=_seeds(configs[0]))
    d = cal.result_json(res)
    assert not d["identifiability"]["identifiable"]
    assert "Q_b" in d["identifiability"]["not_identifiable"]
    assert d["parameters"]["Q_b"]["se_gauss_newton"] > 0.25 * truth["Q_b_J_per_mol"]
    # Delta_ref at T_ref is still measured by the isothermal run (within its total standard error)
    L = d["parameters"]["log_delta_ref"]
    assert abs(L["value"] - truth["log_delta_ref"]) < 2 * L["se_total"]
    assert L["se_total"] < 0.5


def test_run_calibration_end_to_end_uses_the_shared_cache(configs, truth, fitter_masters):
    """The config-driven path (what `fitting calibrate` runs) gives the same fit from the cache."""
    cfg = copy.deepcopy(configs[0])
    cfg["initial"] = dict(delta_ref_m6_per_J_s=truth["delta_ref_m6_per_J_s"] / 10.0,
                          Q_b_kJ_per_mol=0.8 * truth["Q_b_J_per_mol"] / 1e3)
    res = cal.run_calibration(cfg, log=None)
    assert res.timings["simulate_s"] < 5.0  # served from the disk cache filled by the fixture
    assert res.fit.values["log_delta_ref"] == pytest.approx(
        cal.calibrate(res.runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"]).fit.values["log_delta_ref"],
        abs=1e-6)
