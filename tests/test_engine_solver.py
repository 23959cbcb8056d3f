"""The rate solve: exact elimination of the cell unknowns (stress-free at the default tolerance)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsinter.core import params as P
from jaxsinter.core import rate_problem as rp
from jaxsinter.core.engine import StepOptions
from jaxsinter.io.dp3d import read_coordinates

from helpers import DP3D_CU400


@pytest.fixture(scope="module")
def cu400():
    return read_coordinates(DP3D_CU400 / "p400p6365R6p75")


def _system(pk, free_mask, bending):
    pr = P.params_from_materials([P.COPPER], T_ref_K=1373.15, eta=0.01)
    pp = pr.pair
    s, H = jnp.asarray(pk.fractional_positions()), jnp.asarray(pk.cell_m)
    from jaxsinter.core.particles import pair_overlaps

    i, j, _ = pair_overlaps(pk.positions_m, pk.radii_m * 1.05, pk.cell_m)  # contacts and near gaps
    idx = jnp.asarray(np.stack([i, j]).astype(np.int32))
    coeff = lambda mi, mj: (pp.gamma_s[mi, mj], pp.psi[mi, mj], pp.eta[mi, mj], jnp.ones_like(pp.eta[mi, mj]))  # noqa: E731
    c = rp.build_contacts(s, H, jnp.asarray(pk.radii_m), idx, jnp.asarray(pk.materials), coeff, bending)
    N, V = pk.n, abs(float(np.linalg.det(pk.cell_m)))
    L = V ** (1 / 3)
    eps = rp.regularisation(c, N, 1e-9)
    fm = jnp.asarray(free_mask, float)
    b = rp.rhs(c, N, L, V, jnp.zeros(6), fm, True)
    return c, N, L, eps, fm, b


@pytest.mark.parametrize("free_mask,bending", [((1.0,) * 6, True), ((0, 0, 1, 1, 1, 0), False)],
                         ids=["free-moments", "constrained-layer-pm"])
def test_cell_rows_hold_to_round_off_at_the_default_tolerance(cu400, free_mask, bending):
    """At the default cg_tol the 6 cell rows of K u = b hold to round-off (zero cell stress),
    where CG on the full K leaves them far from it."""
    c, N, L, eps, fm, b = _system(cu400, free_mask, bending)
    x0 = rp.Unknowns(jnp.zeros((3, N)), jnp.zeros((3, N)), jnp.zeros(6))
    K = rp.make_matvec(c, N, L, eps, fm, True)
    M = rp.block_jacobi(c, N, L, eps, fm, True)
    tol = StepOptions().cg_tol
    scale = np.abs(np.asarray(b.e)).max()

    def cell_residual(u):
        return np.abs(np.asarray(b.e - K(u).e) * np.asarray(fm)).max() / scale

    u, info = rp.solve_rates(c, b, x0, N, L, eps, fm, True, tol, 2000)
    full, _ = rp.pcg(K, b, x0, M, tol, 2000)
    # round-off of the sums that form the rows (measured ~1e-15); full-K CG: measured 1e-3 - 1e-2
    assert cell_residual(u) < 1e-11, cell_residual(u)
    assert cell_residual(full) > 1e-5, cell_residual(full)


@pytest.mark.parametrize("free_mask,bending", [((1.0,) * 6, True), ((0, 0, 1, 1, 1, 0), False)],
                         ids=["free-moments", "constrained-layer-pm"])
def test_eliminated_operator_is_the_schur_complement_of_the_full_one(cu400, free_mask, bending):
    """The product CG runs (particles only, cell coupling applied in particle space) against the
    Schur complement built from the full operator: S X = K_pp X - K_pc E^-1 K_cp X, with K_pp X and
    K_cp X the particle and cell rows of K (X, 0) and K_pc e the particle rows of K (0, e)."""
    c, N, L, eps, fm, b = _system(cu400, free_mask, bending)
    K = rp.make_matvec(c, N, L, eps, fm, True)
    op = rp.make_particle_operator(c, N, L, eps, fm, True)
    E = rp.cell_block(c, L, eps[1], fm)
    X = jnp.asarray(np.random.default_rng(0).normal(size=(6, N)))
    zero_p, zero_e = jnp.zeros((3, N)), jnp.zeros(6)
    k = K(rp.Unknowns(X[:3], X[3:], zero_e))
    e = jnp.linalg.solve(E, k.e * fm) * fm
    back = K(rp.Unknowns(zero_p, zero_p, e))
    ref = jnp.concatenate([k.w - back.w, k.spin - back.spin])
    got = op.apply(X)
    assert float(jnp.abs(got - ref).max()) < 1e-12 * float(jnp.abs(ref).max())
    # and the cell rate recovered from X is the exact one of the cell rows: e = E^-1 (b_e - K_cp X)
    rec = op.recover(X, b)
    assert np.allclose(np.asarray(rec.e), np.asarray(jnp.linalg.solve(E, (b.e - k.e) * fm + (1 - fm) * b.e)),
                       rtol=1e-10, atol=1e-14 * float(jnp.abs(rec.e).max()))


def test_prescribed_rows_are_the_full_product_of_a_strain_rate(cu400):
    """K u for u = (0, 0, e) without the gathers equals the full product, with neck moments."""
    c, N, L, eps, fm, b = _system(cu400, (1.0,) * 6, True)
    e = jnp.asarray(np.random.default_rng(1).normal(size=6)) * 1e-3
    ref = rp.make_matvec(c, N, L, eps, fm, True)(rp.Unknowns(jnp.zeros((3, N)), jnp.zeros((3, N)), e))
    got = rp.prescribed_rows(e, c, N, L, eps[1], True)
    for a, r in zip(got, ref):
        assert float(jnp.abs(a - r).max()) <= 1e-13 * float(jnp.abs(r).max())


@pytest.mark.slow
def test_eliminated_and_full_solves_agree_when_converged(cu400):
    """An independent check of the elimination: converged, it and CG on the full K (cell
    unknowns included) give the same rates."""
    c, N, L, eps, fm, b = _system(cu400, (1.0,) * 6, True)
    x0 = rp.Unknowns(jnp.zeros((3, N)), jnp.zeros((3, N)), jnp.zeros(6))
    K = rp.make_matvec(c, N, L, eps, fm, True)
    M = rp.block_jacobi(c, N, L, eps, fm, True)
    tight, ti = rp.solve_rates(c, b, x0, N, L, eps, fm, True, 1e-12, 20000)
    ref, ri = rp.pcg(K, b, x0, M, 1e-13, 50000)
    assert float(ri.residual) < 1e-12 and int(ti.iterations) < 20000
    # compared in the energy norm of K (the dissipation of the velocity difference): CG converges
    # in it, while single velocities of loosely bonded particles (damping 17 decades below the
    # mean) and the rigid translation are resolved only by the 1e-9 regularising drag
    d = jax.tree_util.tree_map(lambda x, y: x - y, tight, ref)
    energy = lambda v: float(sum(jnp.vdot(x, y) for x, y in zip(v, K(v))))  # noqa: E731
    rel = np.sqrt(energy(d) / energy(ref))
    assert rel < 1e-5, rel  # measured 2.0e-6 (free, moments)
    assert np.abs(np.asarray(d.e)).max() < 1e-6 * np.abs(np.asarray(ref.e)).max(), np.asarray(d.e)


@pytest.mark.parametrize("bending", [True, False], ids=["moments", "pm"])
def test_block_jacobi_preconditioner_is_symmetric_positive_definite(cu400, bending):
    """CG needs an SPD preconditioner. The coupled 6x6 (w, spin) blocks of one-contact particles
    have eigenvalues ~1e15 apart; inverted without care they came out 1e-4 asymmetric and CG stalled
    (measured while building them). Here M is formed densely on the particle unknowns of the dp3D
    packing with rotations: symmetric to 1e-10 of its largest entry, every eigenvalue > 0."""
    c, N, L, eps, fm, b = _system(cu400, (1.0,) * 6, bending)
    M = rp.block_jacobi(c, N, L, eps, fm, True)
    n = 6 * N

    def apply(v):
        u = rp.Unknowns(v[:3 * N].reshape(3, N), v[3 * N:].reshape(3, N), jnp.zeros(6))
        r = M(u)
        return jnp.concatenate([r.w.ravel(), r.spin.ravel()])

    dense = np.asarray(jax.vmap(apply)(jnp.eye(n))).T
    scale = np.abs(dense).max()
    assert np.abs(dense - dense.T).max() < 1e-10 * scale
    # eigenvalues of the symmetrised matrix, relative to the largest: the lift keeps each block's
    # condition number <= ~1e7 per 3x3 part, so they stay far from round-off (0)
    w = np.linalg.eigvalsh(0.5 * (dense + dense.T))
    assert w.min() > 0, w.min() / w.max()


@pytest.mark.parametrize("bending,rotations", [(True, True), (False, True), (False, False)],
                         ids=["moments", "pm", "no-rotations"])
def test_products_through_the_ends_table_equal_the_scatter(cu400, bending, rotations):
    """The CG product that sums pair forces by the ends table (neighbour lists of the driver) is the
    one that scatter-adds them, to round-off, on a padded list (padding slots included)."""
    from jaxsinter.run.neighbours import pair_ends

    c, N, L, eps, fm, b = _system(cu400, (1.0,) * 6, bending)
    P = c.i.shape[0]
    idx = np.stack([np.asarray(c.i), np.asarray(c.j)])
    padded = np.concatenate([idx, np.full((2, P // 3), N)], axis=1)  # a third more slots, as padding
    c_pad = rp.build_contacts(*_padded_inputs(cu400, padded), bending)
    ends = jnp.asarray(pair_ends(padded[None], N)[0])
    X = jnp.asarray(np.random.default_rng(2).normal(size=(6 if rotations else 3, N)))
    ref = rp.make_particle_operator(c, N, L, eps, fm, rotations).apply(X)
    got = rp.make_particle_operator(c_pad, N, L, rp.regularisation(c_pad, N, 1e-9), fm, rotations, ends).apply(X)
    assert float(jnp.abs(got - ref).max()) < 1e-12 * float(jnp.abs(ref).max())


def _padded_inputs(pk, idx):
    pr = P.params_from_materials([P.COPPER], T_ref_K=1373.15, eta=0.01)
    pp = pr.pair
    coeff = lambda mi, mj: (pp.gamma_s[mi, mj], pp.psi[mi, mj], pp.eta[mi, mj], jnp.ones_like(pp.eta[mi, mj]))  # noqa: E731
    return (jnp.asarray(pk.fractional_positions()), jnp.asarray(pk.cell_m), jnp.asarray(pk.radii_m),
            jnp.asarray(idx.astype(np.int32)), jnp.asarray(pk.materials), coeff)


@pytest.mark.parametrize("grouping", ["boxes", "scattered"])
def test_coarse_correction_is_the_translations_of_the_eliminated_operator(cu400, grouping):
    """The coarse matrix of the two-level preconditioner against Z^T S Z formed densely from the
    product CG runs (S with rotations and neck moments, free cell, dp3D packing), and its correction
    against the solve with that matrix. Aggregates: 2x2x2 boxes of the cell (they share contacts
    across their faces and through the periodic boundary) and 50 groups of scattered particles
    (i mod 50). The cell-coupling part Z^T C E^-1 C^T Z is 6e-4 of the matrix here (measured), so
    leaving it out fails the 1e-12 bound."""
    c, N, L, eps, fm, b = _system(cu400, (1.0,) * 6, True)
    s = jnp.asarray(cu400.fractional_positions())
    agg, A = rp.cell_bins(s, (2, 2, 2)) if grouping == "boxes" else (jnp.arange(N) % 50, 50)
    op = rp.make_particle_operator(c, N, L, eps, fm, True)
    op2 = rp.make_particle_operator(c, N, L, eps, fm, True, aggregates=(agg, A))
    Z = np.zeros((6, N, 3 * A))
    for k in range(3):
        Z[k, np.arange(N), 3 * np.asarray(agg) + k] = 1.0  # rigid translation of an aggregate along axis k
    Z = jnp.asarray(Z.reshape(6 * N, 3 * A))
    Sc = Z.T @ jax.vmap(lambda z: op.apply(z.reshape(6, N)).ravel(), in_axes=1, out_axes=1)(Z)
    Kc = op2.coarse_matrix
    assert float(jnp.abs(Kc - Sc).max()) < 1e-12 * float(jnp.abs(Sc).max())
    # the correction: y per aggregate (the same on each of its particles) solves Kc y = Z^T r; a
    # residual test, since Kc's condition number (~1e10: the rigid translation of the whole
    # packing is held by the 1e-9 drag alone) bounds the error of y only to ~1e-6
    R = jnp.asarray(np.random.default_rng(3).normal(size=(6, N)))
    y_particles = (op2.precond(R) - op.precond(R))
    first = np.array([np.flatnonzero(np.asarray(agg) == a)[0] for a in range(A)])
    y = y_particles[:3, first].T.reshape(3 * A)
    assert float(jnp.abs(y_particles[:3] - y.reshape(A, 3)[agg].T).max()) <= 1e-9 * float(jnp.abs(y).max())
    assert float(jnp.abs(y_particles[3:]).max()) <= 1e-12 * float(jnp.abs(op.precond(R)[3:]).max())
    res = Kc @ y - Z.T @ R.ravel()
    assert float(jnp.abs(res).max()) < 1e-10 * float(jnp.abs(Kc).max()) * float(jnp.abs(y).max())


def test_coarse_correction_leaves_the_converged_rates_unchanged(cu400):
    """Only the preconditioner changes: converged (cg_tol 1e-12) the rates with and without the
    coarse correction agree in the energy norm of K as two converged solves do."""
    c, N, L, eps, fm, b = _system(cu400, (1.0,) * 6, True)
    x0 = rp.Unknowns(jnp.zeros((3, N)), jnp.zeros((3, N)), jnp.zeros(6))
    agg = rp.cell_bins(jnp.asarray(cu400.fractional_positions()), (2, 2, 2))
    ref, ri = rp.solve_rates(c, b, x0, N, L, eps, fm, True, 1e-12, 20000)
    got, gi = rp.solve_rates(c, b, x0, N, L, eps, fm, True, 1e-12, 20000, aggregates=agg)
    assert int(ri.iterations) < 20000 and int(gi.iterations) < 20000
    K = rp.make_matvec(c, N, L, eps, fm, True)
    d = jax.tree_util.tree_map(lambda x, y: x - y, got, ref)
    energy = lambda v: float(sum(jnp.vdot(x, y) for x, y in zip(v, K(v))))  # noqa: E731
    assert np.sqrt(energy(d) / energy(ref)) < 1e-5


@pytest.mark.parametrize("bins", [(2, 2), (0, 2, 2), (2.5, 2, 1)])
def test_bad_coarse_bins_name_the_option(bins):
    from jaxsinter.errors import InputError

    with pytest.raises(InputError, match="coarse_bins"):
        rp.cell_bins(jnp.zeros((4, 3)), bins)


def test_extrapolated_warm_start_takes_fewer_iterations_as_accurately():
    """CG's first guess extrapolated from the last two steps (the default) against the last step's
    rates (warm_start_extrapolation 0), three packings of one copper powder to density 0.68 at the
    default cg_tol: the extrapolated runs take under 0.85 of the iterations (measured 0.60 - 0.79
    on seeds 31-35; 0.71 on the dp3D packing), and neither start costs accuracy. The reference is
    the path at half the step solved to 1e-10; the run at the default step solved to 1e-10 is off
    it by the step's own error (measured 4e-3 - 1.3e-2 in the time to a density), and a run at the
    default tolerance must stay within twice that: its solve may move the path by no more than the
    step does (triangle inequality). The paths at the default tolerance need not be the converged
    one to within the tolerance: a contact that touches at the end of a step in one run may touch
    one step later in the other, and its young neck then moves the path. Seeds 31-35 as packed
    here (XLA capped at AVX2) take the converged run's steps exactly; packed and run with
    AVX-512 code (jaxsinter/xla_flags.py) seed 33 met such a contact: 769 steps extrapolated
    against 788 converged, 3.6e-3 from the converged path, 3.1e-3 from the half-step path
    against the converged run's 2.2e-3."""
    from jaxsinter.core.schedule import isothermal
    from jaxsinter.core.size_distribution import SizeDistribution
    from jaxsinter.packing.generate import generate_packing
    from jaxsinter.run.control import CellControl, StopCondition
    from jaxsinter.run.simulate import simulate

    dist = SizeDistribution.lognormal(35.0, 0.35, truncate_um=(15.0, 63.0))
    pr = P.params_from_materials([P.COPPER], T_ref_K=1323.0, eta=0.01)
    levels = np.linspace(0.63, 0.675, 30)
    default_step = StepOptions().max_delta_fraction
    for seed in (31, 32, 33):
        pk = generate_packing(dist, n=60, relative_density=0.62, seed=seed)
        runs = {}
        for key, x, tol, step in (("extrapolated", 1.0, 1e-6, default_step), ("last", 0.0, 1e-6, default_step),
                                  ("converged", 0.0, 1e-10, default_step), ("half step", 0.0, 1e-10, default_step / 2)):
            runs[key] = simulate(pk, pr, isothermal(1323.0, 1e9), CellControl.free(), StopCondition(density=0.68),
                                 StepOptions(chunk_steps=100, warm_start_extrapolation=x, cg_tol=tol,
                                             max_delta_fraction=step)).observables
        t_ref = np.interp(levels, runs["half step"]["relative_density"], runs["half step"]["time_s"])
        err = {key: np.max(np.abs(np.interp(levels, o["relative_density"], o["time_s"]) / t_ref - 1.0))
               for key, o in runs.items() if key != "half step"}
        assert 0.0 < err["converged"] < 0.02, (seed, err)  # the default step's own error, and that it is seen
        for key in ("extrapolated", "last"):
            assert err[key] < 2.0 * err["converged"], (seed, key, err)
        ratio = np.mean(runs["extrapolated"]["cg_iterations"][:-1]) / np.mean(runs["last"]["cg_iterations"][:-1])
        assert ratio < 0.85, (seed, ratio)
