"""The dp3D copper packing under free sintering, derivatives and batching (float64)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsinter.core import params as P
from jaxsinter.core.engine import StepOptions
from jaxsinter.io.dp3d import read_coordinates
from jaxsinter.core.rate_problem import VOIGT
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate, simulate_batch

from helpers import DP3D_CU400

T_1100C = 1373.15
GAMMA = 1.72


@pytest.fixture(scope="module")
def cu400():
    return read_coordinates(DP3D_CU400 / "p400p6365R6p75")


@pytest.fixture(scope="module")
def cu_params():
    return P.params_from_materials([P.COPPER], T_ref_K=T_1100C, eta=0.01)


def _free_run(pk, pr, density, opts):
    return simulate(pk, pr, isothermal(T_1100C, 1e5), CellControl.free(), StopCondition(density=density), opts)


def _check_free_sintering(res, pk, rel_power=1e-6):
    o = res.observables
    scale = GAMMA / pk.radii_m.mean()
    for k in VOIGT:
        s = np.abs(o[f"stress_{k}_Pa"][:-1]).max()
        assert s < 1e-3 * scale, (k, s / scale)
    strains = np.array([o["strain_xx"][-1], o["strain_yy"][-1], o["strain_zz"][-1]])
    assert np.all(strains < 0)
    assert (strains.max() - strains.min()) / abs(strains.mean()) < 0.10, strains
    p, d = o["sintering_power_W"][:-1], o["dissipation_W"][:-1]
    assert np.max(np.abs(d - p) / np.abs(p)) < rel_power
    # mass conservation: the radii are unchanged, and the density (particle volume / det H) follows
    # from the recorded cell-vector strains, rho = rho_0 exp(-(e_xx + e_yy + e_zz)), up to the cell
    # shear: exactly at the end with the final cell's shear factor prod |h_k| / H_kk, and within the
    # second-order shear term at every step (measured 4e-8 at density 0.70, 7e-6 at 0.90)
    np.testing.assert_array_equal(res.final_packing.radii_m, pk.radii_m)
    eps_v = o["strain_xx"] + o["strain_yy"] + o["strain_zz"]
    ratio = pk.relative_density * np.exp(-eps_v) / o["relative_density"]
    H, H0 = res.final_packing.cell_m, pk.cell_m
    shear = np.prod(np.linalg.norm(H, axis=0) / np.abs(np.diag(H))) / np.prod(
        np.linalg.norm(H0, axis=0) / np.abs(np.diag(H0)))
    assert abs(ratio[-1] * shear - 1) < 1e-10, (ratio[-1], shear)
    assert np.abs(ratio - 1).max() < 1e-4


@pytest.mark.parametrize("neck_bending", [True, False], ids=["defaults", "pure-pm"])
def test_dp3d_packing_free_sintering_partial(cu400, cu_params, neck_bending):
    """Fast-suite version: 0.6365 -> 0.70 at the default solver settings (rotations and neck
    moments on, cg_tol 1e-6), and without the neck moments (pure Parhami-McMeeking): every cell
    stress component < 1e-3 gamma_s / R (the cell rows are solved exactly; with CG on the full
    system this run reached 2.1e-2), the power balance including the moments' dissipation."""
    res = _free_run(cu400, cu_params, 0.70, StepOptions(neck_bending=neck_bending))
    assert res.observables["relative_density"][-1] >= 0.70
    assert res.observables["n_contacts"][0] == 1243  # contacts of the dp3D packing (docs/physics.md §2.5)
    _check_free_sintering(res, cu400)


@pytest.mark.slow
def test_dp3d_packing_free_sintering_to_090(cu400, cu_params):
    res = _free_run(cu400, cu_params, 0.90, StepOptions(rotations=False, cg_tol=1e-9))
    o = res.observables
    assert o["relative_density"][-1] >= 0.90
    assert 1600 < o["n_contacts"][-2] < 2000  # about 1 800 at 0.90 (docs/physics.md §2.5)
    _check_free_sintering(res, cu400)


