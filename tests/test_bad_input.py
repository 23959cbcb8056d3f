"""Bad input gives errors that name the field and the value."""
import numpy as np
import pytest

from jaxsinter.io.config import parse_run_config
from jaxsinter.errors import InputError
from jaxsinter.core.particles import Packing
from jaxsinter.core.schedule import Schedule, from_segments

from helpers import DP3D_CU400, pair_packing


def test_negative_radius():
    pk = pair_packing(10e-6, 10e-6, 0.1)
    with pytest.raises(InputError, match=r"radii_m\[1\].*-1e-05"):
        Packing(pk.positions_m, np.array([10e-6, -10e-6]), pk.cell_m, pk.materials).validate()


def test_nan_position():
    pk = pair_packing(10e-6, 10e-6, 0.1)
    pos = pk.positions_m.copy()
    pos[0, 1] = np.nan
    with pytest.raises(InputError, match=r"positions_m\[0\].*nan"):
        Packing(pos, pk.radii_m, pk.cell_m, pk.materials).validate()


def test_overlap_beyond_tolerance():
    pk = pair_packing(10e-6, 10e-6, 0.9)  # a = 0.9 R -> delta = 0.405 R > 0.2 R
    with pytest.raises(InputError, match=r"overlap of particles \(0, 1\).*0\.40"):
        pk.validate()


def test_schedule_time_decreases():
    with pytest.raises(InputError, match=r"times_s\[2\].*50"):
        Schedule(np.array([0.0, 100.0, 50.0]), np.array([1300.0, 1300.0, 1300.0]))


def test_temperature_not_positive():
    with pytest.raises(InputError, match=r"temperatures_K\[1\].*-5"):
        Schedule(np.array([0.0, 100.0]), np.array([1300.0, -5.0]))
    with pytest.raises(InputError, match="Celsius"):
        from_segments(25.0, [{"ramp_K_per_min": 5.0, "to_K": 1050.0}])


CONFIG = f"""
[packing]
dp3d = "{DP3D_CU400 / 'p400p6365R6p75'}"
[[materials]]
preset = "Cu"
[schedule]
T_start_K = 1373.15
segments = [{{hold_s = 100.0}}]
[stop]
density = 0.9
"""


def test_config_parses():
    cfg = parse_run_config(CONFIG)
    assert cfg.packing.n == 400
    assert cfg.stop.density == 0.9


def test_unknown_config_key():
    with pytest.raises(InputError, match=r"stop\.densty.*0\.9"):
        parse_run_config(CONFIG.replace("density = 0.9", "densty = 0.9"))
    with pytest.raises(InputError, match=r"numerics\.tolerance"):
        parse_run_config(CONFIG + "[numerics]\ntolerance = 1e-3\n")


def test_neck_bending_in_a_config_needs_rotations():
    # on by default (the engine's default); asking for it explicitly without rotations is an error,
    # while the engine itself lets the default stand silently inactive when rotations are off
    assert parse_run_config(CONFIG).options.neck_bending
    assert parse_run_config(CONFIG + "[numerics]\nneck_bending = true\n").options.neck_bending
    with pytest.raises(InputError, match=r"numerics\.neck_bending.*rotations"):
        parse_run_config(CONFIG + "[numerics]\nneck_bending = true\nrotations = false\n")


def test_integrator_and_its_longest_step_in_the_run_config():
    assert parse_run_config(CONFIG).options.integrator == "euler"
    cfg = parse_run_config(CONFIG + "[numerics]\nintegrator = \"heun\"\nmax_delta_fraction = 0.8\n")
    assert (cfg.options.integrator, cfg.options.max_delta_fraction) == ("heun", 0.8)
    bad = {'integrator = "rk4"': r"numerics\.integrator.*'rk4'",
           "max_delta_fraction = 0.4": r"numerics\.max_delta_fraction.*0\.4.*0\.2.*euler",
           'integrator = "heun"\nmax_delta_fraction = 0.9': r"numerics\.max_delta_fraction.*0\.9.*0\.8.*heun"}
    for lines, message in bad.items():
        with pytest.raises(InputError, match=message):
            parse_run_config(CONFIG + f"[numerics]\n{lines}\n")


def test_grain_growth_in_the_run_config():
    cfg = parse_run_config(CONFIG + "[model]\ngrain_growth_k_ref_per_s = 4e-4\ngrain_growth_Q_g_kJ_mol = 200.0\n")
    assert float(cfg.params.grain.k_ref) == 4e-4 and float(cfg.params.grain.Q_g) == 200e3  # kJ/mol -> J/mol
    assert parse_run_config(CONFIG).params.grain is None
    with pytest.raises(InputError, match=r"model\.grain_growth_Q_g_kJ_mol.*both"):
        parse_run_config(CONFIG + "[model]\ngrain_growth_k_ref_per_s = 4e-4\n")
    with pytest.raises(InputError, match=r"model\.grain_growth_k_ref_per_s.*-0\.1"):
        parse_run_config(CONFIG + "[model]\ngrain_growth_k_ref_per_s = -0.1\ngrain_growth_Q_g_kJ_mol = 200.0\n")
    with pytest.raises(InputError, match=r"model\.grain_growth_Q_g_kJ_mol.*fast"):
        parse_run_config(CONFIG + "[model]\ngrain_growth_k_ref_per_s = 1e-4\ngrain_growth_Q_g_kJ_mol = \"fast\"\n")
