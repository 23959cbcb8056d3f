"""General calibration path: Jacobian from forward-mode tangents through the engine (tiny packing)."""
import numpy as np
import pytest

from fitting import calibrate as cal
from fitting.measured import MeasuredRun
from jaxsinter.engine import StepOptions
from jaxsinter.packing import generate_packing
from jaxsinter.params import COPPER, make_params
from jaxsinter.schedule import isothermal
from jaxsinter.size_distribution import SizeDistribution

T_REF = 1323.0
LOGD = float(np.log(6e-27))
OPTS = StepOptions(chunk_steps=100)


@pytest.fixture(scope="module")
def tiny():
    pk = generate_packing(SizeDistribution.uniform(25.0, 35.0), n=40, relative_density=0.64, seed=5)
    # a short isothermal run below T_ref (so that Q_b matters too). Short on purpose: the engine's
    # forward tangents turn NaN after ~270 steps on this packing (reported to the engine's owner).
    sched = isothermal(1290.0, 12.0)
    t = np.linspace(0.0, sched.duration_s, 12)
    T = np.asarray(sched.temperature(t))
    run = MeasuredRun("tiny", t, T, np.full(t.size, 0.64))  # densities replaced below
    return pk, run


def params(logd=LOGD, eta=0.01):
    return make_params(gamma_s=COPPER.gamma_s, log_delta_ref=logd, Q_b=COPPER.Q_b,
                       psi_rad=np.deg2rad(COPPER.psi_deg), eta=eta, T_ref_K=T_REF)


@pytest.mark.slow
def test_engine_jacobian_matches_central_differences_and_theta_surrogate(tiny):
    pk, run = tiny
    names = ("log_delta_ref", "Q_b", "eta")
    r0, J, res = cal.engine_residuals_and_jacobian(pk, [run], params(), names, OPTS)
    rho0 = r0 + run.relative_density
    assert np.all(np.isfinite(J)), J
    assert rho0[-1] - rho0[0] > 0.005  # the tiny packing densifies
    steps = {"log_delta_ref": 0.02, "Q_b": 0.02, "eta": 0.2}  # internal units
    for i, n in enumerate(names):
        h = steps[n]
        plus = dict(log_delta_ref=LOGD, eta=0.01, Q_b=COPPER.Q_b)
        minus = dict(plus)
        plus[n] += h * cal.ENGINE_SCALES[n]
        minus[n] -= h * cal.ENGINE_SCALES[n]
        ps = [make_params(gamma_s=COPPER.gamma_s, log_delta_ref=d["log_delta_ref"], Q_b=d["Q_b"],
                          psi_rad=np.deg2rad(COPPER.psi_deg), eta=d["eta"], T_ref_K=T_REF) for d in (plus, minus)]
        rp, _, _ = cal.engine_residuals_and_jacobian(pk, [run], ps[0], names[:1], OPTS)
        rm, _, _ = cal.engine_residuals_and_jacobian(pk, [run], ps[1], names[:1], OPTS)
        fd = (rp - rm) / (2 * h)
        scale = np.max(np.abs(fd[1:]))
        assert scale > 0
        np.testing.assert_allclose(J[1:, i], fd[1:], atol=0.03 * scale, err_msg=n)
    # Theta collapse: d rho / d ln Delta_ref = Theta d rho / d Theta along the run itself
    o = res[0].observables
    th, rho = o["theta"], o["relative_density"]
    drho_dlnth = np.gradient(rho, np.log(np.maximum(th, 1e-300)))
    surrogate = np.interp(run.time_s[1:], o["time_s"], drho_dlnth)
    np.testing.assert_allclose(J[1:, 0], surrogate, atol=0.05 * np.max(np.abs(surrogate)))
    # eta breaks the collapse but has a smaller effect than Delta_ref (PHYSICS.md section 2)
    assert np.max(np.abs(J[:, 2])) < np.max(np.abs(J[:, 0]))


@pytest.mark.slow
def test_engine_gauss_newton_recovers_delta_and_eta(tiny):
    pk, run = tiny
    r0, _, _ = cal.engine_residuals_and_jacobian(pk, [run], params(LOGD, 0.02), ("log_delta_ref",), OPTS)
    meas = MeasuredRun("tiny", run.time_s, run.temperature_K, r0 + run.relative_density)
    start = params(LOGD + 0.3, 0.01)
    p, info = cal.engine_gauss_newton(pk, [meas], start, ("log_delta_ref", "eta"), max_iter=5, options=OPTS)
    assert float(p.pair.log_delta_ref[0, 0]) == pytest.approx(LOGD, abs=0.01)
    assert float(p.pair.eta[0, 0]) == pytest.approx(0.02, rel=0.2)
    assert info["loss"] < 1e-8
