"""How much of the bundled porous prediction's error is which porous packings the fitter draws.

    python notebooks/engine_checks/porous_realisations.py [--seeds 21 22 23 24 25 26] [--n 400]

Calibrates as `fitting demo` does (data_synthetic/calibrate.toml on regular.json), then predicts
the porous sample (predict.toml) on each of the fitter's porous seeds alone and on their mean, with
the fitted parameters and with the true ones (ground_truth.json, read here only). The RMS of one
seed alone is that realisation's error plus the data's noise (sigma 0.002 in density: an RMS of
0.002 is the floor). Writes porous_realisations.json next to this script. Master curves come from
the fitting cache, so a second call costs seconds.

Measured (porous_realisations.json; 2-core x86_64, N = 400, seeds 21-26, the fitter's step 0.2):

    seed alone, fitted parameters     0.0025 0.0073 0.0020 0.0056 0.0020 0.0030
    mean of seeds 21-23 / of 21-26    0.0033 / 0.0027  (true parameters: 0.0039 / 0.0032)

Calibration: Delta_ref -1.5 %, Q_b +0.3 % against the truth. At the fitter's former step 0.05 the
same seeds gave 0.0025 0.0073 0.0020 0.0057 0.0020 0.0029 (0.0033 / 0.0027; Delta_ref -1.2 %): the
step moves none of them by more than 1e-4. Two of six realisations (seeds 22
and 24) are off by 0.006-0.007, so the pooled RMS of the default three seeds is one draw from a
wide distribution. The bound of tests/test_fitting_representative.py (0.004) holds on these three.
The same seeds packed by a packer that differs only in the last bits of its sums (XLA's YNNPACK
fusions off) gave 0.0046, with seeds 22 and 24 again the outliers.
"""
from __future__ import annotations

import argparse
import json
import pathlib

import numpy as np

from fitting import calibrate as cal
from fitting import predict as prd

DATA = pathlib.Path(__file__).resolve().parents[2] / "data_synthetic"


def pooled_rms(pred, rows) -> float:
    """RMS over every run's points of the mean of the per-seed curves ``rows``."""
    e = [np.mean(np.asarray(ps)[rows], axis=0) - r.relative_density for ps, r in zip(pred.per_seed, pred.runs)]
    return float(np.sqrt(np.mean(np.concatenate(e) ** 2)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, nargs="+", default=[21, 22, 23, 24, 25, 26])
    ap.add_argument("--n", type=int, default=None, help="porous particles (default: predict.toml's)")
    args = ap.parse_args(argv)
    truth = json.loads((DATA / "ground_truth.json").read_text())
    cfg = cal.load_config(DATA / "calibrate.toml")
    fit = cal.result_json(cal.run_calibration(cfg, log=None))
    pc = cal.load_config(DATA / "predict.toml")
    pc["simulation"]["seeds"] = list(args.seeds)
    if args.n:
        pc["simulation"]["n_particles"] = args.n
    out = dict(seeds=list(args.seeds), n_particles=int(pc["simulation"]["n_particles"]),
               fit_log_delta_ref_error=fit["parameters"]["log_delta_ref"]["value"] - truth["log_delta_ref"],
               fit_Q_b_relative_error=fit["parameters"]["Q_b"]["value"] / truth["Q_b_J_per_mol"] - 1)
    true = {"log_delta_ref": truth["log_delta_ref"], "Q_b": truth["Q_b_J_per_mol"]}
    for label, override in (("fitted", None), ("true", true)):
        pred = prd.run_prediction(pc, fit, log=None, override=override)
        k = len(args.seeds)
        out[label] = dict(per_seed_rms=[pooled_rms(pred, [i]) for i in range(k)],
                          first_three_rms=pooled_rms(pred, list(range(min(3, k)))),
                          all_rms=pooled_rms(pred, list(range(k))))
    path = pathlib.Path(__file__).with_name("porous_realisations.json")
    path.write_text(json.dumps(out, indent=2) + "\n")
    print(json.dumps(out, indent=2))
    return out


if __name__ == "__main__":
    main()
