"""The published alumina curves (data_reference/alumina_constant_heating_rate/: 5, 10, 20 degC/min,
1000 -> 1525 degC, sub-micron powder): issue 16's calibration with each heating rate held out and
issue 13's `fitting discover`, both against the master-sintering-curve baseline (fitting/msc.py).

There is no ground truth here. The tests assert what the workflow outputs and how it compares:
that the calibration runs through the fitter's engine master curve (calibrate.toml: seed 11,
N = 100, neck moments; fitting.production's keyed cache, shared with the CLI and computed once),
that every held-out rate is predicted (finite, from the other two rates alone), the verdict is
one of the three and consistent with the report's own numbers, and the comparison with the MSC
is reported, not hoped for. The measured figures are in the closing note."""
import math
import pathlib

import numpy as np
import pytest

from fitting import calibrate as cal
from fitting import msc
from fitting.discover import VERDICTS
from fitting.discover_cli import fitter_masters, run_discover
from fitting.measured import read_sample

ALUMINA = pathlib.Path(__file__).resolve().parent.parent / "data_reference" / "alumina_constant_heating_rate"
CONFIG = ALUMINA / "calibrate.toml"
pytestmark = pytest.mark.slow
RHO0 = 0.587
SIGMA = 0.003  # the stated digitisation uncertainty


@pytest.fixture(scope="module")
def sample():
    return read_sample(ALUMINA / "alumina.json")


@pytest.fixture(scope="module")
def msc_held_out(sample):
    return msc.held_out(sample.runs, RHO0)


@pytest.fixture(scope="module")
def calibration():
    return cal.run_calibration(str(CONFIG), log=None)


def test_msc_baseline_on_alumina_matches_the_issue_figures(msc_held_out):
    """Issue 13 measured 0.0035 / 0.0057 / 0.0052 (10, 20, 5 degC/min held out) with an MSC fit:
    an independent implementation of the same method must land within the digitisation noise."""
    got = {k: v["rms"] for k, v in msc_held_out.items()}
    print("\nMSC held-out RMS:", {k: round(v, 4) for k, v in got.items()},
          "Q (kJ/mol):", {k: round(v["Q_J_per_mol"] / 1e3, 1) for k, v in msc_held_out.items()})
    for name, ref in (("10cpm", 0.0035), ("20cpm", 0.0057), ("5cpm", 0.0052)):
        assert abs(got[name] - ref) < 0.001, (name, got[name], ref)


def test_alumina_calibrated_on_its_sub_micron_powder_and_each_rate_predicted_when_held_out(
        sample, calibration, msc_held_out):
    res = calibration
    st = res.settings
    assert st.options.neck_bending and res.masters[0].info["n_particles"] == 100
    assert res.masters[0].info["seed"] == 11 and sample.meta["size_distribution"]["median_um"] == 0.3
    s = res.summary()
    q = res.fit.values["Q_b"]
    held = cal.held_out_runs(res.runs, res.masters, ("log_delta_ref", "Q_b"), res.fit.values, res.T_ref)
    print(f"\nalumina calibration: Q_b {q / 1e3:.1f} kJ/mol, chi2_red {s['lack_of_fit']['chi2_reduced']:.1f}, "
          f"T_ref {res.T_ref:g} K; held-out RMS " + ", ".join(
              f"{k} {v['rms']:.4f} (Q_b {v['values']['Q_b'] / 1e3:.0f})" for k, v in held.items())
          + "; MSC " + ", ".join(f"{k} {v['rms']:.4f}" for k, v in msc_held_out.items()))
    assert 1600.0 < res.T_ref < 1700.0  # chosen inside the densification window
    assert 100e3 < q < 1000e3 and math.isfinite(res.fit.values["log_delta_ref"])
    assert set(held) == {"5cpm", "10cpm", "20cpm"}
    for k, v in held.items():
        assert v["fitted_on"] == sorted(set(held) - {k})  # the held-out rate is not in its own fit
        assert np.isfinite(v["rms"]) and v["rms"] < 0.05, (k, v["rms"])  # a prediction, not a failure
        # the held-out error is never below what the same model reaches when it is fitted on that run
        assert v["rms"] >= 0.8 * s["rms_residual_density_per_run"][k], (k, v["rms"])
    # the base model misses these data (chi^2 against the stated 0.003 far above 1): reported and warned
    assert s["lack_of_fit"]["poor_fit"]


@pytest.fixture(scope="module")
def discovered():
    rep, runs, masters = run_discover(str(CONFIG), log=None)
    return rep


def test_discover_on_alumina_gives_a_verdict_consistent_with_its_own_numbers(discovered, msc_held_out, calibration):
    rep = discovered
    assert rep["verdict"] in VERDICTS
    assert rep["T_ref_K"] == calibration.T_ref  # the same engine master curve as the calibration
    cands = {c["name"]: c for c in rep["candidates"]}
    best = min((c for c in rep["candidates"] if c["name"] != "base"), key=lambda c: c["delta_bic"])
    print(f"\nalumina discover: {rep['verdict']} {rep['named']}; best {best['name']} dBIC {best['delta_bic']:.1f}; "
          f"gap RMS {rep['gap_before']['rms']:.4f} -> {rep['gap_after']['rms']:.4f}; held-out "
          f"{rep['gap_before']['held_out_rms_per_run']} -> {rep['gap_after']['held_out_rms_per_run']}; "
          f"chi2_red {rep['detection']['base']['chi2_reduced']:.1f} -> {rep['detection']['final']['chi2_reduced']:.1f}; "
          f"probes {rep['probes']['points_at']}; skipped {sorted(rep['skipped'])}")
    print("best single held-out RMS per rate:", {k: round(v, 4) for k, v in best["held_out_rms_per_run"].items()},
          "MSC:", {k: round(v["rms"], 4) for k, v in msc_held_out.items()}, "parameters:",
          {k: (round(v["value"], 6), round(v["se"], 6)) for k, v in best["parameters"].items()})
    assert "anisotropy" in rep["skipped"]  # no strain columns: skipped cleanly
    # with chi^2_red ~ 85 any effect that captures the structure beats the base by far (measured:
    # the best by BIC cuts the pooled held-out RMS 8x); the naming margins then decide the verdict
    assert best["beats_base"] and best["held_out_rms"] < 0.5 * rep["gap_before"]["held_out_rms"]
    # the base model does not describe the curves at the stated noise: detection must see it
    assert not rep["detection"]["base"]["consistent_with_noise"]
    if rep["verdict"] == VERDICTS[0]:
        named = "+".join(rep["named"])
        assert cands[named]["beats_base"] and rep["gap_after"]["held_out_rms"] < rep["gap_before"]["held_out_rms"]
    else:
        assert rep["named"] == [] and rep["gap_after"] == rep["gap_before"]
    for k in ("5cpm", "10cpm", "20cpm"):
        assert np.isfinite(rep["gap_after"]["held_out_rms_per_run"][k])
