"""Grain growth in the engine (jaxsinter.core.grain_growth; docs/physics.md "Grain growth in the engine").

Self-similar coarsening G^3 - G0^3 = k_g(T) t G0^3 scales every contact rate by (G0/G)^4, so the
engine advances dTheta/dt = Delta_ref(T) (G0/G)^4 on the configuration path of the run without growth.
What is tested, on an N = 40 Cu packing (free cell, neck moments on, the default step):

  * null: k_ref = 0 gives the run without grain growth (every observable to 1e-12 relative; the
    code path differs only by factors of exactly 1);
  * isothermal, against the closed form: G/G0 = (1 + k t)^(1/3) and
    Theta(t) = Delta_ref 3 (1 - (1 + k t)^(-1/3)) / k (measured 2e-9 relative; bound 1e-6, the
    accuracy of the engine's Simpson step under its ln-change limit of 0.25 per step), and the
    density path in Theta identical to the run without growth (geometric steps are steps in Theta);
  * ramp + hold with Q_g != Q_b, against an independent numpy quadrature (trapezoid, 200 000
    points) of Theta(t) = int Delta_b(T) (1 + s)^(-4/3) dt, s = int k_g dt: the time at which the
    run reaches its final Theta (bound 1e-5 relative: quadrature error ~1e-9, engine Simpson ~1e-6);
  * forward mode: d rho(t_stop) / d k_ref and / d Q_g from engine tangents against central
    differences (bound 1e-4, as tests/test_engine_packing.py's jvp check).
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxsinter.core.grain_growth import make_grain_growth
from jaxsinter.core.params import R_GAS, make_params
from jaxsinter.core.schedule import from_segments, isothermal
from jaxsinter.core.size_distribution import SizeDistribution
from jaxsinter.packing.generate import generate_packing
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate

T_REF = 1323.0
DELTA_REF = 1e-27
PARAMS = make_params(gamma_s=1.72, log_delta_ref=np.log(DELTA_REF), Q_b=1e5, psi_rad=np.deg2rad(146.0), eta=0.01,
                     T_ref_K=T_REF)
K_REF = 4e-4  # 1/s: G/G0 = 1.12 over the isothermal run
Q_G = 2e5
STOP = StopCondition(density=0.68)


@pytest.fixture(scope="module")
def packing():
    return generate_packing(SizeDistribution.uniform(25.0, 35.0), n=40, relative_density=0.64, seed=7)


@pytest.fixture(scope="module")
def base(packing):
    return simulate(packing, PARAMS, isothermal(T_REF, 1e12), CellControl.free(), STOP)


def with_growth(k, Q=Q_G):
    return PARAMS._replace(grain=make_grain_growth(k, Q))


def test_zero_coarsening_rate_is_the_run_without_growth(packing, base):
    run = simulate(packing, with_growth(0.0), isothermal(T_REF, 1e12), CellControl.free(), STOP)
    assert set(run.observables) == set(base.observables)
    for k, v in base.observables.items():
        np.testing.assert_allclose(run.observables[k], v, rtol=1e-12, atol=0, err_msg=k)
    np.testing.assert_array_equal(run.observables["grain_size_ratio"], 1.0)


def test_isothermal_growth_follows_the_closed_form(packing, base):
    run = simulate(packing, with_growth(K_REF), isothermal(T_REF, 1e12), CellControl.free(), STOP)
    o, b = run.observables, base.observables
    t = o["time_s"]
    np.testing.assert_allclose(o["grain_size_ratio"], (1 + K_REF * t) ** (1 / 3), rtol=1e-12)
    theta = DELTA_REF * 3.0 * (1.0 - (1.0 + K_REF * t[1:]) ** (-1.0 / 3.0)) / K_REF
    np.testing.assert_allclose(o["theta"][1:], theta, rtol=1e-6)
    # the configuration path in Theta is the one without growth; growth only stretches time
    np.testing.assert_allclose(o["relative_density"], np.interp(o["theta"], b["theta"], b["relative_density"]),
                               rtol=0, atol=1e-12)
    # the same final Theta is reached later, at t = ((1 - k Theta / 3 Delta_ref)^-3 - 1) / k
    t_closed = ((1.0 - K_REF * b["theta"][-1] / (3.0 * DELTA_REF)) ** -3 - 1.0) / K_REF
    assert t[-1] == pytest.approx(t_closed, rel=1e-6)
    assert t[-1] > 1.05 * b["time_s"][-1] and o["grain_size_ratio"][-1] > 1.04


def _theta_reference(sched, t_query, k_ref, Q_g, n=200_000):
    """Independent quadrature (numpy trapezoid) of Theta(t) with grain growth on the schedule."""
    t = np.linspace(0.0, t_query, n)
    T = np.interp(t, sched.times_s, sched.temperatures_K)
    arr = lambda Q: np.exp(-Q / R_GAS * (1 / T - 1 / T_REF))  # noqa: E731
    kg = k_ref * arr(Q_g)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (kg[1:] + kg[:-1]) * np.diff(t))])
    rate = DELTA_REF * (T_REF / T) * arr(1e5) * (1 + s) ** (-4 / 3)
    return np.concatenate([[0.0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * np.diff(t))]), t


@pytest.mark.slow
def test_ramp_and_hold_time_map_matches_an_independent_quadrature(packing, base):
    sched = from_segments(1223.0, [{"ramp_K_per_min": 10.0, "to_K": T_REF}, {"hold_s": 1e6}])
    run = simulate(packing, with_growth(K_REF), sched, CellControl.free(), STOP)
    o = run.observables
    th_ref, t = _theta_reference(sched, 1.05 * o["time_s"][-1], K_REF, Q_G)
    t_at_theta = np.interp(o["theta"][-1], th_ref, t)
    print(f"t_end engine {o['time_s'][-1]:.6f} s, quadrature {t_at_theta:.6f} s; G/G0 {o['grain_size_ratio'][-1]:.4f}")
    assert o["time_s"][-1] == pytest.approx(t_at_theta, rel=1e-5)
    np.testing.assert_allclose(o["relative_density"], np.interp(o["theta"], base.observables["theta"],
                                                                base.observables["relative_density"]), atol=1e-12)


@pytest.mark.slow
@pytest.mark.parametrize("leaf, h", [("k_ref", 1e-7), ("Q_g", 50.0)])
def test_jvp_in_the_growth_parameters_matches_central_differences(packing, leaf, h):
    sched = from_segments(1223.0, [{"ramp_K_per_min": 20.0, "to_K": T_REF}, {"hold_s": 1e6}])
    stop = StopCondition(time_s=900.0)
    pr = with_growth(K_REF)
    zero = jax.tree_util.tree_map(jnp.zeros_like, pr)
    direction = zero._replace(grain=zero.grain._replace(**{leaf: jnp.ones(())}))
    res = simulate(packing, pr, sched, CellControl.free(), stop, tangents=jax.tree_util.tree_map(lambda x: x[None],
                                                                                               direction))
    jvp = res.tangents["relative_density"][0, -1]

    def rho_end(sign):
        g = pr.grain._replace(**{leaf: getattr(pr.grain, leaf) + sign * h})
        return simulate(packing, pr._replace(grain=g), sched, CellControl.free(), stop).observables["relative_density"][-1]

    fd = (rho_end(+1) - rho_end(-1)) / (2 * h)
    print(f"d rho / d {leaf}: jvp {jvp:.6g}, central difference {fd:.6g}")
    assert jvp < 0 if leaf == "k_ref" else jvp > 0  # faster coarsening (or a higher Q_g, below T_ref): slower
    assert abs(jvp / fd - 1) < 1e-4, (jvp, fd)
