"""Parameters reach a simulation from every source the project offers: a ``fitting calibrate``
RESULT.json, per-material Delta_ref, [[pairs]] tables, and a dp3D input's unlike-pair values.

Expected values are computed here in Python floats from the formulas of docs/physics.md §1
(Delta_b = Omega delta_b D_0b exp(-Q_b / R_g T) / (k_B T), centred form
ln Delta_b(T) = ln Delta_ref + ln(T_ref / T) - (Q_b / R_g)(1/T - 1/T_ref)), not by the code under test.
"""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

from jaxsinter.errors import InputError
from jaxsinter.io.config import parse_run_config, run_config_from_dp3d

ROOT = pathlib.Path(__file__).resolve().parents[1]
DP3D = ROOT / "data_reference" / "dp3d_cu400"
PACKING = ROOT / "tests" / "data" / "alumina_lognormal_n120.h5"
R_G, K_B = 8.314462618, 1.380649e-23


def _delta_b(T, dD0, Q, omega):
    return omega * dD0 * math.exp(-Q / (R_G * T)) / (K_B * T)


def _centred(T, log_delta_ref, Q, T_ref):
    return log_delta_ref + math.log(T_ref / T) - Q / R_G * (1.0 / T - 1.0 / T_ref)


def two_material_dp3d(folder: pathlib.Path) -> pathlib.Path:
    """The dp3D Cu example with every 4th particle made material 2 ("ni") and values for the
    pairs (2,2) and (1,2) added (the unlike pair's differ from every mean rule)."""
    coords = (DP3D / "p400p6365R6p75").read_text().splitlines()
    k = 0
    for n, line in enumerate(coords):
        if line.startswith("1  cu"):
            k += 1
            if k % 4 == 0:
                coords[n] = "2  ni" + line[5:]
    (folder / "two_materials").write_text("\n".join(coords) + "\n")
    t = (DP3D / "input_dp3D").read_text().replace("p400p6365R6p75", "two_materials", 1)
    for old, new in (("# 0 1 2 3 4 5 6 7 8 9\n1\n", "# 0 1 2 3 4 5 6 7 8 9\n1\n2\n"),
                     ("gamma_s(1,1)=0.1720E+01\n", "gamma_s(1,1)=0.1720E+01\ngamma_s(2,2)=0.2000E+01\ngamma_s(1,2)=0.1500E+01\n"),
                     ("Qb(1,1)=0.1050E+03\n", "Qb(1,1)=0.1050E+03\nDeltabD0b(2,2)=0.3500E-14\nQb(2,2)=0.1150E+03\n"
                                              "DeltabD0b(1,2)=0.1000E-13\nQb(1,2)=0.1300E+03\n"),
                     ("chi(1,1)=0.1460E+03\n", "chi(1,1)=0.1460E+03\nchi(2,2)=0.1460E+03\nchi(1,2)=0.1200E+03\n"),
                     ("omega(1)=0.1180E-28\n", "omega(1)=0.1180E-28\nomega(2)=0.1090E-28\n"),
                     ("ro(1)=0.8706E-02\n", "ro(1)=0.8706E-02\nro(2)=0.8900E-02\n")):
        assert old in t
        t = t.replace(old, new)
    (folder / "input_dp3D").write_text(t)
    return folder / "input_dp3D"


def test_dp3d_unlike_pair_values_are_kept(tmp_path):
    cfg = run_config_from_dp3d(two_material_dp3d(tmp_path), until="density>=0.7")
    p = cfg.params.pair
    T = float(cfg.params.T_ref)
    assert T == pytest.approx(1373.15) and np.bincount(cfg.packing.materials).tolist() == [300, 100]
    # the file's (1,2) values, with the geometric mean of the two atomic volumes in Delta_b
    want = math.log(_delta_b(T, 1.0e-14, 130e3, math.sqrt(1.18e-29 * 1.09e-29)))
    assert float(p.log_delta_ref[0, 1]) == pytest.approx(want, abs=1e-12)
    assert float(p.Q_b[0, 1]) == 130e3 and float(p.gamma_s[0, 1]) == 1.5
    assert float(np.rad2deg(p.psi[0, 1])) == pytest.approx(120.0, abs=1e-12)
    # like pairs from their own values; the mean rule would have given something else
    assert float(p.log_delta_ref[1, 1]) == pytest.approx(math.log(_delta_b(T, 3.5e-15, 115e3, 1.09e-29)), abs=1e-12)
    geometric_mean = 0.5 * (float(p.log_delta_ref[0, 0]) + float(p.log_delta_ref[1, 1]))
    assert abs(float(p.log_delta_ref[0, 1]) - geometric_mean) > 0.5 and float(p.Q_b[0, 1]) != 110e3


