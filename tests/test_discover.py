"""Must-shows of the discrepancy workflow (fitting/discover.py) on the hidden-effect data of
data_synthetic/ (make_hidden.py: engine runs of the data's own packings, seeds 5001 and 5002,
N = 120, step 0.03, noise sigma 0.002; grain growth, alone and with the lag, from DEM runs that
carry it on every schedule; the other effects through their exact time or observation maps of the
engine master curve).

Measured (AVX2 CPU; the fitter's axial and radial master strains are the mean log strain,
fitting.model.MasterCurve.from_observables): temperature_lag tau 191 s (true 240, 0.94 se);
thermal_expansion alpha 1.43e-5 (true 1.7e-5, 0.82 se); second_mechanism ratio 0.418 (0.30 se),
Q_2 234 kJ/mol (0.32 se); grain_growth k_g_ref 4.15e-4 (0.50 se), Q_g 183 kJ/mol (0.81 se), gap
RMS 0.0060 -> 0.0022; trapped_gas (engine-carried) rho_closure 0.7607 (1.19 se), rho_inf_gap
0.0129 (true 0.0166, 1.51 se), gap 0.0123 -> 0.0021; anisotropy beta 0.1201 (0.15 se), gap
0.0061 -> 0.0021; lag + growth: both named, gap 0.0048 -> 0.0020, tau 202 s (1.38 se), k_g_ref
3.87e-4 (0.54 se), Q_g 188 kJ/mol (0.69 se); null seeds 101-105: chi2_red 1.04-1.25, best delta
BIC -17.2 to -10.4 (past the BIC margin of 10, but no candidate also passes the held-out margin);
step: unexplained (best candidate trapped_gas+thermal_expansion, gap after 0.0043).

Why six fitter seeds: the standard errors carry the spread of per-seed refits, and three seeds
estimate a spread with 2 degrees of freedom. On the AVX2 CPU seeds 11-13 happened to agree
(tau per seed 204/199/198 s, spread 3.3 s; alpha spread 8e-8) where twelve seeds (11-22) spread
59 s and 3.6e-6: se fell to 12 s and tau came out 3.5 se from the truth (the other three triples
of 14-22: spreads 45-81 s, all within 0.7 se). With six seeds the spread has 5 degrees of freedom.

The fitter uses its own packing realisations (seeds 11-16, N = 80, the engine's default step),
from the `[simulation]` table of the cases' discover.toml, through fitting.production's keyed
cache (simulated once per cache, i.e. once per CI job; every case shares them: the cache key
holds the powder, not the sample's name). The workflow never reads a truth.json: only these
tests do, to score the answers."""
import json
import math
import pathlib

import pytest

from fitting import calibrate as cal
from fitting.discover import discover
from fitting.discover_cli import fitter_masters
from fitting.measured import read_sample

DATA = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic"
pytestmark = pytest.mark.slow
INITIAL = dict(log_delta_ref=math.log(2.37e-28), Q_b=85e3)  # handbook Delta at 1323 K, a low Q guess
SIGMA = 0.002


@pytest.fixture(scope="module")
def masters():
    cfg = cal.load_config(DATA / "hidden_null_s101" / "discover.toml")
    return fitter_masters(cfg, read_sample(cfg["data"]["sample"]).meta, log=None)


def run(case, masters):
    s = read_sample(DATA / f"hidden_{case}" / "sample.json")
    rep = discover(list(s.runs), masters, 1323.0, s.meta["density_uncertainty"], INITIAL,
                   sigma_strain=s.meta.get("strain_uncertainty"), log=None)
    truth = json.loads((DATA / f"hidden_{case}" / "truth.json").read_text())  # the test scores, never the fitter
    return rep, truth


def _recovered(rep, truth):
    out = {}
    for eff in truth["effects"].values():
        for n, v in eff.items():
            p = rep["final"]["parameters"][n]
            out[n] = (p["value"], v, abs(p["value"] - v) / p["se"])
    return out


@pytest.mark.parametrize("effect", ["temperature_lag", "thermal_expansion", "second_mechanism", "grain_growth",
                                    "trapped_gas", "anisotropy"])
def test_hidden_effect_is_named_gap_closes_and_parameters_within_2_sigma(effect, masters):
    rep, truth = run(effect, masters)
    rec = _recovered(rep, truth)
    print(f"\n{effect}: {rep['verdict']} {rep['named']}; gap RMS {rep['gap_before']['rms']:.4f} -> "
          f"{rep['gap_after']['rms']:.4f}; held-out {rep['gap_before']['held_out_rms']:.4f} -> "
          f"{rep['gap_after']['held_out_rms']:.4f}; " + ", ".join(f"{n} {v:.4g} (true {t:.4g}, {z:.2f} se)"
                                                                  for n, (v, t, z) in rec.items()))
    assert rep["verdict"] == "missing effect named"
    assert rep["named"] == [effect]
    assert rep["gap_after"]["rms"] <= 1.5 * SIGMA
    for n, (v, t, z) in rec.items():
        assert z <= 2.0, (n, v, t, z)
    if effect == "anisotropy":  # seen only in the strains: that gap must close too
        assert rep["gap_before"]["rms_strain"] > 2 * rep["gap_after"]["rms_strain"]
        assert rep["gap_after"]["rms_strain"] <= 1.5 * 0.0007
    else:
        assert rep["gap_after"]["rms"] < rep["gap_before"]["rms"]
        assert rep["gap_after"]["held_out_rms"] < 0.85 * rep["gap_before"]["held_out_rms"]  # the naming margin


@pytest.mark.parametrize("seed", [101, 102, 103, 104, 105])
def test_null_data_give_no_missing_effect_on_every_noise_seed(seed, masters):
    rep, _ = run(f"null_s{seed}", masters)
    best = min(c["delta_bic"] for c in rep["candidates"] if c["name"] != "base")
    print(f"\nnull seed {seed}: {rep['verdict']}; chi2_red {rep['detection']['base']['chi2_reduced']:.2f}, "
          f"best delta BIC {best:.1f}")
    assert rep["verdict"] == "no missing effect" and rep["named"] == []
    assert rep["gap_after"]["rms"] == rep["gap_before"]["rms"]


def test_two_hidden_effects_are_both_named(masters):
    rep, truth = run("lag_and_grain_growth", masters)
    rec = _recovered(rep, truth)
    print(f"\nlag + grain growth: {rep['named']}, gap {rep['gap_before']['rms']:.4f} -> {rep['gap_after']['rms']:.4f}; "
          + ", ".join(f"{n} {v:.4g} (true {t:.4g}, {z:.2f} se)" for n, (v, t, z) in rec.items()))
    assert rep["verdict"] == "missing effect named"
    assert sorted(rep["named"]) == ["grain_growth", "temperature_lag"]
    assert rep["gap_after"]["rms"] <= 1.5 * SIGMA


def test_effect_outside_the_library_is_an_unexplained_structured_residual(masters):
    rep, _ = run("step", masters)
    print(f"\nstep: {rep['verdict']}; best candidate "
          f"{min(rep['candidates'], key=lambda c: c['delta_bic'])['name']}, gap after {rep['gap_after']['rms']:.4f}")
    assert rep["verdict"] == "unexplained structured residual"
    assert rep["named"] == []
    assert not rep["detection"]["base"]["consistent_with_noise"]
