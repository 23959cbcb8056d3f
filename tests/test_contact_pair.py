"""Free pair, tangential force and Arrhenius checks with known answers (docs/physics.md §5)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import integrate

from jaxsinter.core import params as P
from jaxsinter.core import rate_problem as rp
from jaxsinter.core.engine import LIMIT_KINDS, StepOptions
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate

from helpers import pair_packing

T_K = 1323.15
PSI = np.deg2rad(150.0)
FIXED_CELL = CellControl(stress_controlled=(False,) * 6)


def cu_params(T_ref=T_K, eta=0.01):
    return P.params_from_materials([P.COPPER._replace(psi_deg=150.0)], T_ref_K=T_ref, eta=eta)


def exact_time(a, a0, R_star, gamma, delta_b, psi=PSI):
    """t(a) = (16 Delta_b R* gamma)^-1 int_a0^a x^5 / (A + B x) dx (docs/physics.md §5)."""
    A = 8 * R_star * (1 - np.cos(psi / 2))
    B = np.sin(psi / 2)
    vals = [integrate.quad(lambda x: x**5 / (A + B * x), a0, ai, epsrel=1e-12)[0] for ai in np.atleast_1d(a)]
    return np.array(vals) / (16 * delta_b * R_star * gamma)


def run_pair(R1, R2, a0_rel, t_end, T=T_K, frac=0.005, params=None, integrator="euler"):
    pk = pair_packing(R1, R2, a0_rel)
    pr = params if params is not None else cu_params()
    res = simulate(pk, pr, isothermal(T, t_end), FIXED_CELL, StopCondition(time_s=t_end),
                   StepOptions(rotations=False, max_delta_fraction=frac, delta_floor_fraction=1e-4,
                               chunk_steps=500, integrator=integrator))
    o = res.observables
    a = o["neck_ratio"][:-1] * min(R1, R2)
    return o["time_s"][:-1], a, o


@pytest.mark.parametrize("ratio", [1.0, 3.0])
def test_free_pair_matches_exact_solution(ratio):
    R1 = 15e-6
    R2 = ratio * R1
    R_star = R1 * R2 / (R1 + R2)
    delta_b = float(P.delta_b(T_K, P.COPPER.delta_D0b, P.COPPER.Q_b, P.COPPER.omega))
    a0 = 0.01 * R1
    # run until the neck reaches about 0.3 R_min: the exact solution gives the time
    t_end = float(exact_time(0.3 * R1, a0, R_star, 1.72, delta_b)[0])
    t, a, obs = run_pair(R1, R2, 0.01, t_end)
    t_ex = exact_time(a, a0, R_star, 1.72, delta_b)
    # compare a(t): invert the exact solution on the simulated times
    keep = t > t_end * 1e-4  # at least three decades of time: [1e-4, 1] t_end
    a_grid = np.geomspace(a0, 0.35 * R1, 4000)
    t_grid = exact_time(a_grid, a0, R_star, 1.72, delta_b)
    a_exact = np.interp(t[keep], t_grid, a_grid)
    rel = np.abs(a[keep] / a_exact - 1)
    assert np.log10(t[keep].max() / t[keep].min()) >= 3.0
    assert rel.max() < 0.005, rel.max()
    # the same comparison in time, on the exact integral itself (no interpolation grid): t ~ a^6,
    # so the 0.5 % bound on a allows 6 x 0.5 % in t (measured 0.5 %)
    assert np.abs(t_ex[keep] / t[keep] - 1).max() < 6 * 0.005
    # the step controller names the neck (pair 0-1) as what set each step, and its indentation
    # rate is the free-pair rate (excess 1 up to the 1e-9 regularising drag) once the neck is
    # above the delta floor (below it, measured 5 at the first step); the last step may land on
    # the end of the schedule
    kind, excess = obs["limit_kind"][:-1][keep], obs["limit_excess"][:-1][keep]
    neck = kind == LIMIT_KINDS.index("neck")
    assert neck[:-1].all() and LIMIT_KINDS[int(kind[-1])] in ("neck", "breakpoint", "end")
    assert np.all(obs["limit_i"][:-1][keep][neck] == 0) and np.all(obs["limit_j"][:-1][keep][neck] == 1)
    np.testing.assert_allclose(excess[neck], 1.0, rtol=1e-6)


def test_heun_error_is_second_order_and_its_long_steps_beat_short_euler_steps():
    """The equal pair of the test above (neck 0.01 -> 0.3 R), largest relative error of a(t) along
    the run (rows before the appended final state) at steps (max_delta_fraction) f, f/2, f/4.
    Explicit Euler's error halves with the step (ratio 2, window 1.6-2.5), Heun's quarters (ratio
    4, window 3.2-5.0: the same relative window), and Heun at step 0.4 is more accurate than Euler
    at 0.0125 (32x shorter). Measured: Euler 8.29e-3 / 4.15e-3 / 2.08e-3 at 0.05 / 0.025 / 0.0125
    (ratios 2.00, 2.00); Heun 5.02e-5 / 1.48e-5 / 3.99e-6 (ratios 3.40, 3.70), 1.04e-3 at 0.4 (26
    steps against Euler's 548)."""
    R = 15e-6
    delta_b = float(P.delta_b(T_K, P.COPPER.delta_D0b, P.COPPER.Q_b, P.COPPER.omega))
    a0 = 0.01 * R
    t_end = float(exact_time(0.3 * R, a0, 0.5 * R, 1.72, delta_b)[0])
    a_grid = np.geomspace(a0, 0.35 * R, 20000)
    t_grid = exact_time(a_grid, a0, 0.5 * R, 1.72, delta_b)

    def error(frac, integrator):
        t, a, _ = run_pair(R, R, 0.01, t_end, frac=frac, integrator=integrator)
        return np.abs(a / np.interp(t, t_grid, a_grid) - 1).max()

    euler = [error(f, "euler") for f in (0.05, 0.025, 0.0125)]
    heun = [error(f, "heun") for f in (0.05, 0.025, 0.0125)]
    heun_long = error(0.4, "heun")
    print("euler", euler, "heun", heun, "heun at 0.4", heun_long)
    for e in (euler, heun):
        assert e[0] > e[1] > e[2] > 0, e
    assert all(1.6 < a / b < 2.5 for a, b in zip(euler, euler[1:])), euler
    assert all(3.2 < a / b < 5.0 for a, b in zip(heun, heun[1:])), heun
    assert heun_long < euler[2], (heun_long, euler)


def test_small_neck_exponent_is_one_sixth():
    R = 15e-6
    t, a, _ = run_pair(R, R, 1e-3, 2.0)
    sel = (a > 0.01 * R) & (a < 0.05 * R)
    slope = np.polyfit(np.log(t[sel]), np.log(a[sel]), 1)[0]
    assert abs(slope - 1 / 6) < 0.01, slope


def test_neck_reaches_literature_value_at_600s():
    """Cu, R = 15 um, psi = 150 deg, 1050 C: a/R about 0.30 at 600 s (docs/physics.md §5)."""
    R = 15e-6
    t, a, _ = run_pair(R, R, 0.01, 600.0, frac=0.01)
    assert abs(a[-1] / R - 0.30) < 0.02, a[-1] / R


def test_tangential_force_from_imposed_sliding():
    """Impose a sliding velocity on one contact: the rate-problem operator returns T = -eta pi a^2 R*^2/(2 Delta_b) u."""
    R1, R2, eta = 10e-6, 20e-6, 0.05
    pk = pair_packing(R1, R2, 0.2)
    delta_b = 3.7e-28
    s = jnp.asarray(pk.fractional_positions())
    H = jnp.asarray(pk.cell_m)
    idx = jnp.array([[0], [1]])
    coeff = lambda mi, mj: (1.72 + 0 * mi, PSI + 0 * mi, eta + 0 * mi, delta_b + 0 * mi)
    c = rp.build_contacts(s, H, jnp.asarray(pk.radii_m), idx, jnp.zeros(2, int), coeff)
    u_slide = np.array([0.0, 3e-9, -2e-9])  # perpendicular to the pair axis (x)
    w = jnp.zeros((3, 2)).at[:, 1].set(u_slide)
    u = rp.Unknowns(w, jnp.zeros((3, 2)), jnp.zeros(6))
    K = rp.make_matvec(c, 2, 1.0, (jnp.zeros(2), 0.0), jnp.ones(6), False)
    f_on_j = -np.asarray(K(u).w[:, 1])  # generalised force K u is minus the contact force
    R_star = R1 * R2 / (R1 + R2)
    d = float(np.linalg.norm(pk.positions_m[1] - pk.positions_m[0]))
    a_sq = 4 * R_star * (R1 + R2 - d)
    expected = -eta * np.pi * a_sq * R_star**2 / (2 * delta_b) * u_slide
    np.testing.assert_allclose(f_on_j, expected, rtol=1e-12, atol=0)


def test_contact_operator_transpose_is_exact():
    """J^T of the hand-written scatter equals jax.linear_transpose of J (with rotations)."""
    rng = np.random.default_rng(0)
    N, Pn = 6, 9
    l = jnp.asarray(rng.normal(size=(3, Pn)))
    n = l / jnp.linalg.norm(l, axis=0)
    i = jnp.asarray(rng.integers(0, N, Pn)); j = jnp.asarray((np.asarray(i) + 1 + rng.integers(0, N - 1, Pn)) % N)
    z = jnp.zeros(Pn)
    c = rp.Contacts(i, j, jnp.ones(Pn, bool), jnp.ones(Pn, bool), l, n, z, z + 1, z + 1, z + 0.5, z, z, z, z)
    u0 = rp.Unknowns(jnp.zeros((3, N)), jnp.zeros((3, N)), jnp.zeros(6))
    J = lambda u: rp.contact_velocity(u, c, 2.0, True)
    JT = jax.linear_transpose(J, u0)
    f = jnp.asarray(rng.normal(size=(3, Pn)))
    (auto,) = JT(f)
    mine = rp.contact_velocity_transpose(f, c, N, 2.0, True)
    for x, y in zip(auto, mine):
        np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=1e-12, atol=1e-12)


