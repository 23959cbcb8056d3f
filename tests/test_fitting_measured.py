"""Bad-input errors of the measured-data readers and configs (fast)."""
import json

import numpy as np
import pytest

from fitting.calibrate import load_config
from fitting.measured import read_run_csv, read_sample
from jaxsinter.errors import InputError

GOOD = [(0.0, 773.0, 0.64), (600.0, 873.0, 0.641), (1200.0, 1000.0, 0.65), (1800.0, 1323.0, 0.70)]


def write(tmp_path, rows, header="time_s,temperature_K,relative_density", name="run.csv"):
    p = tmp_path / name
    p.write_text(header + "\n" + "\n".join(",".join(str(v) for v in r) for r in rows) + "\n")
    return p


def test_good_file_reads(tmp_path):
    r = read_run_csv(write(tmp_path, GOOD))
    assert r.n == 4 and r.temperature_K[-1] == 1323.0 and r.strain_axial is None


def test_missing_column(tmp_path):
    p = write(tmp_path, [(a, c) for a, _, c in GOOD], header="time_s,relative_density")
    with pytest.raises(InputError, match="missing column 'temperature_K'") as e:
        read_run_csv(p)
    assert "header" in e.value.field


def test_missing_column_with_wrong_unit_name_gives_hint(tmp_path):
    p = write(tmp_path, GOOD, header="time_s,temperature_F,relative_density")
    with pytest.raises(InputError, match="temperature_F"):
        read_run_csv(p)


def test_non_monotonic_time(tmp_path):
    rows = list(GOOD)
    rows[2] = (500.0, 1000.0, 0.65)
    with pytest.raises(InputError, match="non-monotonic") as e:
        read_run_csv(write(tmp_path, rows))
    assert e.value.value == 500.0 and "row 3" in e.value.field


def test_celsius_first_value(tmp_path):
    # a dilatometer run logged in Celsius from room temperature
    rows = [(0.0, 25.0, 0.64)] + [(t + 60.0, T - 273.15, r) for t, T, r in GOOD]
    with pytest.raises(InputError, match="Celsius") as e:
        read_run_csv(write(tmp_path, rows))
    assert e.value.value == 25.0 and "row 1" in e.value.field


def test_celsius_low_maximum(tmp_path):
    # a run that starts warm in Celsius (300 "K") and peaks at 380: no sintering temperature
    rows = [(0.0, 300.0, 0.64), (600.0, 350.0, 0.641), (1200.0, 380.0, 0.642)]
    with pytest.raises(InputError, match="maximum .* Celsius"):
        read_run_csv(write(tmp_path, rows))


def test_nan_value(tmp_path):
    rows = list(GOOD)
    rows[1] = (600.0, 873.0, float("nan"))
    with pytest.raises(InputError, match="NaN") as e:
        read_run_csv(write(tmp_path, rows))
    assert "relative_density" in e.value.field and np.isnan(e.value.value)


def test_empty_cell_is_nan(tmp_path):
    p = tmp_path / "r.csv"
    p.write_text("time_s,temperature_K,relative_density\n0,773,0.64\n60,,0.641\n")
    with pytest.raises(InputError, match="temperature_K.*row 2"):
        read_run_csv(p)


def test_density_outside_unit_interval(tmp_path):
    rows = [(t, T, 100 * r) for t, T, r in GOOD]
    with pytest.raises(InputError, match="percent"):
        read_run_csv(write(tmp_path, rows))


def test_not_a_number(tmp_path):
    rows = list(GOOD)
    rows[1] = (600.0, "hot", 0.641)
    with pytest.raises(InputError, match="not a number"):
        read_run_csv(write(tmp_path, rows))


def test_sample_unknown_run_and_config_keys(tmp_path):
    write(tmp_path, GOOD)
    (tmp_path / "s.json").write_text(json.dumps(dict(size_distribution={}, initial_relative_density=0.64,
                                                    runs=[dict(name="a", csv="run.csv")])))
    assert read_sample(tmp_path / "s.json").run("a").n == 4
    with pytest.raises(InputError, match="unknown run"):
        read_sample(tmp_path / "s.json", runs=["b"])
    cfg = tmp_path / "c.toml"
    cfg.write_text('[data]\nsample = "s.json"\n[model]\nT_ref = 1323\n')
    with pytest.raises(InputError, match="unknown key") as e:
        load_config(cfg)
    assert "T_ref" in e.value.field


