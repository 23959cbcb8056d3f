"""dp3D coordinate and input files, checked against the copper example in data_reference/dp3d_cu400."""
import math
from pathlib import Path

import numpy as np
import pytest

from jaxsinter.errors import InputError
from jaxsinter.io.dp3d import (material_name_from_label, parse_coordinates, parse_input, read_coordinate_table,
                               read_coordinates, read_input, write_coordinates)
from jaxsinter.core.params import COPPER
from jaxsinter.core.particles import Packing


def reference_dir() -> Path:
    """The dp3D copper example, bundled in the repository: data_reference/dp3d_cu400."""
    folder = Path(__file__).resolve().parents[1] / "data_reference" / "dp3d_cu400"
    assert folder.is_dir(), f"reference data not found at {folder} (part of the repository)"
    return folder


@pytest.fixture(scope="module")
def ref():
    return reference_dir()


@pytest.fixture(scope="module")
def cu400(ref):
    return read_coordinate_table(ref / "p400p6365R6p75")


@pytest.fixture(scope="module")
def cu_input(ref):
    return read_input(ref / "input_dp3D")


# ------------------------------------------------------------------ coordinate files

def test_reference_packing_values(cu400):
    p = cu400.packing
    assert p.n == 400
    assert cu400.mean_radius_m == pytest.approx(6.75e-6, rel=1e-8)
    assert p.radii_m.mean() == pytest.approx(6.75e-6, rel=1e-8)
    np.testing.assert_allclose(np.diag(p.cell_m), 2 * 0.0466730686132e-3, rtol=1e-12)
    assert np.count_nonzero(p.cell_m - np.diag(np.diag(p.cell_m))) == 0
    assert p.relative_density == pytest.approx(0.6365, abs=5e-4)
    assert p.material_names == ("Cu",)
    assert (p.materials == 0).all()
    # shifted so that the box starts at the origin
    np.testing.assert_allclose(cu400.box_origin_m, -0.0466730686132e-3, rtol=1e-12)
    assert p.positions_m.min() >= 0 and (p.positions_m.max(axis=0) <= np.diag(p.cell_m)).all()
    # first particle line: 1 cu -0.305173969858E-01 -0.296932959228E-01 0.284260974232E-01 0.702641083901E-02
    np.testing.assert_allclose(p.positions_m[0], (np.array([-0.305173969858e-01, -0.296932959228e-01,
                                                            0.284260974232e-01]) + 0.0466730686132) * 1e-3,
                               rtol=1e-12)
    assert p.radii_m[0] == pytest.approx(0.702641083901e-5, rel=1e-12)
    np.testing.assert_allclose(cu400.temperatures_K, 273.15)
    np.testing.assert_array_equal(cu400.velocities_m_s, 0.0)
    assert cu400.tagged.sum() == 4 and cu400.tagged[16]  # 'cu*' labels on lines 20, 81, 203, 343


def test_read_coordinates_returns_the_packing(ref, cu400):
    p = read_coordinates(ref / "p400p6365R6p75")
    np.testing.assert_array_equal(p.positions_m, cu400.packing.positions_m)


