"""Fast tests of the effect interface (fitting/effects.py) and the effect-aware surrogate.

Independent references: a fine numpy trapezoid/Heun integration of the same rate laws on the
analytic schedule (not the surrogate's Runge-Kutta scan on the measured grid)."""
import numpy as np
import pytest

from fitting import calibrate as cal
from fitting import effects as fx
from fitting import model as mdl
from fitting.discover import applicable
from jaxsinter.core.params import R_GAS
from jaxsinter.core.schedule import from_segments

T_REF = 1323.0
LOGD = float(np.log(6e-27))
QB = 105e3
SCHED = from_segments(773.0, [{"ramp_K_per_min": 10.0, "to_K": 1323.0}, {"hold_s": 3600.0}])
NON_NULL = {"tau": 200.0, "alpha": 1.5e-5, "delta2_ratio": 0.5, "Q_2": 200e3, "k_g_ref": 3e-4, "Q_g": 180e3,
            "rho_closure": 0.78, "rho_inf_gap": 0.04, "beta": 0.1}


def master():
    lt = np.linspace(np.log(1e-27), np.log(1e-21), 400)
    rho = 0.64 + 0.33 * (1 - np.exp(-((np.exp(lt) / 2e-23) ** (1 / 3))))
    ax = -np.log(rho / 0.64) / 3
    return mdl.MasterCurve(lt, rho, ax, ax, 0.64, {"kind": "analytic"})


def grid(n=80):
    t = np.linspace(0, SCHED.duration_s, n)
    return t, np.asarray(SCHED.temperature(t))


def test_registry_names_units_keys_and_parameters():
    assert list(fx.EFFECTS) == ["temperature_lag", "second_mechanism", "grain_growth", "trapped_gas", "anisotropy",
                                "thermal_expansion"]
    keys = [p.config_key for e in fx.EFFECTS.values() for p in e.parameters.values()]
    assert len(set(keys)) == len(keys) and all(keys)
    for e in fx.EFFECTS.values():
        assert e.summary and "unit" in e.summary.lower() or "units" in e.summary.lower(), e.name
        for n, p in e.parameters.items():
            assert mdl.PARAMETERS[n] is p and p.unit and p.bounds[0] <= p.default <= p.bounds[1], n
            assert all(p.bounds[0] <= s <= p.bounds[1] for s in p.starts), n
    assert set(NON_NULL) == {n for e in fx.EFFECTS.values() for n in e.parameters}
    with pytest.raises(ValueError):
        fx.register(fx.Effect("dup", {"tau": fx.EFFECTS["temperature_lag"].parameters["tau"]}))


def test_every_effect_at_its_null_values_is_the_base_model_exactly():
    m = master().arrays()
    t, T = grid()
    base = mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB), T_REF, with_strains=True)
    allnull = {n: p.default for e in fx.EFFECTS.values() for n, p in e.parameters.items()}
    o = mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB, **allnull), T_REF, with_strains=True)
    for k in ("relative_density", "strain_axial", "strain_radial", "theta"):
        np.testing.assert_array_equal(np.asarray(o[k]), np.asarray(base[k]))
    # and each one switched on changes what is observed
    for e in fx.EFFECTS.values():
        vals = {n: NON_NULL[n] for n in e.parameters}
        o = mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB, **vals), T_REF, with_strains=True)
        key = "strain_axial" if e.needs_strains else "relative_density"
        assert np.max(np.abs(np.asarray(o[key]) - np.asarray(base[key]))) > 1e-3, e.name


def _gas_factor(rho, rc, gap, width=fx.GAS_CLOSURE_WIDTH):
    """Independent numpy statement of the trapped-gas factor: 1/f = 1 + H (1/f_B - 1), f_B = 1 -
    x(rho)/x(rho_inf) capped at 0, x = rho/(1 - rho), H the C1 smoothstep from rc - width/2 to
    rc + width/2."""
    s = min(max((rho - rc) / width + 0.5, 0.0), 1.0)
    h = s * s * (3 - 2 * s)
    x = lambda r: r / (1 - r)
    f_b = 1.0 - min(x(rho) / x(rc + gap), 1.0)
    return 1.0 if h == 0 else f_b / (f_b + h * (1 - f_b))


