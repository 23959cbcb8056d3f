"""Outputs a user can trust on measured curves, and warnings where they cannot (issue 17).

Fast tests on synthetic curves made from a known, analytic master curve at alumina's scale
(Theta 1e-35 - 1e-29 m^6/J, 5/10/20 K/min ramps from 1273 K) plus Gaussian noise - no engine
run; the data generator and the fitter share the analytic master curve on purpose, since
these tests check the statistics and the flags, not the engine. Plus the bundled alumina data
(data_reference/alumina_constant_heating_rate/) and the 64-bit check.
"""
import json
import os
import pathlib
import subprocess
import sys
import warnings

import numpy as np
import pytest

from fitting import calibrate as cal
from fitting import model as mdl
from fitting import predict as prd
from fitting import quality
from fitting.measured import MeasuredRun, read_sample

ROOT = pathlib.Path(__file__).resolve().parent.parent
ALUMINA = ROOT / "data_reference" / "alumina_constant_heating_rate"
T_REF = 1650.0
TRUTH = dict(log_delta_ref=float(np.log(1.1e-32)), Q_b=475e3)
THETA_C = 2e-29  # the 5 K/min ramp ends near density 0.9, like the alumina data
NAMES = ("log_delta_ref", "Q_b")


def analytic_master(lt_end=np.log(1e-27), n=400):
    lt = np.linspace(np.log(1e-36), lt_end, n)
    rho = 0.587 + 0.41 * (1 - np.exp(-((np.exp(lt) / THETA_C) ** (1 / 3))))
    ax = -np.log(rho / 0.587) / 3
    return mdl.MasterCurve(lt, rho, ax, ax, 0.587, {"kind": "analytic"})


def ramps(master, params, sigma, stated, seed=0, n=22, T_end=1773.0, rates=(5.0, 10.0, 20.0)):
    rng = np.random.default_rng(seed)
    out = []
    for rate in rates:
        T = np.linspace(1273.15, T_end, n)
        t = (T - T[0]) / (rate / 60.0)
        rho = np.asarray(mdl.observe(master.arrays(), t, T, params, T_REF)["relative_density"])
        out.append(MeasuredRun(f"{rate:g}cpm", t, T, rho + rng.normal(0.0, sigma, n), density_uncertainty=stated))
    return out


def _lack_of_fit_warnings(record):
    return [str(w.message) for w in record if quality.LACK_OF_FIT in str(w.message)]


@pytest.fixture(scope="module")
def master():
    return analytic_master()


@pytest.fixture(scope="module")
def noisy_runs(master):
    return ramps(master, TRUTH, sigma=0.003, stated=0.003, seed=1)


def _calibrate(runs, master, names=NAMES, initial=None):
    """One start (Levenberg-Marquardt only) from a guess off the truth: these tests are about the
    statistics of the optimum, not about finding it (tests/test_fitting_model.py does that)."""
    init = initial or dict(log_delta_ref=TRUTH["log_delta_ref"] + 0.3, Q_b=0.95 * TRUTH["Q_b"])
    return cal.calibrate(runs, [master], names, init, {}, T_REF, seeds=[0], adam_steps=0,
                         starts=[cal.to_internal(init, names)])


# --------------------------------------------------------------------------------------------
# item 3: lack of fit against the stated noise
# --------------------------------------------------------------------------------------------
def test_fit_at_the_noise_level_gives_chi2_near_one_and_no_warning(master, noisy_runs):
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        res = _calibrate(noisy_runs, master)
    s = res.summary()
    lof = s["lack_of_fit"]
    # 64 dof: chi^2_red has a standard deviation of 0.18
    assert 0.5 < lof["chi2_reduced"] < 1.6, lof
    assert not lof["poor_fit"] and not _lack_of_fit_warnings(rec)
    assert not any(quality.LACK_OF_FIT in w for w in s["warnings"])
    assert s["standard_errors_note"] != quality.MODEL_ERROR_NOTE
    assert abs(res.fit.values["Q_b"] - TRUTH["Q_b"]) < 3 * res.fit.se["Q_b"]


def test_misfit_ten_times_the_stated_noise_raises_the_lack_of_fit_warning(master, noisy_runs):
    runs = [MeasuredRun(r.name, r.time_s, r.temperature_K, r.relative_density, density_uncertainty=0.0003)
            for r in noisy_runs]
    with pytest.warns(UserWarning, match="the model does not describe these data; run `fitting discover`"):
        res = _calibrate(runs, master)
    s = res.summary()
    assert s["lack_of_fit"]["poor_fit"] and 50 < s["lack_of_fit"]["chi2_reduced"] < 200, s["lack_of_fit"]
    assert any(quality.LACK_OF_FIT in w for w in s["warnings"])
    assert s["standard_errors_note"] == quality.MODEL_ERROR_NOTE
    # the weights do not move the estimate (one stated sigma for every run)
    ref = _calibrate(noisy_runs, master)
    assert res.fit.values["Q_b"] == pytest.approx(ref.fit.values["Q_b"], rel=1e-6)


