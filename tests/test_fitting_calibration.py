"""End-to-end calibration on data_synthetic/ (slow: engine runs, cached on disk under
$JAXSINTER_FITTING_CACHE or ~/.cache/jaxsinter/fitting; the cache key contains a hash of the
engine sources, so a changed engine re-simulates).

Why two recovery checks. The measured curves are finite-N simulations (N = 300) of one packing
realisation of a broad powder; the Theta needed to reach a given density varies by ~12 % from
seed to seed at N = 300 (more at smaller N). A fit with the fitter's own, independent seeds can
therefore not recover Delta_ref to 3 % at CI sizes, however good the machinery. So:

  (a) machinery check: the fitter is given the data's OWN packing realisation (the test reads the
      seed and N from ground_truth.json; the fitter never does) and must recover Delta_ref and Q_b
      within 3 % at the data's noise sigma = 0.002, from Delta_ref/10 and 0.8 Q_b;
  (b) transfer check: the fitter's own seeds (independent of the data, smaller N in CI): the truth
      lies within 2 se_total for both parameters, with se_total including the seed spread.

The porous prediction is checked (a)-style too: with the data's own porous realisation and the
parameters of (a), RMS < 0.005 without refit and clearly worse with Delta_ref doubled. With
independent porous seeds the RMS is dominated by the realisation spread (the porous sample's
initial density alone varies by ~0.005 from seed to seed at N = 300, more at N = 80); it is
reported (``-s``/stdout) and only checked against the prediction band and a loose bound.

Measured on the data as first generated (commit 7ee2fbf; since regenerated at half the fitter's step): (a) Delta_ref/true = 1.0042 (GN SE 0.26 %),
Q_b/true = 1.0048 (SE 0.51 kJ/mol), sigma 0.0019; (b) N_FIT = 80, seeds 11-13: ln Delta_ref
+0.242 (1.28 se_total, seed spread 0.164), Q_b 106.5 kJ/mol (1.19 se_total); porous RMS with
the own realisation 0.0021 (Delta_ref x2: 0.036), with independent seeds at N = 80 0.0104
(Delta_ref x2: 0.053) - so RMS < 0.005 is not reachable with independent seeds at this N.
The end densities of the noise-free data (data_synthetic/make_data.py, GENERATION_OPTIONS: half
the fitter's step, max_delta_fraction 0.025) are reproduced at the fitter's step on the same packing
within 0.002 (asserted below).

All simulations are shared through module-scoped fixtures (one ``simulate_batch`` per sample and
seed set); the same N_FIT and seeds as notebooks/calibration.ipynb are used so that the notebook
test reuses the disk cache in the same CI job.
"""
import copy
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

N_FIT = 80  # fitter's independent seeds in CI (same as the notebook's NB_N default)
SEEDS_REGULAR = [11, 12, 13]
SEEDS_POROUS = [21, 22, 23]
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


def _settings(cfg, **kw):
    st = cal.engine_settings(cfg)
    import dataclasses

    return dataclasses.replace(st, **kw)


def _initial(truth):
    return dict(log_delta_ref=truth["log_delta_ref"] - math.log(10.0), Q_b=0.8 * truth["Q_b_J_per_mol"])


@pytest.fixture(scope="module")
def own_masters(truth, configs, samples):
    """The data's own packing realisations (regular, porous) at the data's N: the test, not the
    fitter, takes the seeds from ground_truth.json."""
    cr, cp = configs
    reg, por = samples
    n = int(truth["n_particles"])
    m_reg = mdl.simulate_master_curves(reg.meta, [truth["packing_seeds"]["regular"]],
                                       _settings(cr, n_particles=n, stop_density=0.89), log=None)
    m_por = mdl.simulate_master_curves(por.meta, [truth["packing_seeds"]["porous"]],
                                       _settings(cp, n_particles=n, stop_density=0.78), log=None)
    return m_reg, m_por


@pytest.fixture(scope="module")
def fitter_masters(configs, samples):
    """The fitter's own (independent) seeds at N_FIT, stop densities as the configs give them."""
    cr, cp = configs
    reg, por = samples
    m_reg = mdl.simulate_master_curves(reg.meta, SEEDS_REGULAR, _settings(cr, n_particles=N_FIT), log=None)
    m_por = mdl.simulate_master_curves(por.meta, SEEDS_POROUS, _settings(cp, n_particles=N_FIT), log=None)
    return m_reg, m_por


@pytest.fixture(scope="module")
def own_fit(truth, own_masters, samples):
    res = cal.calibrate(samples[0].runs, own_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"],
                        seeds=[truth["packing_seeds"]["regular"]])
    return res, cal.result_json(res)


@pytest.fixture(scope="module")
def transfer_fit(truth, fitter_masters, samples):
    res = cal.calibrate(samples[0].runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"],
                        seeds=SEEDS_REGULAR)
    return res, cal.result_json(res)