def _fine(effects, m, n=200001):
    """Independent reference: Heun on the analytic schedule, numpy only."""
    t = np.linspace(0, SCHED.duration_s, n)
    T = np.asarray(SCHED.temperature(t))
    slope = np.where(t < 3300.0, 10.0 / 60.0, 0.0)
    Ts = T - effects.get("tau", 0.0) * slope
    arr = lambda Q: np.exp(-Q / R_GAS * (1 / Ts - 1 / T_REF))
    rate = np.exp(LOGD) * T_REF / Ts * arr(QB)
    if "delta2_ratio" in effects:
        rate *= 1 + effects["delta2_ratio"] * arr(effects["Q_2"] - QB)
    if "k_g_ref" in effects:
        kg = effects["k_g_ref"] * arr(effects["Q_g"])
        s = np.concatenate([[0], np.cumsum(0.5 * (kg[1:] + kg[:-1]) * np.diff(t))])
        rate *= (1 + s) ** (-4 / 3)
    rho_of = lambda th: np.interp(np.log(max(th, 1e-300)), m.log_theta, m.relative_density, left=0.64)
    gas = (lambda th: _gas_factor(rho_of(th), effects["rho_closure"], effects["rho_inf_gap"])) \
        if "rho_closure" in effects else (lambda th: 1.0)
    th = np.zeros(n)
    h = t[1] - t[0]
    for i in range(n - 1) if "rho_closure" in effects else ():
        k1 = rate[i] * gas(th[i])
        th[i + 1] = th[i] + 0.5 * h * (k1 + rate[i + 1] * gas(th[i] + h * k1))
    if "rho_closure" not in effects:
        th = np.concatenate([[0], np.cumsum(0.5 * (rate[1:] + rate[:-1]) * h)])
    return t, th


@pytest.mark.parametrize("names", [("tau",), ("delta2_ratio", "Q_2"), ("k_g_ref", "Q_g"), ("rho_closure", "rho_inf_gap")])
def test_effective_theta_matches_an_independent_fine_integration(names):
    m = master()
    vals = {n: NON_NULL[n] for n in names}
    # the measured grid has a point at the ramp->hold corner (3300 s): T is linear between samples
    t = np.unique(np.concatenate([np.linspace(0, 3300, 45), np.linspace(3300, SCHED.duration_s, 36)]))
    T = np.asarray(SCHED.temperature(t))
    p = mdl.full_params(dict(log_delta_ref=LOGD, Q_b=QB, **vals))
    th = np.asarray(mdl.effective_theta(m.arrays(), t, T, p, T_REF, fx.active(p)))
    tf, thf = _fine(vals, m, 20001 if "rho_closure" in names else 200001)
    ref = np.interp(t, tf, thf)
    np.testing.assert_allclose(th[1:], ref[1:], rtol=2e-3)


def test_trapped_gas_stops_densification_at_rho_inf():
    m = master().arrays()
    t = np.linspace(0, 40000, 200)
    T = np.full_like(t, T_REF)
    o = mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB, rho_closure=0.76, rho_inf_gap=0.04), T_REF)
    rho = np.asarray(o["relative_density"])
    assert rho.max() <= 0.80 + 1e-9 and rho[-1] > 0.799
    assert np.all(np.diff(rho) >= -1e-12)


