"""The two-material MLCC parameter set (values documented in jaxsinter/mlcc.py)."""
import numpy as np
import pytest

from jaxsinter import mlcc
from jaxsinter.errors import InputError
from jaxsinter.params import NICKEL, delta_b


def test_pair_table_symmetric_and_documented_values():
    p = mlcc.mlcc_params()
    for leaf in p.pair:
        a = np.asarray(leaf)
        assert a.shape == (2, 2) and np.allclose(a, a.T)
    assert float(p.pair.Q_b[0, 0]) == NICKEL.Q_b == 115e3
    assert float(p.pair.Q_b[1, 1]) == mlcc.BT_Q_B
    assert float(p.pair.gamma_s[0, 0]) == 2.0
    assert float(p.pair.gamma_s[0, 1]) == mlcc.NI_BT_GAMMA_S
    # hetero-contact: geometric mean of Delta_ref, mean Q
    L = np.asarray(p.pair.log_delta_ref)
    assert L[0, 1] == pytest.approx(0.5 * (L[0, 0] + L[1, 1]))


def test_bt_sinters_only_at_high_temperature():
    m = mlcc.MLCCModel()
    tab = mlcc.bt_onset_table(m)
    ratios = [tab[T]["bt_over_ni"] for T in sorted(tab)]
    assert np.all(np.diff(ratios) > 0)  # BT catches up with Ni as T rises (higher Q)
    assert tab[1150]["bt_over_ni"] == pytest.approx(mlcc.BT_RATIO_AT_1150C, rel=1e-9)
    assert tab[700]["bt_over_ni"] < 1e-3 * tab[1150]["bt_over_ni"] * 10


def test_theta_scales_inversely_with_heating_rate():
    th5 = mlcc.theta_ni_at_end(mlcc.mlcc_schedule(5.0))
    th50 = mlcc.theta_ni_at_end(mlcc.mlcc_schedule(50.0))
    assert th5 / th50 == pytest.approx(10.0, rel=1e-3)


def test_effective_ni_prefactor_and_errors():
    ni = mlcc.nickel()
    assert ni.delta_D0b == mlcc.NI_DELTA_D0B_EFFECTIVE < mlcc.NI_DELTA_D0B_HANDBOOK
    assert float(delta_b(1273.15, ni.delta_D0b, ni.Q_b, ni.omega)) > 0
    with pytest.raises(InputError):
        mlcc.mlcc_params(bt_Q_b=-1.0)
    with pytest.raises(InputError):
        mlcc.mlcc_schedule(0.0)
    assert mlcc.mlcc_cell(True).stress_controlled == (False, False, True, True, True, False)
