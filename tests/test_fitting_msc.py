"""The master-sintering-curve baseline (fitting/msc.py) on synthetic curves of known Q.

The data are made here, independently of fitting.msc and fitting.model: Theta of the base
model, int Delta_ref (T_ref/T) exp(-(Q/R)(1/T - 1/T_ref)) dt, by scipy's adaptive quadrature on
the analytic ramp, through an analytic master curve rho(Theta) that is NOT Su & Johnson's sigmoid
in two shapes: Su & Johnson's sigmoid in ln Theta (the MSC's own form: Q must come back
exactly) and a Coble-like stretched exponential (another shape, as on real data: the sigmoid's
misfit biases Q; measured 5 %). The base model's Theta is exp(Q/(R T_ref)) Delta_ref T_ref x the MSC's work of sintering, so the
collapse is exact at the true Q and the MSC must find it."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from fitting import msc
from fitting.measured import MeasuredRun

R = 8.314462618
Q_TRUE = 475e3
T_REF, DELTA_REF, THETA_C, RHO0 = 1650.0, 1.1e-32, 2e-29, 0.587


def rho_of_theta(th, shape):
    if shape == "sigmoid":
        with np.errstate(divide="ignore"):
            return RHO0 + (1.0 - RHO0) / (1.0 + np.exp(-(np.log(th) - math.log(THETA_C)) / 2.3))
    return RHO0 + 0.41 * (1.0 - np.exp(-((th / THETA_C) ** (1.0 / 3.0))))


def ramps(Q, sigma=0.0, seed=0, rates=(5.0, 10.0, 20.0), n=22, shape="sigmoid"):
    rng = np.random.default_rng(seed)
    out = []
    for rate in rates:
        T = np.linspace(1273.15, 1773.15, n)
        t = (T - T[0]) / (rate / 60.0)
        f = lambda s: DELTA_REF * (T_REF / (T[0] + rate / 60.0 * s)) * math.exp(
            -Q / R * (1.0 / (T[0] + rate / 60.0 * s) - 1.0 / T_REF))
        th = np.concatenate([[0.0], np.cumsum([quad(f, a, b, epsabs=0, epsrel=1e-10)[0]
                                               for a, b in zip(t[:-1], t[1:])])])
        out.append(MeasuredRun(f"{rate:g}cpm", t, T, rho_of_theta(th, shape) + rng.normal(0.0, sigma, n)))
    return out


def test_work_of_sintering_matches_quadrature():
    T = np.array([1300.0, 1400.0, 1550.0])
    t = np.array([0.0, 600.0, 1500.0])
    got = np.exp(msc.log_work_of_sintering(t, T, 400e3)[1:])
    ref = []
    for k in (1, 2):
        acc = 0.0
        for i in range(k):
            Tl = lambda s, i=i: T[i] + (T[i + 1] - T[i]) * (s - t[i]) / (t[i + 1] - t[i])
            acc += quad(lambda s: math.exp(-400e3 / (R * Tl(s))) / Tl(s), t[i], t[i + 1], epsrel=1e-12)[0]
        ref.append(acc)
    # trapezoid on 16 substeps of a 150 K interval: relative error ~ (h^2/12) (Q/RT^2 dT)^2 < 1e-3
    assert got == pytest.approx(ref, rel=1e-3)


def test_msc_recovers_the_activation_energy_of_noise_free_sigmoid_curves():
    runs = ramps(Q_TRUE)
    f = msc.fit_msc(runs, RHO0)
    # exact collapse and the right shape: only the quadrature (< 1e-3 in Theta) and the optimiser's
    # tolerance remain
    assert f.Q == pytest.approx(Q_TRUE, rel=2e-3), f
    assert f.b == pytest.approx(2.3, rel=1e-2) and f.rms < 1e-4
    for k, v in msc.held_out(runs, RHO0).items():
        assert v["Q_J_per_mol"] == pytest.approx(Q_TRUE, rel=5e-3) and v["rms"] < 1e-3, (k, v)


def test_msc_on_a_curve_of_another_shape_is_biased_but_close():
    """The sigmoid misfits a Coble-shaped curve (RMS ~ 0.005): Q moves by ~5 % (measured 451 vs
    475 kJ/mol); asserted within 10 %, the size of the bias that this shape mismatch allows."""
    f = msc.fit_msc(ramps(Q_TRUE, shape="coble"), RHO0)
    assert f.Q == pytest.approx(Q_TRUE, rel=0.10) and f.rms < 0.01, f


@pytest.mark.parametrize("Q", [300e3, 650e3])
def test_msc_recovers_other_activation_energies_with_noise(Q):
    got = [msc.fit_msc(ramps(Q, sigma=0.003, seed=s), RHO0).Q for s in (1, 2, 3)]
    assert np.all(np.abs(np.array(got) / Q - 1) < 0.06), got


def test_wrong_activation_energy_spreads_the_curves():
    runs = ramps(Q_TRUE)
    best = msc.fit_msc(runs, RHO0)
    x, y = msc._points(runs, 0.7 * Q_TRUE)
    assert math.sqrt(msc._fit_curve(x, y, RHO0)[2] / y.size) > 3 * best.rms