@pytest.mark.slow
def test_convergence_in_step_and_tolerance(cu400, cu_params):
    """Halving the step and tightening the CG tolerance tenfold moves the curve by < 0.001 in density."""
    base = _free_run(cu400, cu_params, 0.90, StepOptions(rotations=False))  # defaults: 0.05, 1e-6
    fine = _free_run(cu400, cu_params, 0.90, StepOptions(rotations=False, max_delta_fraction=0.025, cg_tol=1e-7))
    t = base.observables["time_s"]
    t = t[t <= fine.observables["time_s"][-1]]
    d = np.abs(base.at_times(t) - fine.at_times(t))
    assert d.max() < 1e-3, d.max()
    t90 = [np.interp(0.9, r.observables["relative_density"], r.observables["time_s"]) for r in (base, fine)]
    assert abs(t90[0] / t90[1] - 1) < 0.01, t90


def _t85(cu400, cu_params, integrator, step):
    res = _free_run(cu400, cu_params, 0.85, StepOptions(rotations=False, max_delta_fraction=step,
                                                        integrator=integrator))
    o = res.observables
    return float(np.interp(0.85, o["relative_density"], o["time_s"])), int(res.n_steps)


@pytest.fixture(scope="module")
def euler_t85(cu400, cu_params):
    """{step: (time to density 0.85 (s), steps)} of explicit Euler at steps 0.2, 0.1, 0.05."""
    return {f: _t85(cu400, cu_params, "euler", f) for f in (0.2, 0.1, 0.05)}


def _first_order_limit(t85):
    d2 = t85[0.05][0] - t85[0.1][0]
    return t85[0.05][0] + d2  # first order: the error at 0.05 is the difference to 0.1 once more


@pytest.mark.slow
def test_euler_step_error_is_first_order(euler_t85):
    """The time to density 0.85 at steps (max_delta_fraction) 0.2, 0.1 and 0.05: explicit Euler's
    error is first order in the step, so the two differences halve (ratio 2, window 1.6-2.5 fixed
    before measuring), and at 0.2 the time is within 0.5 % of its first-order (Richardson) limit.
    Measured: 1035.95 / 1037.34 / 1038.03 s (differences 1.386 / 0.692 s, ratio 2.00; at 0.2 0.27 %
    below the limit, 1038.72 s). To 0.90 with cg_tol 1e-8: t90 = 1691.53 / 1693.50 / 1694.48 / 1694.97 / 1695.21 s at
    0.2 / 0.1 / 0.05 / 0.025 / 0.0125 (differences 1.97, 0.98, 0.49, 0.24 s). The fitter's step
    (data_synthetic/calibrate.toml, 0.2) rests on it (notebooks/engine_checks/fitter_step.py)."""
    t85 = {f: v[0] for f, v in euler_t85.items()}
    d1, d2 = t85[0.1] - t85[0.2], t85[0.05] - t85[0.1]
    assert d1 > 0 and d2 > 0 and 1.6 < d1 / d2 < 2.5, t85
    limit = _first_order_limit(euler_t85)
    print(f"t85 {t85}, differences {d1:.4g} / {d2:.4g} s, limit {limit:.6g} s")
    assert abs(t85[0.2] / limit - 1) < 5e-3, (t85, limit)


@pytest.mark.slow
def test_heun_reaches_eulers_limit_in_fewer_steps_than_euler_at_its_longest(cu400, cu_params, euler_t85):
    """Heun (``integrator="heun"``) at steps 0.4 and 0.8 on the same run: the time to density 0.85
    lies within 0.05 % of Euler's first-order limit (a tenth of the 0.5 % Euler is allowed at 0.2;
    Heun's error is second order, tests/test_contact_pair.py), in fewer steps than Euler takes at
    0.2. Measured: 1038.74 s in 276 steps (0.002 % from the limit) and 1038.72 s in 139 steps
    (0.000 %) against the limit 1038.72 s; Euler at 0.2 takes 544 steps and lies 0.27 % from it
    (notebooks/engine_checks/heun_step.py: the same to 0.90)."""
    limit = _first_order_limit(euler_t85)
    for f in (0.4, 0.8):
        t, steps = _t85(cu400, cu_params, "heun", f)
        print(f"heun {f}: t85 {t:.6g} s in {steps} steps (Euler at 0.2: {euler_t85[0.2][1]}), limit {limit:.6g} s")
        assert abs(t / limit - 1) < 5e-4, (f, t, limit)
        assert steps < euler_t85[0.2][1], (f, steps, euler_t85[0.2][1])


