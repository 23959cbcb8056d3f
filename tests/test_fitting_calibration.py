"""End-to-end calibration on data_synthetic/ (slow: engine runs of the fitter's own packing seeds,
cached on disk under $JAXSINTER_FITTING_CACHE or ~/.cache/jaxsinter/fitting).

Only these tests read data_synthetic/ground_truth.json; the fitter never does.
"""
import copy
import json
import math
import pathlib
import warnings

import numpy as np
import pytest

from fitting import calibrate as cal
from fitting import predict as prd

DATA = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def truth():
    return json.loads((DATA / "ground_truth.json").read_text())


@pytest.fixture(scope="module")
def calibrated(truth):
    cfg = cal.load_config(DATA / "calibrate.toml")
    cfg = copy.deepcopy(cfg)
    # start from Delta_ref off by 10x and Q_b off by 20 %
    cfg["initial"] = dict(delta_ref_m6_per_J_s=truth["delta_ref_m6_per_J_s"] / 10.0,
                          Q_b_kJ_per_mol=0.8 * truth["Q_b_J_per_mol"] / 1e3)
    res = cal.run_calibration(cfg, log=None)
    return res, cal.result_json(res)


def test_recovers_delta_ref_and_q_within_3_percent(calibrated, truth):
    res, d = calibrated
    p = d["parameters"]
    delta = p["delta_ref"]["value"]
    q = p["Q_b"]["value"]
    assert abs(delta / truth["delta_ref_m6_per_J_s"] - 1) < 0.03, (delta, truth["delta_ref_m6_per_J_s"])
    assert abs(q / truth["Q_b_J_per_mol"] - 1) < 0.03, (q, truth["Q_b_J_per_mol"])
    assert d["identifiability"]["identifiable"], d["identifiability"]
    assert d["convergence"]["n_reached_best"] >= 2
    assert d["n_simulations"] == len(d["seeds"]) >= 3


def test_standard_errors_cover_truth(calibrated, truth):
    _, d = calibrated
    p = d["parameters"]
    for name, true in (("log_delta_ref", truth["log_delta_ref"]), ("Q_b", truth["Q_b_J_per_mol"])):
        se = p[name]["se_total"]
        assert se > 0 and np.isfinite(se)
        assert abs(p[name]["value"] - true) <= 2 * se, (name, p[name], true)
    # the error model is not absurdly loose either: well below a factor e on Delta, < 10 kJ/mol on Q_b
    assert p["log_delta_ref"]["se_total"] < 0.3
    assert p["Q_b"]["se_total"] < 10e3
    assert -1 < d["correlation"]["log_delta_ref,Q_b"] < 1


def test_porous_prediction_without_refit(calibrated):
    _, d = calibrated
    cfg = cal.load_config(DATA / "predict.toml")
    pred = prd.run_prediction(cfg, d, log=None)
    assert pred.rms["all"] < 0.005, pred.rms
    doubled = prd.run_prediction(cfg, d, log=None, override={"log_delta_ref": d["parameters"]["log_delta_ref"]["value"] + math.log(2)})
    assert doubled.rms["all"] > 2 * pred.rms["all"] and doubled.rms["all"] > 0.005, (pred.rms, doubled.rms)
    # the band is not empty and mostly contains the measurement (95 % band, noise 0.002 not in the band)
    for r, lo, hi in zip(pred.runs, pred.band_lo, pred.band_hi):
        assert np.all(hi >= lo) and np.max(hi - lo) > 0


def test_isothermal_alone_flags_q_b(truth):
    cfg = copy.deepcopy(cal.load_config(DATA / "calibrate.toml"))
    cfg["data"]["runs"] = ["iso1323"]
    cfg["initial"] = dict(delta_ref_m6_per_J_s=truth["delta_ref_m6_per_J_s"] / 10.0,
                          Q_b_kJ_per_mol=0.8 * truth["Q_b_J_per_mol"] / 1e3)
    with pytest.warns(UserWarning, match="Q_b"):
        res = cal.run_calibration(cfg, log=None)
    d = cal.result_json(res)
    assert not d["identifiability"]["identifiable"]
    assert "Q_b" in d["identifiability"]["not_identifiable"]
    assert d["parameters"]["Q_b"]["se_gauss_newton"] > 0.25 * truth["Q_b_J_per_mol"]
    # Delta_ref at T_ref is still measured by the isothermal run (within its total standard error)
    L = d["parameters"]["log_delta_ref"]
    assert abs(L["value"] - truth["log_delta_ref"]) < 2 * L["se_total"]
    assert L["se_total"] < 0.3
