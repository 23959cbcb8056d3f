"""The MLCC film model: parameters, BT shrinkage law, film geometry, and free vs constrained films."""
import dataclasses

import numpy as np
import pytest

from helpers import ENGINE_STEP_RULE
from jaxsinter.mlcc import model as mlcc
from jaxsinter.errors import InputError
from jaxsinter.core.params import NICKEL, R_GAS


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





def _effective_diffusivity_with_a_disc(n: int, f: float) -> tuple[float, float]:
    """Finite-volume solve of div(D grad c) = 0 on a periodic n x n unit cell holding one
    non-diffusing disc of area fraction ~f (D = 1 outside, 1e-9 inside; harmonic face means),
    with a unit mean gradient in x. Returns (D_eff, the disc's pixel area fraction)."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as spl

    h = 1.0 / n
    xc = (np.arange(n) + 0.5) * h - 0.5
    X, Y = np.meshgrid(xc, xc, indexing="ij")
    disc = X**2 + Y**2 < f / np.pi
    D = np.where(disc, 1e-9, 1.0)
    idx = np.arange(n * n).reshape(n, n)
    # face conductances to the +x and +y neighbours (periodic)
    kx = 2 * D * np.roll(D, -1, 0) / (D + np.roll(D, -1, 0))
    ky = 2 * D * np.roll(D, -1, 1) / (D + np.roll(D, -1, 1))
    # c = -x + u with u periodic: the jump of -x across the +x face of the last column is +1
    rows, cols, vals = [], [], []
    b = np.zeros((n, n))
    for k, nb in ((kx, np.roll(idx, -1, 0)), (ky, np.roll(idx, -1, 1))):
        rows += [idx.ravel(), idx.ravel(), nb.ravel(), nb.ravel()]
        cols += [idx.ravel(), nb.ravel(), nb.ravel(), idx.ravel()]
        vals += [k.ravel(), -k.ravel(), k.ravel(), -k.ravel()]
    A = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n * n, n * n))
    # flux of the imposed field -x through the x faces: k * h (per unit gradient), into b
    b -= kx * h
    b += np.roll(kx, 1, 0) * h
    A = A + sp.identity(n * n) * 1e-12  # fixes the additive constant
    u = spl.spsolve(A.tocsc(), b.ravel()).reshape(n, n)
    c = u - X
    # mean flux in x through the faces between columns, per unit mean gradient (1 / length)
    dc = np.roll(c, -1, 0) - c
    dc[-1, :] -= 1.0  # periodic jump of -x across the wrap face
    flux = -(kx * dc / h).mean()
    return float(flux), float(disc.mean())


def test_neck_additive_factor_is_the_diffusivity_of_a_plane_with_non_diffusing_discs():
    """(1 - f)/(1 + f) against a finite-volume solve of grain-boundary diffusion around a disc
    (square array; Rayleigh's correction to Maxwell-Garnett is O(f^4), 3e-5 at f = 0.1).
    The staircased disc costs < 1 % at 160 cells (measured 0.40 % and 0.54 %, halving with the
    cell size: 0.71, 0.40, 0.19 % at f = 0.1 on 80, 160, 320 cells); tolerance 2 %, against the
    10 % gap to the blocked-area-only estimate 1 - f."""
    for f in (0.1, 0.2):
        d_eff, f_pix = _effective_diffusivity_with_a_disc(160, f)
        assert d_eff == pytest.approx(mlcc.neck_additive_factor(f_pix), rel=2e-2)
        assert d_eff < 1.0 - f_pix  # more than the blocked area alone: the flux goes around
    assert mlcc.neck_additive_factor(0.0) == 1.0
    for bad in (-0.1, 0.5, 10.0, float("nan")):
        with pytest.raises(InputError, match="neck_additive_volume_fraction"):
            mlcc.neck_additive_factor(bad)
    with pytest.raises(InputError, match="neck_additive_volume_fraction"):
        mlcc.mlcc_params(neck_additive_volume_fraction=10.0)  # percent given for a fraction


def test_neck_additive_scales_the_ni_ni_law_only():
    base, add = mlcc.MLCCModel().params(), mlcc.MLCCModel(neck_additive_volume_fraction=0.1).params()
    L0, L1 = np.asarray(base.pair.log_delta_ref), np.asarray(add.pair.log_delta_ref)
    assert np.exp(L1[0, 0] - L0[0, 0]) == pytest.approx(0.9 / 1.1, rel=1e-12)
    assert np.array_equal(L1[0, 1], L0[0, 1]) and np.array_equal(L1[1, 1], L0[1, 1])
    for a, b in zip(base.pair[:1] + base.pair[2:], add.pair[:1] + add.pair[2:]):
        assert np.array_equal(np.asarray(a), np.asarray(b))  # gamma_s, Q_b, psi, eta unchanged


def test_neck_additive_on_a_ramp_is_the_bare_film_heated_1_22_times_faster():
    """The equivalence the study states, exactly: every viscous term of the contact law is
    proportional to 1/Delta_b and the sintering force does not depend on it, so under the BaTiO3
    constraint on a ramp the film with the sub-grid additive (factor k) heated at r K/min is the
    bare film heated at r / k (1.22 r at f = 0.1) whose in-plane strain follows the same BT strain
    as a function of temperature, at times k t (a hold in a free cell is the special case). Only
    the BT law's own clock differs in a real 1.22x faster ramp (docs/physics.md §6.2), so the
    additive does nothing that the factor does not."""
    import jax
    import jax.numpy as jnp

    from jaxsinter.core.engine import StepOptions
    from jaxsinter.run.control import CellControl, StopCondition
    from jaxsinter.run.simulate import simulate_batch

    jax.config.update("jax_enable_x64", True)
    pk = mlcc.make_film(seed=1, lateral_size_um=3.5)
    f, rate = 0.1, 50.0
    k = mlcc.neck_additive_factor(f)
    assert 1.0 / k == pytest.approx(1.2222, abs=1e-4)
    opts = StepOptions(max_delta_fraction=0.1, chunk_steps=15, cg_tol=1e-12, neck_bending=True)
    m_add = mlcc.MLCCModel(neck_additive_volume_fraction=f)
    s_add = mlcc.mlcc_schedule(rate, T_start_C=1100.0)
    c_add = mlcc.film_cell("bt", s_add, m_add)
    s_bare = mlcc.mlcc_schedule(rate / k, T_start_C=1100.0)
    assert np.allclose(s_bare.times_s, k * s_add.times_s, rtol=1e-12)
    t_h, r_h = c_add.history()
    c_bare = CellControl(c_add.stress_controlled, c_add.stress_Pa, c_add.strain_rate_per_s,
                         tuple((k * t_h).tolist()), tuple(map(tuple, (r_h / k).tolist())))
    a, b = (simulate_batch([pk], [m.params()], [s], [c], StopCondition(max_steps=30), opts, dtype=jnp.float64)[0]
            for m, s, c in ((m_add, s_add, c_add), (mlcc.MLCCModel(), s_bare, c_bare)))
    assert a.n_steps == b.n_steps == 30
    move = np.abs(b.final_packing.positions_m - pk.positions_m).max()
    assert move > 1e-3 * pk.radii_m.min()
    assert a.observables["strain_xx"][-1] < -1e-7, a.observables["strain_xx"][-1]  # BT has shrunk (measured -5.0e-7)
    np.testing.assert_allclose(b.observables["time_s"], k * a.observables["time_s"], rtol=1e-9, atol=0)
    np.testing.assert_allclose(b.observables["temperature_K"], a.observables["temperature_K"], rtol=1e-12)
    np.testing.assert_allclose(b.observables["strain_xx"], a.observables["strain_xx"], rtol=1e-9, atol=1e-15)
    # the bare film's strain-rate history is the additive one's scaled by 1/k in floating point:
    # the cells differ by round-off, which moves every particle by ~1e-17 m (measured 1.0e-17 m,
    # 1.1e-9 of the largest motion, about the same offset for all particles)
    assert np.abs(a.final_packing.positions_m - b.final_packing.positions_m).max() < 1e-6 * move
    np.testing.assert_allclose(a.final_packing.cell_m, b.final_packing.cell_m, rtol=1e-10, atol=1e-25)
    # the real 1.22x faster ramp differs only by the BT law's own clock: it has shrunk less
    e_add = mlcc.BTShrinkage().strain(s_add, [s_add.duration_s])[0]
    e_fast = mlcc.BTShrinkage().strain(s_bare, [s_bare.duration_s])[0]
    assert e_add < e_fast < 0


@pytest.mark.slow
def test_coarse_correction_cuts_cg_on_the_20_um_film_on_the_same_path():
    """The 20 um x 20 um study film (seed 7, 3 Ni diameters, constrained "bt" cell, neck moments,
    50 K/min), 6 steps with block-Jacobi alone and with the boxes of film_coarse_bins: at the default
    cg_tol the coarse correction takes under 0.7 of the CG iterations (measured: seed 0 over 20-30
    steps 545 -> 247 and 555 -> 255; seed 7 over its first 4 steps, where the warm starts are
    poorer, 607 -> 353), and both runs take the same steps to the solver's accuracy (step times to
    10 cg_tol = 1e-5 relative, measured 7e-7; fractional positions within 1e-6 for all but 0.1 %
    of the particles, and every particle within a tenth of the largest motion). The few allowed
    apart: a gap that closes a step earlier in one run than in the other moves its particle by a
    part of a step (which one depends on the CPU's rounding: none on an AVX-512 CPU, 3e-8 at most;
    one of the 3 873 on an AVX2 CPU, 2.8e-6 against a largest motion of 9.4e-5). Run with the
    engine's step rule (floor 0.01 R, gaps held like indentations), on which these figures were
    measured: with the study's longer steps the iterations fall as much (716 -> 322) but one
    particle ends 5e-5 apart (most ~1e-8)."""
    from jaxsinter.run.control import StopCondition
    from jaxsinter.run.simulate import simulate_batch

    film = mlcc.make_film(seed=7, lateral_size_um=20.0)
    bins = mlcc.film_coarse_bins(film)
    assert bins == (12, 12, 1) and film.n > 3000
    model, schedule = mlcc.MLCCModel(), mlcc.mlcc_schedule(50.0)
    runs = {}
    for b in ((), bins):
        runs[b] = simulate_batch([film], [model.params()], [schedule], [mlcc.film_cell("bt", schedule, model)],
                                 StopCondition(max_steps=6),
                                 mlcc.study_step_options(chunk_steps=6, coarse_bins=b, **ENGINE_STEP_RULE),
                                 progress=False)[0]
    plain, coarse = runs[()], runs[bins]
    cg = {k: float(np.mean(r.observables["cg_iterations"])) for k, r in (("plain", plain), ("coarse", coarse))}
    print("CG per step", cg)
    assert cg["coarse"] < 0.7 * cg["plain"], cg
    np.testing.assert_allclose(coarse.observables["time_s"], plain.observables["time_s"], rtol=1e-5)
    wrapped = lambda d: np.abs(d - np.round(d))  # fractional coordinates, periodic
    s0 = np.linalg.solve(np.asarray(film.cell_m), np.asarray(film.positions_m).T).T
    apart = wrapped(np.asarray(coarse.final_state.s) - np.asarray(plain.final_state.s)).max(axis=1)
    moved = wrapped(np.asarray(plain.final_state.s) - s0).max()
    print(f"fractional positions apart: median {np.median(apart):.2e}, max {apart.max():.2e}; largest motion {moved:.2e}")
    assert np.sum(apart > 1e-6) <= max(1, film.n // 1000), np.sort(apart)[-5:]
    assert apart.max() < 0.1 * moved, (apart.max(), moved)