def test_arrhenius_slope():
    """ln(t_a / T) against 1/T has slope Q_b / R_g for the time t_a to reach a given neck."""
    R = 15e-6
    Q = P.COPPER.Q_b
    temps = np.array([1173.15, 1273.15, 1373.15])
    times = []
    for T in temps:
        delta_b = float(P.delta_b(T, P.COPPER.delta_D0b, Q, P.COPPER.omega))
        t_end = float(exact_time(0.25 * R, 0.01 * R, R / 2, 1.72, delta_b)[0]) * 1.2
        t, a, _ = run_pair(R, R, 0.01, t_end, T=T, frac=0.01)
        times.append(np.interp(0.2 * R, a, t))
    slope = np.polyfit(1 / temps, np.log(np.array(times) / temps), 1)[0]
    assert abs(slope / (Q / P.R_GAS) - 1) < 2e-3, slope * P.R_GAS


def _pair_contacts(R1, R2, eta, delta_b, bending):
    pk = pair_packing(R1, R2, 0.2)
    s = jnp.asarray(pk.fractional_positions())
    H = jnp.asarray(pk.cell_m)
    coeff = lambda mi, mj: (1.72 + 0 * mi, PSI + 0 * mi, eta + 0 * mi, delta_b + 0 * mi)
    c = rp.build_contacts(s, H, jnp.asarray(pk.radii_m), jnp.array([[0], [1]]), jnp.zeros(2, int), coeff, bending)
    return pk, c


