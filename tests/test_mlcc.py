"""The MLCC film model: parameters, BT shrinkage law, film geometry, and free vs constrained films."""
import dataclasses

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


def test_film_density_of_a_film_across_the_z_boundary():
    """The slab density does not change when the film drifts across the periodic z boundary."""
    p = mlcc.make_film(seed=0)
    rho = mlcc.film_density(p)
    V = np.sum(4 / 3 * np.pi * p.radii_m**3)
    h = (p.positions_m[:, 2] + p.radii_m).max() - (p.positions_m[:, 2] - p.radii_m).min()
    assert rho == pytest.approx(V / (abs(np.linalg.det(p.cell_m[:2, :2])) * h), rel=1e-12)
    Lz = p.cell_m[2, 2]
    x = p.positions_m.copy()
    x[:, 2] = np.mod(x[:, 2] - x[:, 2].mean() + 0.99 * Lz, Lz)  # the film now straddles z = Lz
    moved = dataclasses.replace(p, positions_m=x)
    assert np.ptp(moved.positions_m[:, 2]) > 0.5 * Lz
    assert mlcc.film_density(moved) == pytest.approx(rho, rel=1e-12)


def test_theta_scales_inversely_with_heating_rate():
    th5 = mlcc.theta_ni_at_end(mlcc.mlcc_schedule(5.0))
    th50 = mlcc.theta_ni_at_end(mlcc.mlcc_schedule(50.0))
    assert th5 / th50 == pytest.approx(10.0, rel=1e-3)





@pytest.mark.slow
def test_constrained_film_opens_discontinuities_free_film_closes_them(tmp_path):
    """Seed's MLCC result at 50 K/min (700 -> 1150 degC), one batch of two variants: the film
    whose in-plane strain follows BaTiO3 opens holes (> 2 %), the stress-free film closes them
    (< 1 %). Measured (seed 0, max_delta_fraction 0.05): green 1.03 %, constrained 2.63 %."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from jaxsinter.discontinuity import DiscontinuityTracker, discontinuity
    from jaxsinter.engine import StepOptions
    from jaxsinter.io_packing import load_packing, save_packing
    from jaxsinter.simulate import StopCondition, simulate_batch

    p = mlcc.make_film(seed=0)
    m = mlcc.MLCCModel()
    s = mlcc.mlcc_schedule(50.0)
    cells = [mlcc.film_cell("bt", s, m), mlcc.film_cell("free")]
    pix = 0.125 * float(p.radii_m.min())
    green = discontinuity(p, "Ni", pixel_size_m=pix).discontinuity
    tr = DiscontinuityTracker([p, p], pixel_size_m=pix)
    res = simulate_batch([p, p], [m.params()] * 2, [s, s], cells, StopCondition(),
                         StepOptions(max_delta_fraction=0.1, chunk_steps=500, neck_bending=True), on_chunk=tr)
    bt, free = res
    d_bt = discontinuity(bt.final_packing, "Ni", pixel_size_m=pix)
    d_free = discontinuity(free.final_packing, "Ni", pixel_size_m=pix)
    assert d_bt.discontinuity > 0.02 and d_bt.discontinuity > green + 0.01, (green, d_bt.discontinuity)
    assert d_free.discontinuity < 0.01 and d_free.discontinuity < green, (green, d_free.discontinuity)
    assert d_bt.n_holes >= 1 and d_bt.hole_areas_m2.sum() == pytest.approx(
        d_bt.discontinuity * abs(np.linalg.det(bt.final_packing.cell_m[:2, :2])), rel=1e-9)
    # the in-plane strain is the prescribed BT shrinkage; the free film shrinks far more
    e_bt = mlcc.BTShrinkage().strain(s, [s.duration_s])[0]
    assert bt.observables["strain_xx"][-1] == pytest.approx(e_bt, abs=2e-4)
    assert free.observables["strain_xx"][-1] < 10 * e_bt
    # tracked during the run == computed from the final state == from a saved and re-read state
    assert tr.arrays(0)["discontinuity"][-1] == pytest.approx(d_bt.discontinuity, abs=1e-12)
    save_packing(tmp_path / "film.h5", bt.final_packing)
    d_saved = discontinuity(load_packing(tmp_path / "film.h5"), "Ni", pixel_size_m=pix)
    assert d_saved.discontinuity == d_bt.discontinuity
