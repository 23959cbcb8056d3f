"""Fast tests of the Theta-surrogate, observation model and optimiser on an analytic master curve."""
import numpy as np
import pytest

from fitting import calibrate as cal
from fitting import model as mdl
from jaxsinter.core.params import R_GAS
from jaxsinter.core.schedule import from_segments, isothermal

T_REF = 1323.0
LOGD = float(np.log(6e-27))
QB = 105e3
THETA_C = 2e-23


def analytic_master(n=400):
    lt = np.linspace(np.log(1e-27), np.log(1e-21), n)
    th = np.exp(lt)
    rho = 0.64 + 0.3 * (1 - np.exp(-((th / THETA_C) ** (1 / 3))))
    ax = -np.log(rho / 0.64) / 3
    return mdl.MasterCurve(lt, rho, ax, ax, 0.64, {"kind": "analytic"})


def runs_from(master, params, schedules, sigma=0.0, seed=0, n=80):
    rng = np.random.default_rng(seed)
    out = []
    for name, s in schedules.items():
        t = np.linspace(0, s.duration_s, n)
        T = np.asarray(s.temperature(t))
        o = mdl.observe(master.arrays(), t, T, params, T_REF, with_strains=True)
        rho = np.asarray(o["relative_density"]) + rng.normal(0, sigma, n)
        out.append(cal_run(name, t, T, rho, np.asarray(o["strain_axial"]), np.asarray(o["strain_radial"])))
    return out


def cal_run(name, t, T, rho, ax=None, rad=None):
    from fitting.measured import MeasuredRun
    return MeasuredRun(name, t, T, rho, ax, rad)


SCHEDS = {
    "ramp5": from_segments(773.0, [{"ramp_K_per_min": 5.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
    "ramp20": from_segments(773.0, [{"ramp_K_per_min": 20.0, "to_K": 1323.0}, {"hold_s": 3600.0}]),
    "iso": isothermal(1323.0, 3600.0),
}


def test_theta_quadrature_matches_closed_form_isothermal_and_ramp():
    t = np.linspace(0, 3600, 50)
    T = np.full_like(t, 1200.0)
    th = np.asarray(mdl.theta_on_times(t, T, LOGD, QB, T_REF))
    D = np.exp(LOGD) * T_REF / 1200.0 * np.exp(-QB / R_GAS * (1 / 1200.0 - 1 / T_REF))
    np.testing.assert_allclose(th, D * t, rtol=1e-12)
    # ramp: compare with a fine trapezoid
    s = SCHEDS["ramp5"]
    t = np.linspace(0, s.duration_s, 60)
    T = np.asarray(s.temperature(t))
    tf = np.linspace(0, s.duration_s, 400001)
    Tf = np.asarray(s.temperature(tf))
    Df = np.exp(LOGD) * T_REF / Tf * np.exp(-QB / R_GAS * (1 / Tf - 1 / T_REF))
    ref = np.concatenate([[0], np.cumsum(0.5 * (Df[1:] + Df[:-1]) * np.diff(tf))])
    # the measured column interpolates T linearly between samples: the ramp->hold corner is cut
    # inside one interval, a tiny effect
    np.testing.assert_allclose(th := np.asarray(mdl.theta_on_times(t, T, LOGD, QB, T_REF)), np.interp(t, tf, ref),
                               rtol=2e-3)


def test_surrogate_fit_recovers_parameters_from_bad_start():
    m = analytic_master()
    truth = dict(log_delta_ref=LOGD, Q_b=QB)
    runs = runs_from(m, truth, SCHEDS, sigma=0.002, seed=3)
    init = dict(log_delta_ref=LOGD - np.log(10), Q_b=0.8 * QB)
    f = cal.fit_master(runs, m, ("log_delta_ref", "Q_b"), init, {}, T_REF)
    assert abs(f.values["log_delta_ref"] - LOGD) < 2.5 * f.se["log_delta_ref"] + 1e-3
    assert abs(f.values["Q_b"] - QB) < 2.5 * f.se["Q_b"] + 1.0
    assert f.identifiability["identifiable"], f.identifiability
    assert np.sqrt(f.s2) == pytest.approx(0.002, rel=0.25)
    assert sum(s["reached_best"] for s in f.starts) >= 2


def test_isothermal_alone_flags_q_not_identifiable():
    m = analytic_master()
    runs = runs_from(m, dict(log_delta_ref=LOGD, Q_b=QB), {"iso": SCHEDS["iso"]}, sigma=0.002, seed=4)
    with pytest.warns(UserWarning, match="Q_b"):
        f = cal.fit_master(runs, m, ("log_delta_ref", "Q_b"), dict(log_delta_ref=LOGD, Q_b=0.8 * QB), {}, T_REF)
    assert not f.identifiability["identifiable"]
    assert "Q_b" in f.identifiability["not_identifiable"]
    assert f.se["Q_b"] > 0.25 * QB
    # Delta_ref at T_ref is still determined
    assert abs(f.values["log_delta_ref"] - LOGD) < 0.05


def test_isothermal_off_reference_temperature_flags_degeneracy():
    m = analytic_master()
    runs = runs_from(m, dict(log_delta_ref=LOGD, Q_b=QB), {"iso": isothermal(1250.0, 20000.0)}, sigma=0.002, seed=5)
    with pytest.warns(UserWarning):
        f = cal.fit_master(runs, m, ("log_delta_ref", "Q_b"), dict(log_delta_ref=LOGD, Q_b=0.8 * QB), {}, T_REF)
    assert not f.identifiability["identifiable"]


def test_thermal_expansion_and_lag_recovered():
    m = analytic_master()
    truth = dict(log_delta_ref=LOGD, Q_b=QB, alpha=1.7e-5, tau=60.0)
    runs = runs_from(m, truth, SCHEDS, sigma=0.0005, seed=6)
    # ignoring alpha and tau biases the fit; fitting them recovers everything
    f0 = cal.fit_master(runs, m, ("log_delta_ref", "Q_b"), dict(log_delta_ref=LOGD, Q_b=QB), {}, T_REF, warn=False)
    f = cal.fit_master(runs, m, ("log_delta_ref", "Q_b", "alpha", "tau"),
                       dict(log_delta_ref=LOGD + 0.5, Q_b=0.9 * QB, alpha=0.0, tau=0.0), {}, T_REF, strain_weight=1.0)
    assert f.s2 < 0.1 * f0.s2
    assert f.values["alpha"] == pytest.approx(1.7e-5, rel=0.05)
    assert f.values["tau"] == pytest.approx(60.0, abs=max(10.0, 3 * f.se["tau"]))
    assert f.values["Q_b"] == pytest.approx(QB, rel=0.03)


def test_alpha_and_tau_change_the_observation():
    m = analytic_master().arrays()
    s = SCHEDS["ramp5"]
    t = np.linspace(0, s.duration_s, 80)
    T = np.asarray(s.temperature(t))
    base = np.asarray(mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB), T_REF)["relative_density"])
    a = np.asarray(mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB, alpha=2e-5), T_REF)["relative_density"])
    lag = np.asarray(mdl.observe(m, t, T, dict(log_delta_ref=LOGD, Q_b=QB, tau=120.0), T_REF)["relative_density"])
    assert np.all(a[1:] < base[1:])  # expansion lowers the apparent density while hot
    np.testing.assert_allclose(a[-1], base[-1] / (1 + 2e-5 * (T[-1] - T[0])) ** 3, rtol=1e-12)
    assert np.all(lag <= base + 1e-15) and (base - lag).max() > 1e-3  # sample lags -> later densification
