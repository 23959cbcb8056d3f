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
    p = write(tmp_path, GOOD, header="time_s,temperature_C,relative_density")
    with pytest.raises(InputError, match="temperature_C"):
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