def test_own_realisation_reproduces_the_noise_free_data(truth, own_masters):
    """At the fitter's step the engine reproduces the data generator's noise-free end densities on
    the same packing (made at half that step, make_data.GENERATION_OPTIONS): the step does not
    matter at the noise level."""
    for m, sample in zip(own_masters, ("regular", "porous")):
        for run, v in truth["samples"][sample].items():
            rho = float(mdl.master_at_theta(m[0].arrays(), v["theta_end_m6_per_J"]))
            assert abs(rho - v["final_density_noise_free"]) < 0.002, (sample, run, rho, v)


def test_machinery_recovers_delta_ref_and_q_within_3_percent_with_own_realisation(own_fit, truth):
    res, d = own_fit
    p = d["parameters"]
    print(f"\n(a) own realisation: Delta_ref/true = {p['delta_ref']['value'] / truth['delta_ref_m6_per_J_s']:.4f} "
          f"(SE {p['log_delta_ref']['se_gauss_newton']:.4f}), Q_b/true = {p['Q_b']['value'] / truth['Q_b_J_per_mol']:.4f} "
          f"(SE {p['Q_b']['se_gauss_newton'] / 1e3:.2f} kJ/mol), sigma {d['sigma_estimate']:.4f}")
    assert abs(p["delta_ref"]["value"] / truth["delta_ref_m6_per_J_s"] - 1) < 0.03, p["delta_ref"]
    assert abs(p["Q_b"]["value"] / truth["Q_b_J_per_mol"] - 1) < 0.03, p["Q_b"]
    assert d["identifiability"]["identifiable"], d["identifiability"]
    assert d["convergence"]["n_reached_best"] >= 2
    # the residual is the measurement noise
    assert 0.0015 < d["sigma_estimate"] < 0.0026, d["sigma_estimate"]


def test_transfer_with_independent_seeds_truth_within_two_se_total(transfer_fit, truth):
    res, d = transfer_fit
    p = d["parameters"]
    assert d["n_simulations"] == len(d["seeds"]) == len(SEEDS_REGULAR)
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
    print("\n(b) transfer (N_FIT = %d, seeds %s):\n  " % (N_FIT, SEEDS_REGULAR) + "\n  ".join(msg))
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


def test_porous_prediction_without_refit(own_fit, transfer_fit, own_masters, fitter_masters, samples):
    """Own porous realisation + parameters of (a): RMS < 0.005, Delta_ref doubled clearly worse.
    Independent porous seeds + parameters of (b): RMS reported; checked against a loose bound."""
    _, d = own_fit
    runs = samples[1].runs
    pred = _predict(runs, own_masters[1], d)
    doubled = _predict(runs, own_masters[1], d, {"log_delta_ref": d["parameters"]["log_delta_ref"]["value"] + math.log(2)})
    _, dt = transfer_fit
    indep = _predict(runs, fitter_masters[1], dt)
    indep2 = _predict(runs, fitter_masters[1], dt, {"log_delta_ref": dt["parameters"]["log_delta_ref"]["value"] + math.log(2)})
    print(f"\nporous RMS: own realisation {pred.rms['all']:.4f} (Delta_ref x2: {doubled.rms['all']:.4f}); "
          f"independent seeds N={N_FIT} {indep.rms['all']:.4f} (Delta_ref x2: {indep2.rms['all']:.4f})")
    assert pred.rms["all"] < 0.005, pred.rms
    assert doubled.rms["all"] > 2 * pred.rms["all"] and doubled.rms["all"] > 0.005, (pred.rms, doubled.rms)
    assert indep.rms["all"] < 0.03, indep.rms
    for r, lo, hi in zip(indep.runs, indep.band_lo, indep.band_hi):
        assert np.all(hi >= lo) and np.max(hi - lo) > 0
        inside = np.mean((r.relative_density >= lo - 0.004) & (r.relative_density <= hi + 0.004))
        assert inside > 0.8, (r.name, inside)


def test_isothermal_alone_flags_q_b(truth, fitter_masters, samples):
    runs = [r for r in samples[0].runs if r.name == "iso1323"]
    with pytest.warns(UserWarning, match="Q_b"):
        res = cal.calibrate(runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"], seeds=SEEDS_REGULAR)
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
    cfg["simulation"].update(n_particles=N_FIT, seeds=SEEDS_REGULAR)
    cfg["initial"] = dict(delta_ref_m6_per_J_s=truth["delta_ref_m6_per_J_s"] / 10.0,
                          Q_b_kJ_per_mol=0.8 * truth["Q_b_J_per_mol"] / 1e3)
    res = cal.run_calibration(cfg, log=None)
    assert res.timings["simulate_s"] < 5.0  # served from the disk cache filled by the fixture
    assert res.fit.values["log_delta_ref"] == pytest.approx(
        cal.calibrate(res.runs, fitter_masters[0], NAMES, _initial(truth), {}, truth["T_ref_K"]).fit.values["log_delta_ref"],
        abs=1e-6)