def test_pairs_table_and_per_material_delta_ref(tmp_path):
    two_material_dp3d(tmp_path)
    text = f"""
[packing]
dp3d = "two_materials"
[[materials]]
preset = "Cu"
delta_ref_m6_J_s = 3.0e-28
Q_b_kJ_mol = 100.0
[[materials]]
preset = "Ni"
[[pairs]]
materials = ["Cu", "Ni"]
delta_D0b_m3_s = 2.0e-15
Q_b_kJ_mol = 140.0
psi_deg = 130.0
[model]
T_ref_K = 1350.0
[schedule]
T_start_K = 1300.0
segments = [{{hold_s = 60.0}}]
"""
    p = parse_run_config(text, tmp_path).params.pair
    assert float(p.log_delta_ref[0, 0]) == pytest.approx(math.log(3.0e-28), abs=1e-12)
    assert float(p.Q_b[0, 0]) == 100e3
    want = math.log(_delta_b(1350.0, 2.0e-15, 140e3, math.sqrt(1.18e-29 * 1.09e-29)))
    assert float(p.log_delta_ref[0, 1]) == pytest.approx(want, abs=1e-12) and float(p.Q_b[1, 0]) == 140e3
    assert float(np.rad2deg(p.psi[0, 1])) == pytest.approx(130.0) and float(p.gamma_s[0, 1]) == pytest.approx(1.86)
    with pytest.raises(InputError, match="pairs\\[0\\].materials"):
        parse_run_config(text.replace('materials = ["Cu", "Ni"]', 'materials = ["Cu", "Fe"]'), tmp_path)
    with pytest.raises(InputError, match="not both"):
        parse_run_config(text.replace("delta_D0b_m3_s = 2.0e-15", "delta_D0b_m3_s = 2.0e-15\ndelta_ref_m6_J_s = 1e-28"),
                         tmp_path)
    with pytest.raises(InputError, match="materials\\[0\\]"):
        parse_run_config(text.replace("delta_ref_m6_J_s = 3.0e-28\n", "delta_ref_m6_J_s = 3.0e-28\ndelta_D0b_m3_s = 1e-15\n"),
                         tmp_path)


@pytest.fixture(scope="module")
def calibration_result(tmp_path_factory):
    """RESULT.json of a real calibration (fitting.calibrate) of noise-free curves made from an
    analytic master curve with known (Delta_ref, Q_b) at T_ref = 1300 K."""
    from fitting import calibrate as cal
    from fitting import model as mdl
    from fitting.measured import MeasuredRun

    lt = np.linspace(math.log(1e-22), math.log(1e-16), 200)
    rho = 0.90 - 0.30 * np.exp(-np.sqrt(np.exp(lt) / 1e-19))
    master = mdl.MasterCurve(lt, rho, np.zeros_like(lt), np.zeros_like(lt), 0.60, {"source": "analytic"})
    truth = dict(log_delta_ref=math.log(2.0e-27), Q_b=1.2e5)
    runs = []
    for rate in (5.0, 20.0):
        t = np.linspace(0.0, 3 * 3600.0, 60)
        T = np.minimum(900.0 + rate / 60.0 * t, 1400.0)
        o = mdl.observe(master.arrays(), t, T, truth, 1300.0)
        runs.append(MeasuredRun(f"r{rate:g}", t, T, np.asarray(o["relative_density"]), density_uncertainty=1e-3))
    res = cal.calibrate(runs, [master], ("log_delta_ref", "Q_b"), dict(log_delta_ref=math.log(1e-27), Q_b=1.0e5),
                        {}, 1300.0)
    path = tmp_path_factory.mktemp("calibration") / "RESULT.json"
    path.write_text(json.dumps(cal.result_json(res), default=float))
    return path, truth


def test_calibration_result_reruns_in_jaxsinter_simulate(calibration_result, tmp_path):
    """`jaxsinter simulate` of a TOML whose material takes `calibration = RESULT.json`: the run's
    reduced time advances at the calibrated Delta_b of the run temperature (isothermal, so
    Theta = Delta_b(T) t exactly), at a T_ref_K other than the calibration's."""
    from jaxsinter.cli.main import main
    from jaxsinter.io.hdf5 import read_run

    result, truth = calibration_result
    fitted = json.loads(result.read_text())["parameters"]
    log_delta, Q_b = fitted["log_delta_ref"]["value"], fitted["Q_b"]["value"]
    assert log_delta == pytest.approx(truth["log_delta_ref"], abs=1e-4) and Q_b == pytest.approx(truth["Q_b"], rel=1e-4)
    cfg = tmp_path / "run.toml"
    cfg.write_text(f"""
[packing]
file = "{PACKING}"
[[materials]]
preset = "Al2O3"
calibration = "{result}"
[model]
T_ref_K = 1350.0
[schedule]
T_start_K = 1250.0
segments = [{{hold_s = 1.0e6}}]
[stop]
max_steps = 4
[numerics]
chunk_steps = 4
""")
    out = tmp_path / "run.h5"
    assert main(["simulate", str(cfg), "--out", str(out), "--quiet"]) == 0
    run = read_run(out)
    assert float(run.params.pair.log_delta_ref[0, 0]) == pytest.approx(_centred(1350.0, log_delta, Q_b, 1300.0), abs=1e-12)
    assert float(run.params.pair.Q_b[0, 0]) == pytest.approx(Q_b, rel=1e-14)
    o = run.observables
    assert o["time_s"][-1] > 0
    rate = o["theta"][-1] / o["time_s"][-1]  # m^6/J per s at 1250 K
    assert rate == pytest.approx(math.exp(_centred(1250.0, log_delta, Q_b, 1300.0)), rel=1e-9)
    assert rate == pytest.approx(math.exp(_centred(1250.0, truth["log_delta_ref"], truth["Q_b"], 1300.0)), rel=1e-3)


def test_a_file_that_is_not_a_calibration_result_is_an_input_error(tmp_path):
    (tmp_path / "other.json").write_text(json.dumps({"parameters": {}}))
    text = f"""
[packing]
file = "{PACKING}"
[[materials]]
preset = "Al2O3"
calibration = "other.json"
[schedule]
T_start_K = 1250.0
segments = [{{hold_s = 60.0}}]
"""
    with pytest.raises(InputError, match="materials\\[0\\].calibration"):
        parse_run_config(text, tmp_path)
    with pytest.raises(InputError, match="file not found"):
        parse_run_config(text.replace("other.json", "absent.json"), tmp_path)