def test_bundled_data_reads():
    import pathlib

    d = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic"
    assert (d / "regular.json").exists(), "data_synthetic/regular.json is part of the repository"
    s = read_sample(d / "regular.json")
    assert len(s.runs) >= 3 and all(50 <= r.n <= 100 for r in s.runs)
    for r in s.runs:
        assert list(r.time_s) == sorted(r.time_s)


# --------------------------------------------------------------------------------------------
# temperature unit and declared schedule (issue 17, items 4 and 5)
# --------------------------------------------------------------------------------------------
def _ramp(T0_C=1000.0, T1_C=1500.0, rate=10.0, n=26):
    """A constant-rate ramp in Celsius: (time s, temperature degC, density)."""
    T = np.linspace(T0_C, T1_C, n)
    t = (T - T0_C) / (rate / 60.0)
    rho = 0.587 + 0.3 * (T - T0_C) / (T1_C - T0_C)
    return t, T, rho


def _sample(tmp_path, header, t, T, rho, schedule=None, **meta):
    write(tmp_path, list(zip(t, T, rho)), header=header)
    run = dict(name="a", csv="run.csv")
    if schedule is not None:
        run["schedule"] = schedule
    (tmp_path / "s.json").write_text(json.dumps(dict(size_distribution={}, initial_relative_density=0.587,
                                                    runs=[run], **meta)))
    return tmp_path / "s.json"


SCHED_K = dict(T_start_K=1273.15, segments=[dict(ramp_K_per_min=10.0, to_K=1773.15)])


def test_celsius_at_sintering_temperatures_given_as_kelvin_is_rejected_by_the_schedule(tmp_path):
    """1000-1500 degC written into temperature_K with a schedule declared in kelvin."""
    t, T, rho = _ramp()
    p = _sample(tmp_path, "time_s,temperature_K,relative_density", t, T, rho, SCHED_K)
    with pytest.raises(InputError, match="Celsius given as kelvin") as e:
        read_sample(p)
    assert "temperature_K" in e.value.field


def test_celsius_column_and_declared_unit_read_and_agree_with_the_schedule(tmp_path):
    t, T, rho = _ramp()
    p = _sample(tmp_path, "time_s,temperature_C,relative_density", t, T, rho, SCHED_K, temperature_unit="C")
    r = read_sample(p).run("a")
    np.testing.assert_allclose(r.temperature_K, T + 273.15)
    assert r.schedule_check["max_abs_K"] < 1e-6


def test_declared_unit_must_match_the_column(tmp_path):
    t, T, rho = _ramp()
    p = _sample(tmp_path, "time_s,temperature_K,relative_density", t, T + 273.15, rho, temperature_unit="C")
    with pytest.raises(InputError, match="declares 'C' but the CSV column is 'temperature_K'"):
        read_sample(p)


def test_schedule_difference_is_reported_and_a_large_one_rejected(tmp_path):
    t, T, rho = _ramp()
    # thermocouple 8 K below the programme: read, and the difference reported
    r = read_sample(_sample(tmp_path, "time_s,temperature_K,relative_density", t, T + 273.15 - 8.0, rho,
                            SCHED_K)).run("a")
    assert r.schedule_check["mean_K"] == pytest.approx(-8.0, abs=1e-6)
    assert r.schedule_check["max_abs_K"] == pytest.approx(8.0, abs=1e-6)
    # a heating rate declared as 5 K/min for a 10 K/min run: rejected, naming the schedule
    slow = dict(T_start_K=1273.15, segments=[dict(ramp_K_per_min=5.0, to_K=1773.15)])
    with pytest.raises(InputError, match="differs from the declared schedule"):
        read_sample(_sample(tmp_path, "time_s,temperature_K,relative_density", t, T + 273.15, rho, slow))