@pytest.fixture(scope="module")
def small_case(cu400, cu_params):
    """A short time-limited run on the dp3D packing (final density depends on every parameter)."""
    from jaxsinter.core.schedule import from_segments
    # a ramp then a hold, so that Q_b matters: 1323 K -> 1373 K at 100 K/min, hold, stop at 40 s
    return cu400, cu_params, from_segments(1323.15, [{"ramp_K_per_min": 100.0, "to_K": T_1100C},
                                                     {"hold_s": 100.0}]), StopCondition(time_s=40.0)


# The small case's tests share their compiled chunks: cg_tol is traced data of a chunk, and the
# rest of these options is common (a chunk of 10 steps is short enough for variants to leave the
# batch at different chunks); every distinct chunk costs about 13 s of compilation at N = 400.
SMALL_CASE_OPTIONS = StepOptions(rotations=False, chunk_steps=10)


def _final_density(pk, pr, sched, stop, opts):
    return simulate(pk, pr, sched, CellControl.free(), stop, opts).observables["relative_density"][-1]


@pytest.mark.parametrize("leaf", ["log_delta_ref", "Q_b"])
def test_jvp_matches_central_differences(small_case, leaf):
    """Heun's JVP is checked in tests/test_engine_reverse.py (grad = JVP = central differences)."""
    pk, pr, sched, stop = small_case
    opts = SMALL_CASE_OPTIONS._replace(cg_tol=1e-11)
    zero = jax.tree_util.tree_map(jnp.zeros_like, pr)
    direction = zero._replace(pair=zero.pair._replace(**{leaf: jnp.ones((1, 1))}))
    tangent = jax.tree_util.tree_map(lambda x: x[None], direction)
    res = simulate(pk, pr, sched, CellControl.free(), stop, opts, tangents=tangent)
    jvp = res.tangents["relative_density"][0, -1]
    # The step length is a min over limits, so the discrete map has kinks where the binding limit
    # changes; h = 1e-4 in ln Delta straddles one (one-sided slopes 2.06789e-2 / 2.11846e-2 there,
    # against 2.06776e-2 / 2.06775e-2 at h = 1e-5 and the JVP's 2.06776e-2; measured).
    h = 1e-5 if leaf == "log_delta_ref" else 10.0  # J/mol

    def shifted(sign):
        return pr._replace(pair=pr.pair._replace(**{leaf: getattr(pr.pair, leaf) + sign * h}))

    fd = (_final_density(pk, shifted(+1), sched, stop, opts) - _final_density(pk, shifted(-1), sched, stop, opts)) / (2 * h)
    assert abs(jvp) > 0
    assert abs(jvp / fd - 1) < 1e-4, (jvp, fd)