def test_negative_lag_is_flagged_unphysical(master):
    runs = ramps(master, dict(TRUTH, tau=-200.0), sigma=0.001, stated=0.001, seed=2)
    with pytest.warns(UserWarning, match="tau = .* is unphysical"):
        res = _calibrate(runs, master, NAMES + ("tau",), dict(TRUTH, tau=0.0))
    assert res.fit.values["tau"] < -100.0
    assert any(f.startswith("tau = ") for f in res.summary()["unphysical"])
    assert quality.unphysical(dict(alpha=-1e-5), ["alpha"]) and not quality.unphysical(dict(alpha=1e-5), ["alpha"])


# --------------------------------------------------------------------------------------------
# item 2: beyond the simulated master curve
# --------------------------------------------------------------------------------------------
def test_prediction_beyond_the_master_curve_is_flagged_and_below_one(master):
    short = analytic_master(lt_end=np.log(1e-29))  # ends near density 0.81
    runs = ramps(master, TRUTH, sigma=0.0, stated=None, T_end=1950.0)
    with pytest.warns(UserWarning, match="predicted points beyond the end of the simulated master curve"):
        pred = prd.predict_runs(runs, [short], TRUTH, T_REF, n_draws=0)
    ext = pred.summary()["beyond_master_curve"]
    assert all(v["n_beyond"] > 0 for v in ext.values()), ext
    theta = np.asarray(mdl.observe(short.arrays(), runs[0].time_s, runs[0].temperature_K, TRUTH, T_REF)["theta"])
    assert ext[runs[0].name]["n_beyond"] == int(np.sum(theta > np.exp(short.log_theta[-1])))
    for p in pred.predicted:
        assert np.all(p < 1.0)
    # where the old linear extension in ln Theta went past full density
    lin = np.asarray(mdl._extrapolated(np.log(theta[theta > 0]), short.log_theta, short.relative_density, 0.587))
    assert lin.max() > 1.0


def test_fit_points_beyond_the_master_curve_are_flagged(master):
    short = analytic_master(lt_end=np.log(1e-29))
    runs = ramps(master, TRUTH, sigma=0.002, stated=0.002, T_end=1950.0)
    with pytest.warns(UserWarning, match="fit points beyond the end of the simulated master curve"):
        f = cal.fit_master(runs, short, NAMES, TRUTH, {}, T_REF, adam_steps=0)
    assert all(v["n_beyond"] > 0 for v in f.quality["extrapolation"].values())


def _write_sample(tmp_path, runs):
    for r in runs:
        (tmp_path / f"{r.name}.csv").write_text("time_s,temperature_K,relative_density\n" + "\n".join(
            f"{a:.17g},{b:.17g},{c:.17g}" for a, b, c in zip(r.time_s, r.temperature_K, r.relative_density)))
    (tmp_path / "s.json").write_text(json.dumps(dict(
        sample="s", size_distribution={}, initial_relative_density=0.587, density_uncertainty=0.002,
        runs=[dict(name=r.name, csv=f"{r.name}.csv") for r in runs])))
    (tmp_path / "c.toml").write_text('[data]\nsample = "s.json"\n[model]\nT_ref_K = 1650.0\n'
                                     '[initial]\ndelta_ref_m6_per_J_s = 2e-32\nQ_b_kJ_per_mol = 450.0\n'
                                     '[simulation]\nseeds = [1]\nstop_density = 0.9\ncache_dir = "none"\n'
                                     '[fit]\nadam_steps = 60\n')
    return tmp_path / "c.toml"


