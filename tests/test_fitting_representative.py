"""Calibration at the fitter's defaults, with its own packing seeds, on three data sets that differ by
their packing realisation (issue: "representative volumes"), and the porous prediction from it.

The data (data_synthetic/make_data.py): the regular Cu sample at N = 1 000 on packing seeds 1001
(regular.json), 1002 and 1003 (replicas/), made at an eighth of the fitter's step; the truth is read here
from ground_truth.json, never by the fitter. The fitter runs what `fitting demo` runs
(data_synthetic/calibrate.toml and predict.toml: its own seeds 11-13 and 21-23, its own N and
step), so in one CI job its master curves come from the cache the demo filled.

Bounds fixed before measuring, from the issue: Delta_ref within 5 %, Q_b within 3 %, and the truth
inside two reported total standard errors (which contain the fitter's seed spread) on every data
set; the porous prediction's RMS density error <= 0.004 (twice the data's noise sigma 0.002) without
refitting.
"""
import json
import math
import pathlib

import pytest

from fitting import calibrate as cal
from fitting import predict as prd

DATA = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic"
pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def truth():
    return json.loads((DATA / "ground_truth.json").read_text())


def _data_sets(truth):
    return [("regular (seed 1001)", str(DATA / "regular.json"))] + [
        (f"{name} (seed {r['packing_seed']})", str(DATA / r["sample"])) for name, r in sorted(truth["replicas"].items())]


@pytest.fixture(scope="module")
def fits(truth):
    out = []
    for label, sample in _data_sets(truth):
        cfg = cal.load_config(DATA / "calibrate.toml")
        cfg["data"]["sample"] = sample
        res = cal.run_calibration(cfg, log=None)
        out.append((label, res, cal.result_json(res)))
    return out


def test_the_fitter_never_uses_the_datas_packings(truth):
    cfg = cal.load_config(DATA / "calibrate.toml")
    data_seeds = {truth["packing_seeds"]["regular"], truth["packing_seeds"]["porous"]} | {
        r["packing_seed"] for r in truth["replicas"].values()}
    assert len(_data_sets(truth)) >= 3
    assert not data_seeds & set(cfg["simulation"]["seeds"])
    assert cfg["simulation"]["n_particles"] != truth["n_particles"]
    assert cfg["simulation"]["max_delta_fraction"] > truth["step_options"]["max_delta_fraction"]


def test_delta_ref_within_5_percent_and_q_b_within_3_percent_on_every_data_set(fits, truth):
    rows, failed = [], []
    for label, _, d in fits:
        p = d["parameters"]
        dl = p["log_delta_ref"]["value"] - truth["log_delta_ref"]
        dq = p["Q_b"]["value"] - truth["Q_b_J_per_mol"]
        row = (f"{label}: Delta_ref/true {math.exp(dl):.4f} (|err|/se_total {abs(dl) / p['log_delta_ref']['se_total']:.2f}),"
               f" Q_b/true {1 + dq / truth['Q_b_J_per_mol']:.4f} (|err|/se_total {abs(dq) / p['Q_b']['se_total']:.2f}),"
               f" chi2_red {d['lack_of_fit']['chi2_reduced']:.2f}")
        rows.append(row)
        if not (abs(math.expm1(dl)) < 0.05 and abs(dq) < 0.03 * truth["Q_b_J_per_mol"]
                and abs(dl) <= 2 * p["log_delta_ref"]["se_total"] and abs(dq) <= 2 * p["Q_b"]["se_total"]):
            failed.append(row)
    print("\n" + "\n".join(rows))
    assert not failed, failed


def test_porous_prediction_with_the_fitters_own_seeds_within_0004(fits):
    _, _, d = fits[0]
    pred = prd.run_prediction(cal.load_config(DATA / "predict.toml"), d, log=None)
    print(f"\nporous RMS {pred.rms}")
    assert pred.rms["all"] <= 0.004, pred.rms