def test_bundled_synthetic_runs_agree_with_their_declared_schedules():
    import pathlib

    s = read_sample(pathlib.Path(__file__).resolve().parent.parent / "data_synthetic" / "regular.json")
    for r in s.runs:
        assert r.schedule_check is not None and r.schedule_check["max_abs_K"] < 1.0, (r.name, r.schedule_check)
        assert r.density_uncertainty == 0.002


# --------------------------------------------------------------------------------------------
# fitting import (issue 17, item 8)
# --------------------------------------------------------------------------------------------
def test_import_strain_export_gives_density_time_schedule_and_a_reference_temperature(tmp_path):
    from fitting.importer import import_dilatometry

    t, T, rho = _ramp(rate=5.0)
    eps = (0.587 / rho) ** (1 / 3) - 1  # isotropic linear shrinkage of that density curve
    exp = tmp_path / "export.txt"
    exp.write_text("Temp_C;dL/L0\n" + "\n".join(f"{a};{b}" for a, b in zip(T, eps)) + "\n")
    meta = import_dilatometry([exp], [5.0], "C", tmp_path / "out", "x", rho0=0.587, density_uncertainty=0.003,
                              log=None)
    assert "n_particles" not in meta  # a simulation setting, not a property of the sample
    s = read_sample(tmp_path / "out" / "x.json")
    r = s.runs[0]
    np.testing.assert_allclose(r.relative_density, rho, atol=2e-6)
    np.testing.assert_allclose(r.temperature_K, T + 273.15, atol=2e-3)
    np.testing.assert_allclose(r.time_s, t, atol=2e-3)
    assert r.density_uncertainty == 0.003 and r.schedule_check["max_abs_K"] < 0.01
    # the reference temperature sits where the (linear) densification is half done: 1250 degC
    tref = meta["reference_temperature"]
    assert tref["T_ref_K"] == pytest.approx(1250.0 + 273.15, abs=5.0)
    assert tref["window_K"][0] < tref["T_ref_K"] < tref["window_K"][1] and "densification" in tref["why"]


def test_import_needs_a_stated_unit_and_rho0_for_strain(tmp_path):
    from fitting.importer import import_dilatometry

    exp = tmp_path / "e.csv"
    exp.write_text("1000, -0.0\n1100, -0.01\n")
    with pytest.raises(InputError, match="temperature_unit"):
        import_dilatometry([exp], [5.0], "F", tmp_path, "x", log=None)
    with pytest.raises(InputError, match="rho0"):
        import_dilatometry([exp], [5.0], "C", tmp_path, "x", columns="temperature,strain", log=None)


def test_import_cli_exit_status_2_on_bad_input(tmp_path, capsys):
    from fitting.cli import main

    exp = tmp_path / "e.csv"
    exp.write_text("1000, 0.587\n990, 0.59\n")  # temperature falls: no time from the heating rate
    assert main(["import", str(exp), "--heating-rate", "5", "--temperature-unit", "C", "--name", "x",
                 "--out", str(tmp_path / "o")]) == 2
    assert "increase strictly" in capsys.readouterr().err


def test_n_particles_in_the_sample_file_is_deprecated_but_read():
    from fitting.production import DEFAULT_N_PARTICLES, resolve_n_particles

    with pytest.warns(DeprecationWarning, match=r"\[simulation\].n_particles"):
        assert resolve_n_particles(None, {"n_particles": 300}) == 300
    assert resolve_n_particles(120, {"n_particles": 300}) == 120
    assert resolve_n_particles(None, {}) == DEFAULT_N_PARTICLES


def test_the_fitters_seeds_default_to_six_and_bad_ones_name_the_field():
    from fitting import calibrate as cal
    from fitting.production import DEFAULT_SEEDS

    assert cal.config_seeds({}) == list(DEFAULT_SEEDS) and len(DEFAULT_SEEDS) == 6
    assert cal.config_seeds({"simulation": {"seeds": [3, 4]}}) == [3, 4]
    for bad in ([], ["a"], 7):
        with pytest.raises(InputError, match=r"\[simulation\]\.seeds"):
            cal.config_seeds({"simulation": {"seeds": bad}})