def test_calibration_extends_the_master_curves_then_excludes_and_reports_what_is_beyond(master, tmp_path,
                                                                                     monkeypatch):
    """The engine is replaced by the analytic master curve cut 0.1 below the requested stop
    density, so that no stop density covers the data: the calibration must extend the runs
    (increasing stop densities up to the cap), then drop the points beyond and say so."""
    stops = []

    def fake(meta, seeds, st, log=None):
        stops.append(st.stop_density)
        k = int(np.searchsorted(master.relative_density, st.stop_density - 0.1)) + 1
        return [mdl.MasterCurve(master.log_theta[:k], master.relative_density[:k], master.strain_axial[:k],
                                master.strain_radial[:k], 0.587, {})]

    monkeypatch.setattr(mdl, "simulate_master_curves", fake)
    runs = ramps(master, TRUTH, sigma=0.001, stated=0.002)
    rho_max = max(r.relative_density.max() for r in runs)
    res = cal.run_calibration(str(_write_sample(tmp_path, runs)), log=None)
    d = cal.result_json(res)
    assert stops[0] == pytest.approx(rho_max + 0.04)  # the config's 0.9 does not cover the data
    assert len(stops) >= 2 and all(np.diff(stops) > 0) and stops[-1] == cal.STOP_DENSITY_MAX, stops
    excl = d["excluded_beyond_master_curve"]
    assert excl and all(n > 0 for n in excl.values()), excl
    assert all(v["n_beyond"] == 0 for v in d["extrapolation"].values()), d["extrapolation"]
    assert d["engine"]["stop_density"] == cal.STOP_DENSITY_MAX
    assert any("excluded beyond the simulated master curve" in w for w in d["warnings"]), d["warnings"]


# --------------------------------------------------------------------------------------------
# item 7: the figure's axes follow the data
# --------------------------------------------------------------------------------------------
def test_calibration_figure_theta_axis_follows_alumina_data(master, noisy_runs):
    import matplotlib

    matplotlib.use("Agg")
    from fitting import plots

    res = _calibrate(noisy_runs, master)
    fig = plots.plot_calibration(res)
    lo, hi = fig.axes[1].get_xlim()
    th = np.concatenate([np.asarray(mdl.observe(master.arrays(), r.time_s, r.temperature_K, res.fit.values,
                                                T_REF)["theta"])[1:] for r in noisy_runs])
    assert th.max() < 1e-28  # alumina's scale, far below copper's 1e-26
    assert th.min() / 10 < lo <= th.min() and th.max() <= hi < 10 * th.max(), (lo, hi, th.min(), th.max())
    matplotlib.pyplot.close(fig)


# --------------------------------------------------------------------------------------------
# item 6: 64-bit physics without the test suite's x64 switch
# --------------------------------------------------------------------------------------------
def test_delta_b_is_float64_without_x64_set_by_the_caller():
    """Delta_b of Cu at 1323 K is 2.4e-28 m^6/J/s; in float32 Omega delta_b D_0b = 6e-44 is
    subnormal and the product underflows (0.0 before the library enabled x64 itself). Importing
    the library must give the float64 value (``fitting`` imports ``jaxsinter`` first)."""
    code = ("from jaxsinter.core import params as p; c = p.COPPER; "
            "print(repr(float(p.delta_b(1323.0, c.delta_D0b, c.Q_b, c.omega))))")
    env = {k: v for k, v in os.environ.items() if not k.startswith("JAX_")}
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    from jaxsinter.core.params import COPPER, K_BOLTZMANN, R_GAS

    T = 1323.0
    ref = COPPER.omega * COPPER.delta_D0b * np.exp(-COPPER.Q_b / (R_GAS * T)) / (K_BOLTZMANN * T)
    val = float(out.stdout.strip().splitlines()[-1])
    assert val > 0 and val == pytest.approx(ref, rel=1e-12), (val, ref)


# --------------------------------------------------------------------------------------------
# the bundled alumina curves
# --------------------------------------------------------------------------------------------
def test_bundled_alumina_reads_and_is_what_fitting_import_makes_of_the_source(tmp_path):
    s = read_sample(ALUMINA / "alumina.json")
    assert [r.name for r in s.runs] == ["5cpm", "10cpm", "20cpm"]
    assert s.meta["initial_relative_density"] == 0.587 and "n_particles" not in s.meta
    for r in s.runs:
        assert r.density_uncertainty == 0.003 and r.schedule_check["max_abs_K"] < 0.01
        assert 1273.0 < r.temperature_K[0] and r.temperature_K[-1] < 1800.0
    from fitting.importer import import_dilatometry

    src = [ALUMINA / "source" / f"alumina_{k}cpm.csv" for k in ("05", "10", "20")]
    meta = import_dilatometry(src, [5, 10, 20], "C", tmp_path, "alumina", run_names=["5cpm", "10cpm", "20cpm"],
                              start_temperature=1000.0, rho0=0.587, material="Al2O3", density_uncertainty=0.003,
                              size_distribution=s.meta["size_distribution"], log=None)
    assert meta == json.loads((ALUMINA / "alumina.json").read_text())
    for r in meta["runs"]:
        assert (tmp_path / r["csv"]).read_text() == (ALUMINA / r["csv"]).read_text()
    cfg = cal.load_config(ALUMINA / "calibrate.toml")
    st = cal.engine_settings(cfg)
    assert st.options.neck_bending and st.n_particles <= 150 and "T_ref_K" not in cfg["model"]