def test_round_trip(tmp_path, cu400):
    p = cu400.packing
    path = tmp_path / "coords"
    write_coordinates(path, p, temperature_C=1100.0)
    q = read_coordinate_table(path)
    np.testing.assert_allclose(q.packing.positions_m, p.positions_m, rtol=1e-12, atol=0)
    np.testing.assert_allclose(q.packing.radii_m, p.radii_m, rtol=1e-12, atol=0)
    np.testing.assert_allclose(q.packing.cell_m, p.cell_m, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(q.packing.materials, p.materials)
    assert q.packing.material_names == p.material_names
    np.testing.assert_allclose(q.temperatures_K, 1373.15)
    # a second round trip reproduces the text exactly
    path2 = tmp_path / "coords2"
    write_coordinates(path2, q.packing, temperature_C=1100.0)
    assert path2.read_text() == path.read_text()


def test_round_trip_two_materials(tmp_path):
    p = Packing(positions_m=[[1e-6, 1e-6, 1e-6], [4e-6, 1e-6, 1e-6]], radii_m=[1e-6, 1.5e-6],
                cell_m=np.diag([1e-5, 2e-5, 3e-5]), materials=[1, 0], material_names=("Ni", "BaTiO3"))
    write_coordinates(tmp_path / "c", p)
    q = read_coordinates(tmp_path / "c")
    assert q.material_names == ("Ni", "BaTiO3")
    np.testing.assert_array_equal(q.materials, [1, 0])
    np.testing.assert_allclose(q.cell_m, p.cell_m, rtol=1e-12)


def test_material_map(ref):
    p = read_coordinates(ref / "p400p6365R6p75", material_map={1: 2})
    assert (p.materials == 2).all()
    assert p.material_names == ("dp3D_material_1", "dp3D_material_2", "Cu")


@pytest.mark.parametrize("label,name", [("cu", "Cu"), ("al2o3", "Al2O3"), ("batio3", "BaTiO3"), ("nacl", "NaCl"),
                                        ("ni", "Ni"), ("glass", "Glass"), ("ZrO2", "ZrO2")])
def test_material_names(label, name):
    assert material_name_from_label(label) == name


def _small_file(lines):
    header = ["particles: 2 objects: 0 bonded_contacts: 0 mean_radius: 0.1E-02",
              "0. 0. 0. 0.1E-01 0.1E-01 0.1E-01", "mat type x y z r T ux uy uz"]
    return "\n".join(header + lines) + "\n"


GOOD = "1 cu 0.2E-02 0.2E-02 0.2E-02 0.1E-02 0. 0. 0. 0."
GOOD2 = "1 cu 0.6E-02 0.2E-02 0.2E-02 0.1E-02 0. 0. 0. 0."


def test_small_file_parses():
    p = parse_coordinates(_small_file([GOOD, GOOD2])).packing
    np.testing.assert_allclose(p.positions_m[1], [6e-6, 2e-6, 2e-6])


def test_wrong_column_count_names_line():
    with pytest.raises(InputError, match=r"particle line 5.*expected 10 columns"):
        parse_coordinates(_small_file([GOOD, "1 cu 0.6E-02 0.2E-02 0.2E-02 0.1E-02 0. 0. 0."]))


def test_non_numeric_field_names_line_and_value():
    with pytest.raises(InputError, match=r"y \(line 4\) = 'abc'"):
        parse_coordinates(_small_file(["1 cu 0.2E-02 abc 0.2E-02 0.1E-02 0. 0. 0. 0.", GOOD2]))


def test_count_mismatch_with_header():
    with pytest.raises(InputError, match=r"particles.*= 2.*1 particle lines"):
        parse_coordinates(_small_file([GOOD]))
    with pytest.raises(InputError, match=r"particles.*= 2.*3 particle lines"):
        parse_coordinates(_small_file([GOOD, GOOD2, GOOD2]))


def test_material_zero_rejected_without_map():
    with pytest.raises(InputError, match=r"material number \(line 4\) = 0"):
        parse_coordinates(_small_file([GOOD.replace("1 cu", "0 cu", 1), GOOD2]))


def test_overlap_validated():
    with pytest.raises(InputError, match="overlap"):
        parse_coordinates(_small_file([GOOD, GOOD2.replace("0.6E-02", "0.25E-02")]))


def test_bad_header():
    text = _small_file([GOOD, GOOD2]).replace("particles:", "particle:")
    with pytest.raises(InputError, match=r"coordinate header \(line 1\)"):
        parse_coordinates(text)


def test_bad_box():
    text = _small_file([GOOD, GOOD2]).replace("0.1E-01 0.1E-01 0.1E-01", "0.1E-01 0.1E-01")
    with pytest.raises(InputError, match=r"box corners \(line 2\)"):
        parse_coordinates(text)


def test_write_rejects_sheared_cell(tmp_path):
    cell = np.diag([1e-5, 1e-5, 1e-5])
    cell[0, 1] = 1e-6
    p = Packing(positions_m=[[2e-6, 2e-6, 2e-6]], radii_m=[1e-6], cell_m=cell, materials=[0])
    with pytest.raises(InputError, match="cell_m"):
        write_coordinates(tmp_path / "x", p)


# ------------------------------------------------------------------ input files

def test_reference_input_values(ref, cu_input):
    d = cu_input
    assert d.coordinate_path == (ref / "p400p6365R6p75").resolve()
    assert d.mode == "sintering" and d.sintering_model == "Parhami_Mc_Meeking"
    assert d.rotations is False
    assert d.periodic == (True, True, True)
    assert d.stress_Pa == {"xx": 0.0, "yy": 0.0, "zz": 0.0}
    assert d.strain_rate_per_s == {}
    assert d.stages == ((1373.15, 1373.15, 0.0),)
    assert d.sintering_materials == (0,)
    assert d.gamma_s_J_m2 == {(0, 0): pytest.approx(1.72)}
    assert d.delta_D0b_m3_s == {(0, 0): pytest.approx(5.12e-15)}
    assert d.Q_b_J_mol == {(0, 0): pytest.approx(105e3)}
    assert d.psi_rad == {(0, 0): pytest.approx(math.radians(146.0))}
    assert d.omega_m3 == {0: pytest.approx(1.18e-29)}
    assert d.density_kg_m3 == {0: pytest.approx(8706.0)}
    # The termination section of the reference input lists keywords in comments only: no termination.
    # (Its README says "run until relative density 0.90"; the file itself does not say so.)
    assert d.termination == ()
    ignored = dict(d.ignored_keys)
    for key in ("E(1)", "poisson(1)", "sigy(1)", "Mstrain", "Nvisco", "frict(1,1)", "adhes(1,1)", "safe_dt",
                "upscale(1)", "damping", "friction model: Coulomb", "adhesion model: JKR",
                "affine motion conditions: 1x1y1z", "writing output files: density=0.1000E-03"):
        assert key in ignored and ignored[key]


def test_reference_materials_match_handbook(cu_input):
    (cu,) = cu_input.materials()
    assert cu.name == "Cu"
    for field in COPPER._fields[1:]:
        assert getattr(cu, field) == pytest.approx(getattr(COPPER, field), rel=1e-12), field


def test_reference_schedule(cu_input):
    s = cu_input.schedule(default_hold_s=7200.0)
    np.testing.assert_allclose(s.times_s, [0.0, 7200.0])
    np.testing.assert_allclose(s.temperatures_K, [1373.15, 1373.15])


def _edited(ref, old, new):
    text = (ref / "input_dp3D").read_text()
    assert old in text
    return text.replace(old, new, 1)


def _line_of(text, fragment):
    return next(no for no, line in enumerate(text.splitlines(), 1) if line.strip() == fragment)


@pytest.mark.parametrize("old,new,what", [
    ("\nno_rotation\n", "\ngravity\n", "gravity"),
    ("\nsintering\n", "\njamming\n", "jamming"),
    ("\nParhami_Mc_Meeking\n", "\nBouvard_Pan\n", "Bouvard_Pan"),
    ("\nsigzz=0.0\n", "\npressure=0.1E+04\n", "pressure=0.1E+04"),
    ("\nno_rotation\n", "\nPID_controller\n", "PID_controller"),
    ("\ndamping=0.0000E+00\n", "\nfoo=1.0\n", "foo=1.0"),
    ("\ndensity=0.1000E-01\n", "\nthermal\n", "thermal"),
])
def test_unsupported_key_names_key_and_line(ref, old, new, what):
    text = _edited(ref, old, new)
    line = _line_of(text, new.strip())
    with pytest.raises(InputError, match="not supported") as err:
        parse_input(text, ref)
    assert what in str(err.value) and f"line {line}" in str(err.value)


def test_termination_and_stages(ref):
    text = _edited(ref, "# sigzz= none end\n", "# sigzz= none end\ndensity>=0.90\ntime>=0.36E+04\nTemp>=1000.\n")
    text = text.replace("T_init=0.1100E+04\nT_final=0.1100E+04\ntime=0.",
                        "T_init=300.\nT_final=1100.\ntime=600.\n"
                        "____\n# temperatures (deg C) and duration (s) for stage 2:\nT_init=1100.\nT_final=1100.\ntime=0.")
    d = parse_input(text, ref)
    assert d.termination == (("density", ">=", 0.9), ("time", ">=", 3600.0), ("temperature", ">=", 1273.15))
    assert d.stages == ((573.15, 1373.15, 600.0), (1373.15, 1373.15, 0.0))
    s = d.schedule(1000.0)
    np.testing.assert_allclose(s.times_s, [0.0, 600.0, 1600.0])
    np.testing.assert_allclose(s.temperatures_K, [573.15, 1373.15, 1373.15])


def test_termination_none_and_strain_rates(ref):
    text = _edited(ref, "# sigzz= none end\n", "# sigzz= none end\nnone\n")
    text = text.replace("sigzz=0.0", "epszdot=-0.1E-03").replace("1x1y1z\n___", "1x1y0z\n___", 1)
    d = parse_input(text, ref)
    assert d.termination == ()
    assert d.stress_Pa == {"xx": 0.0, "yy": 0.0} and d.strain_rate_per_s == {"zz": -1e-4}
    assert d.periodic == (True, True, False)


def test_conflicting_load_component(ref):
    text = _edited(ref, "sigzz=0.0\n", "sigzz=0.0\nepszdot=0.0\n")
    with pytest.raises(InputError, match=r"epszdot.*component zz"):
        parse_input(text, ref)


def test_non_numeric_value_names_line(ref):
    text = _edited(ref, "gamma_s(1,1)=0.1720E+01", "gamma_s(1,1)=one")
    line = _line_of(text, "gamma_s(1,1)=one")
    with pytest.raises(InputError, match=rf"gamma_s\(1,1\) \(line {line}\) = 'one'"):
        parse_input(text, ref)


def test_non_isothermal_stage_needs_time(ref):
    text = _edited(ref, "T_final=0.1100E+04", "T_final=0.1200E+04")
    with pytest.raises(InputError, match="time"):
        parse_input(text, ref)


def test_missing_input_file(tmp_path):
    with pytest.raises(InputError, match="input file"):
        read_input(tmp_path / "nope")