def test_vmap_over_parameter_sets_equals_loop(small_case):
    pk, pr, sched, stop = small_case
    # converged solves (cg_tol 1e-12): batched and single CG differ in round-off, which moves the
    # stopping iteration and with it the result by about the tolerance
    opts = SMALL_CASE_OPTIONS._replace(cg_tol=1e-12)
    sets = [pr._replace(pair=pr.pair._replace(log_delta_ref=pr.pair.log_delta_ref + d,
                                               eta=pr.pair.eta * f)) for d, f in ((0, 1), (0.3, 2), (-0.2, 0.5), (0.1, 4))]
    # schedules of different lengths in one batch (padded by simulate_batch without new breakpoints)
    stop = StopCondition(time_s=15.0)
    scheds = [sched, isothermal(T_1100C, 100.0)] * 2
    batch = simulate_batch([pk] * 4, sets, scheds, CellControl.free(), stop, opts)
    for p, sc, rb in zip(sets, scheds, batch):
        rl = simulate(pk, p, sc, CellControl.free(), stop, opts)
        for name in ("time_s", "relative_density", "strain_zz"):
            a, b = rl.observables[name], rb.observables[name]
            assert a.shape == b.shape
            # measured: 7e-12 relative at most (round-off of vectorised reductions, amplified at
            # contact formation); the issue asked 1e-12, the sweep issue 1e-10
            np.testing.assert_allclose(b, a, rtol=3e-11, atol=3e-11 * np.abs(a).max())


def test_finished_variants_leave_the_batch(small_case):
    """Variants that stop early leave the vmapped batch (compaction); the others go on unchanged."""
    pk, pr, sched, _ = small_case
    # converged solves (cg_tol 1e-12): a fixed, unconverged iteration count amplifies the
    # last-bit differences between batch sizes (XLA does not evaluate them bitwise alike)
    opts = SMALL_CASE_OPTIONS._replace(cg_tol=1e-12)
    stops = [StopCondition(time_s=4.0), StopCondition(time_s=15.0), StopCondition(time_s=15.0),
             StopCondition(time_s=2.0)]
    sets = [pr._replace(pair=pr.pair._replace(eta=pr.pair.eta * f)) for f in (1.0, 2.0, 0.5, 4.0)]
    batch = simulate_batch([pk] * 4, sets, [sched] * 4, CellControl.free(), stops, opts)
    assert batch[0].batch_sizes[0] == 4 and min(batch[0].batch_sizes) <= 2, batch[0].batch_sizes
    for p, st, rb in zip(sets, stops, batch):
        rl = simulate(pk, p, sched, CellControl.free(), st, opts)
        assert rl.n_steps == rb.n_steps
        assert rb.observables["time_s"][-1] == pytest.approx(st.time_s, rel=1e-9)
        for name in ("time_s", "relative_density", "strain_zz"):
            a, b = rl.observables[name], rb.observables[name]
            np.testing.assert_allclose(b, a, rtol=1e-10, atol=1e-10 * np.abs(a).max())
        # fractional positions: measured 4.4e-10 at most (4 of 1200 coordinates, loosely bonded
        # particles amplify round-off); a variant mixed up with another would differ by ~1e-3
        np.testing.assert_allclose(np.asarray(rb.final_state.s), np.asarray(rl.final_state.s), atol=1e-8)


def test_neighbour_list_holds_every_contact_and_check_can_fail(cu400):
    """The host check run on every allocation finds all KD-tree overlaps in the list, and a list
    with one contact removed fails it."""
    import dataclasses

    from jaxsinter.run.neighbours import DISPLACEMENT, Neighbours, holds

    s = jnp.asarray(cu400.fractional_positions())
    H = jnp.asarray(cu400.cell_m)
    nbr = Neighbours(DISPLACEMENT, cu400.cell_m, 2 * cu400.radii_m.max(), 0.3 * cu400.radii_m.mean(), 1.5,
                      jnp.float64)
    nb = nbr.allocate(s, H, cu400.radii_m)
    assert holds(s, H, nb, cu400.radii_m) and not nbr.brute_force
    idx = np.asarray(nb.idx).copy()
    from jaxsinter.core.particles import pair_overlaps

    i, j, _ = pair_overlaps(np.asarray(s) @ np.asarray(H).T, cu400.radii_m, cu400.cell_m)
    k = np.flatnonzero(((idx[0] == i[0]) & (idx[1] == j[0])) | ((idx[0] == j[0]) & (idx[1] == i[0])))
    idx[:, k] = cu400.n
    assert not holds(s, H, dataclasses.replace(nb, idx=jnp.asarray(idx)), cu400.radii_m)
