"""The MLCC film model: parameters, BT shrinkage law, film geometry, and free vs constrained films."""
import numpy as np
import pytest

from jaxsinter import mlcc
from jaxsinter.errors import InputError
from jaxsinter.params import NICKEL, R_GAS


def test_pair_table_and_additive_floor():
    m = mlcc.MLCCModel()
    p = m.params()
    for leaf in p.pair:
        a = np.asarray(leaf)
        assert a.shape == (2, 2) and np.allclose(a, a.T)
    assert float(p.pair.Q_b[0, 0]) == NICKEL.Q_b
    assert float(p.pair.Q_b[1, 1]) > NICKEL.Q_b  # BT additive: higher activation energy
    L, Q, Tr = np.asarray(p.pair.log_delta_ref), np.asarray(p.pair.Q_b), float(p.T_ref)

    def ratio(T, i, j):
        return np.exp(L[i, j] - L[0, 0] - (Q[i, j] - Q[0, 0]) / R_GAS * (1 / T - 1 / Tr))

    assert ratio(973.15, 1, 1) == pytest.approx(mlcc.ADDITIVE_RATIO_FLOOR, rel=1e-9)
    assert ratio(1423.15, 1, 1) == pytest.approx(mlcc.ADDITIVE_RATIO_HOT, rel=1e-9)
    assert ratio(1000.0, 1, 1) > mlcc.ADDITIVE_RATIO_FLOOR  # floor holds over the run
    with pytest.raises(InputError):
        mlcc.mlcc_params(additive_ratio_floor=-1.0)
    with pytest.raises(InputError):
        mlcc.mlcc_schedule(0.0)


def test_bt_shrinkage_law_and_rate_history():
    law = mlcc.BTShrinkage()
    s5 = mlcc.mlcc_schedule(5.0, 1400.0, 25.0)
    t = np.linspace(0, s5.duration_s, 2001)
    e = law.strain(s5, t)
    T = np.interp(t, s5.times_s, s5.temperatures_K) - 273.15
    assert e[-1] < -0.9 * law.eps_max
    assert np.interp(law.T_half_C, T, e) == pytest.approx(-0.5 * law.eps_max, rel=1e-2)
    assert np.interp(1100.0, T, e) > -0.1 * law.eps_max  # BT shrinks mostly above ~1100 degC
    # faster heating: less BT shrinkage by 1150 degC
    e5 = law.strain(mlcc.mlcc_schedule(5.0), [mlcc.mlcc_schedule(5.0).duration_s])[0]
    e50 = law.strain(mlcc.mlcc_schedule(50.0), [mlcc.mlcc_schedule(50.0).duration_s])[0]
    assert e5 < e50 < 0
    # the piecewise-linear rate history integrates to the strain
    s = mlcc.mlcc_schedule(10.0)
    tk, r = law.rate_history(s, 60)
    assert np.trapezoid(r, tk) == pytest.approx(law.strain(s, [s.duration_s])[0], rel=2e-2)
    c = mlcc.film_cell("bt", s)
    h_t, h_r = c.history()
    assert h_r.shape == (60, 6) and np.all(h_r[:, 2:] == 0) and np.allclose(h_r[:, 0], h_r[:, 1])
    assert mlcc.film_cell("free").stress_controlled == (True, True, False, False, False, True)
    assert not any(mlcc.film_cell("rigid").stress_controlled)


def test_film_geometry_free_surfaces():
    p = mlcc.make_film(seed=0)
    assert set(np.unique(p.materials)) == {0}
    z = p.positions_m[:, 2]
    r = p.radii_m
    gap = p.cell_m[2, 2] - (z.max() - z.min())
    assert gap > 2 * 2 * r.max()  # no contact or listed pair across the z boundary
    assert 150 <= p.n <= 400
    q = mlcc.make_film(seed=0, bt_additive=0.1)
    assert (q.materials == 1).sum() > 0
    t = mlcc.make_film(seed=0, n_target=p.n - 5)
    assert t.n == p.n - 5


def test_theta_scales_inversely_with_heating_rate():
    th5 = mlcc.theta_ni_at_end(mlcc.mlcc_schedule(5.0))
    th50 = mlcc.theta_ni_at_end(mlcc.mlcc_schedule(50.0))
    assert th5 / th50 == pytest.approx(10.0, rel=1e-3)