def test_neck_moments_from_imposed_relative_rotation():
    """A relative rotation rate omega of the two grains meets the moments of contact.py:
    M = -pi a^6 / (96 Delta_b) omega in the neck plane and -(c_t a^2 / 2) omega along the normal,
    acting +M on j and -M on i (generalised forces on the spins W = R omega are M / R)."""
    R1, R2, eta, delta_b = 10e-6, 20e-6, 0.05, 3.7e-28
    pk, c = _pair_contacts(R1, R2, eta, delta_b, True)
    _, c_plain = _pair_contacts(R1, R2, eta, delta_b, False)
    omega = np.array([0.7, -1.3, 0.4]) * 1e-3  # rad/s; the pair axis is x
    spin = jnp.zeros((3, 2)).at[:, 1].set(R2 * omega)  # grain j turns, grain i does not
    u = rp.Unknowns(jnp.zeros((3, 2)), spin, jnp.zeros(6))
    with_m = rp.make_matvec(c, 2, 1.0, (jnp.zeros(2), 0.0), jnp.ones(6), True)(u)
    without = rp.make_matvec(c_plain, 2, 1.0, (jnp.zeros(2), 0.0), jnp.ones(6), True)(u)
    R_star = R1 * R2 / (R1 + R2)
    d = float(np.linalg.norm(pk.positions_m[1] - pk.positions_m[0]))
    a_sq = 4 * R_star * (R1 + R2 - d)
    c_t = eta * np.pi * a_sq * R_star**2 / (2 * delta_b)
    M = np.array([0.5 * c_t * a_sq * omega[0],
                  np.pi * a_sq**3 / (96 * delta_b) * omega[1],
                  np.pi * a_sq**3 / (96 * delta_b) * omega[2]])  # resisting moment magnitude on j
    dspin = np.asarray(with_m.spin - without.spin)
    np.testing.assert_allclose(dspin[:, 1], M / R2, rtol=1e-12, atol=0)
    np.testing.assert_allclose(dspin[:, 0], -M / R1, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(np.asarray(with_m.w), np.asarray(without.w))  # moments exert no force


def test_neck_moments_make_rolling_dissipative_and_keep_the_operator_symmetric():
    """Pure rolling (no sliding at the contact) costs only eps without the neck moments and
    c_r |omega|^2 with them; K stays symmetric (u.Kv = v.Ku) and positive."""
    R1, R2, eta, delta_b = 10e-6, 20e-6, 0.05, 3.7e-28
    pk, c = _pair_contacts(R1, R2, eta, delta_b, True)
    # j rolls on i about z: W_i + W_j = 0 leaves the contact velocity n x (W_i + W_j) = 0
    W = np.array([0.0, 0.0, 2e-9])
    u = rp.Unknowns(jnp.zeros((3, 2)), jnp.stack([-jnp.asarray(W), jnp.asarray(W)], axis=1), jnp.zeros(6))
    zero_eps = (jnp.zeros(2), 0.0)
    for bending in (False, True):
        _, c_b = _pair_contacts(R1, R2, eta, delta_b, bending)
        Ku = rp.make_matvec(c_b, 2, 1.0, zero_eps, jnp.ones(6), True)(u)
        uKu = float(sum(jnp.vdot(x, y) for x, y in zip(u, Ku)))
        omega_z = W[2] / R2 + W[2] / R1
        expected = float(c.c_r[0]) * omega_z**2 if bending else 0.0
        assert float(c.c_r[0]) > 0
        np.testing.assert_allclose(uKu, expected, rtol=1e-12, atol=1e-300)
    rng = np.random.default_rng(3)
    K = rp.make_matvec(c, 2, 1.0, zero_eps, jnp.ones(6), True)
    rand = lambda: rp.Unknowns(jnp.asarray(rng.normal(size=(3, 2))) * 1e-9, jnp.asarray(rng.normal(size=(3, 2))) * 1e-9,
                               jnp.asarray(rng.normal(size=6)) * 1e-9)
    a, b = rand(), rand()
    aKb = float(sum(jnp.vdot(x, y) for x, y in zip(a, K(b))))
    bKa = float(sum(jnp.vdot(x, y) for x, y in zip(b, K(a))))
    np.testing.assert_allclose(aKb, bKa, rtol=1e-12)
    assert float(sum(jnp.vdot(x, y) for x, y in zip(a, K(a)))) > 0