def test_trapped_gas_factor_is_the_affine_rate_response_to_boyle_pressure():
    """The factor is 1 - p_gas(rho)/Sigma_s with the engine's own law (jaxsinter.core.gas.pressure)
    and p_c/Sigma_s = x(rho_c)/x(rho_inf): 1 below the closure width, the drop to 1 - p_c/Sigma_s
    just above rho_c (not continuous at 1 like a linear ramp), 0 at and above rho_inf."""
    from jaxsinter.core import gas

    rc, gap, w = 0.76, 0.02, fx.GAS_CLOSURE_WIDTH
    sigma = 3.6e5  # Pa, any value: only p_c/Sigma_s enters
    x = lambda r: r / (1 - r)
    p_c = sigma * x(rc) / x(rc + gap)
    f = lambda r: float(fx.EFFECTS["trapped_gas"].rate_factor(dict(rho_closure=rc, rho_inf_gap=gap), 1323.0, None,
                                                               r, 1323.0))
    for r in (0.60, rc - w / 2):
        assert f(r) == 1.0
    for r in np.linspace(rc + w / 2, rc + gap, 7):
        assert f(r) == pytest.approx(1.0 - float(gas.pressure(r, rc, p_c)) / sigma, abs=1e-12)
    assert f(rc + w / 2) < 0.2  # the drop at closure: 1 - x(rc + w/2)/x(rc + gap) = 0.13
    assert f(rc + gap) == pytest.approx(0.0, abs=1e-12) and f(0.9) == 0.0
    # spread over the closure width only, monotone through it, and crossing it takes the time of
    # the sharp drop at rc (the mean of 1/f over the width is that of the step, to O(width))
    r = np.linspace(rc - w / 2, rc + w / 2, 2001)
    fs = np.array([f(v) for v in r])
    assert np.all(np.diff(fs) <= 1e-15)
    sharp = np.where(r > rc, 1.0 - np.asarray(gas.pressure(r, rc, p_c)) / sigma, 1.0)
    assert np.mean(1 / fs) == pytest.approx(np.mean(1 / sharp), rel=0.02)


def test_anisotropy_conserves_volume_and_skips_without_strains():
    m = master().arrays()
    t, T = grid()
    b = mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB), T_REF, with_strains=True)
    a = mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB, beta=0.2), T_REF, with_strains=True)
    np.testing.assert_allclose(np.asarray(a["strain_axial"] + 2 * a["strain_radial"]),
                               np.asarray(b["strain_axial"] + 2 * b["strain_radial"]), atol=1e-15)
    np.testing.assert_array_equal(np.asarray(a["relative_density"]), np.asarray(b["relative_density"]))
    used, skipped = applicable(list(fx.EFFECTS.values()), use_strains=False)
    assert "anisotropy" in skipped and "anisotropy" not in [e.name for e in used]
    assert [e.name for e in applicable(list(fx.EFFECTS.values()), True)[0]] == list(fx.EFFECTS)


def test_config_keys_come_from_the_effects():
    cfg = {"model": {"fit": ["log_delta_ref", "Q_b", "tau"]}, "initial": {"Q_g_J_per_mol": 150e3}}
    v = cal.initial_values(cfg)
    assert v["tau"] == 0.0 and v["Q_g"] == 150e3 and v["k_g_ref"] == 0.0
    assert "rho_closure" not in v
    assert {p.config_key for e in fx.EFFECTS.values() for p in e.parameters.values()} <= cal.CONFIG_SECTIONS["initial"]


def test_physical_ranges_come_from_the_registry():
    """quality flags a value outside the Parameter's physical range of its effect (no second list)."""
    from fitting import quality

    for name, p in mdl.PARAMETERS.items():
        assert quality.physical_range(name) == tuple(p.physical_range)
    lo, hi = fx.EFFECTS["grain_growth"].parameters["k_g_ref"].physical_range
    assert lo == 0.0 and quality.unphysical(dict(k_g_ref=-1e-5), ["k_g_ref"])  # not in any hand-kept list
    assert not quality.unphysical(dict(k_g_ref=1e-5), ["k_g_ref"])
    flag = quality.unphysical(dict(tau=-5.0), ["tau"])[0]
    assert fx.EFFECTS["temperature_lag"].parameters["tau"].unphysical_reason in flag
