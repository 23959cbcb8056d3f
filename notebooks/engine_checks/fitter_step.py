"""The fitter's step (``[simulation] max_delta_fraction`` of data_synthetic/calibrate.toml and
predict.toml): the bundled calibration and porous prediction at several steps.

    python notebooks/engine_checks/fitter_step.py [--steps 0.05 0.1 0.2]

For each step: the calibration of `fitting demo` (regular.json) and of the two replica data sets
(replicas/), each against the truth (ground_truth.json, read here only), with the distance from the
truth in reported total standard errors; and the porous prediction's RMS. Writes fitter_step.json
next to this script. Master curves come from the fitting cache (a second call costs seconds).

Measured (fitter_step.json; 2-core x86_64, N = 400, seeds 11-13 and 21-23):

    step   Delta_ref / true (3 data sets)   Q_b / true                porous RMS   porous steps
    0.05   0.9879 1.0036 0.9681             1.0021 1.0031 1.0008      0.00335      6047 6126 5493
    0.1    0.9873 1.0030 0.9675             1.0024 1.0033 1.0011      0.00327      3049 3079 2758
    0.2    0.9847 1.0004 0.9649             1.0030 1.0040 1.0017      0.00329      1552 1539 1385

From step 0.05 to 0.2 the fitted Delta_ref moves by -0.3 % and Q_b by +0.1 %, a tenth of the
spread between data sets (3.9 % in Delta_ref) and of the fitter's seed scatter (2-3 %,
representative_volume.json); the porous RMS does not move beyond 1e-4. The step count falls 4x, the
wall time of the regular sample's three engine runs from 100 to 61 s and of the porous ones from 93
to 62 s (two at a time, sharing the 2 cores with a benchmark): packing, compilation and the CG
iterations of longer steps (more per step) do not shrink with the step. The engine's error in the
step is first order and small (tests/test_engine_packing.py::test_euler_step_error_is_first_order:
the dp3D packing's time to density 0.85 moves by 0.13 % between steps 0.2 and 0.1 and is 0.27 %
from its zero-step limit at 0.2), so 0.2 is the
fitter's step. The engine's own default (StepOptions, 0.05) is unchanged.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib

from fitting import calibrate as cal
from fitting import predict as prd

HERE = pathlib.Path(__file__).resolve().parent
DATA = HERE.parents[1] / "data_synthetic"


def one_step(step: float, truth: dict) -> dict:
    sets = [("regular", DATA / "regular.json")] + [(name, DATA / r["sample"]) for name, r in sorted(truth["replicas"].items())]
    row = dict(step=step, sets=[])
    for label, sample in sets:
        cfg = cal.load_config(DATA / "calibrate.toml")
        cfg["data"]["sample"] = str(sample)
        cfg["simulation"]["max_delta_fraction"] = step
        d = cal.result_json(cal.run_calibration(cfg, log=None))
        p = d["parameters"]
        dl = p["log_delta_ref"]["value"] - truth["log_delta_ref"]
        dq = p["Q_b"]["value"] - truth["Q_b_J_per_mol"]
        row["sets"].append(dict(data=label, delta_ref_over_true=math.exp(dl), Q_b_over_true=1 + dq / truth["Q_b_J_per_mol"],
                                delta_error_in_se=abs(dl) / p["log_delta_ref"]["se_total"],
                                Q_b_error_in_se=abs(dq) / p["Q_b"]["se_total"],
                                chi2_reduced=d["lack_of_fit"]["chi2_reduced"]))
        if label == "regular":
            pc = cal.load_config(DATA / "predict.toml")
            pc["simulation"]["max_delta_fraction"] = step
            pred = prd.run_prediction(pc, d, log=None)
            row.update(porous_rms=pred.rms["all"], porous_steps=[m.info.get("n_steps") for m in pred.masters])
    return row


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=float, nargs="+", default=[0.05, 0.1, 0.2])
    a = ap.parse_args()
    truth = json.loads((DATA / "ground_truth.json").read_text())
    rows = []
    for step in a.steps:
        rows.append(one_step(step, truth))
        print(json.dumps(rows[-1]), flush=True)
    (HERE / "fitter_step.json").write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
