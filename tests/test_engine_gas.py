"""Trapped gas in the engine (jaxsinter.core.gas, docs/physics.md "Trapped gas in the engine").

What is tested (N = 40 Cu packing, isothermal 1323 K, free cell):
  * the law: p_gas is 0 below closure, p_c at closure, Boyle's law above (against p V_p = const);
  * null: gas with closure pressure 0 gives exactly the run without gas (every observable, 0
    difference): the hook is a null at its null value;
  * the limit: the sintering stress Sigma_s(rho) of the gas-free compact is measured from the
    linear response of the rate problem (volumetric strain rate per Theta at hydrostatic tension
    0 and 1e5 Pa on the same configuration; the rate is affine in the applied stress, so
    Sigma_s = -e_v(0) * 1e5 / (e_v(1e5) - e_v(0))) at the gas-free run's configurations at
    densities 0.70 and 0.72; rho_inf is where p_gas meets Sigma_s (ln Sigma_s linear in between).
    Closure at 0.70; the closure pressure is chosen (before running with gas) so that rho_inf = 0.735. With gas the
    run stops densifying: its final rate is below 1 % of the gas-free rate at the same density
    and its final density is within 0.006 of rho_inf. Why 0.006: ln p_gas rises with rho at
    1/rho + 1/(1 - rho) = 4.8 and ln Sigma_s (measured) at ~3, so a difference of 1 % between
    Sigma_s on the gas path and on the gas-free path (different microstructures at the same
    density; a 1 % rate residue) moves the crossing by 0.01 / 1.8 = 0.0056.
"""
import numpy as np
import pytest

from jaxsinter.core import gas
from jaxsinter.core.params import make_params
from jaxsinter.core.schedule import isothermal
from jaxsinter.core.size_distribution import SizeDistribution
from jaxsinter.packing.generate import generate_packing
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate, simulate_batch

PARAMS = make_params(gamma_s=1.72, log_delta_ref=np.log(1e-27), Q_b=1e5, psi_rad=np.deg2rad(146.0), eta=0.01,
                     T_ref_K=1323.0)
SCHED = isothermal(1323.0, 1e12)
RHO_C = 0.70
RHO_TARGET = 0.735
PROBE_PA = 1e5


def test_pressure_law_is_boyle():
    rc, pc = 0.8, 2e5
    rho = np.array([0.5, 0.79, 0.8, 0.85, 0.9, 0.95])
    p = np.asarray(gas.pressure(rho, rc, pc))
    assert (p[:3] == 0).all()
    pore_volume = (1 - rho[3:]) / rho[3:]  # per unit solid volume
    np.testing.assert_allclose(p[3:] * pore_volume, pc * (1 - rc) / rc, rtol=1e-12)
    assert float(gas.pressure(0.8 + 1e-9, rc, pc)) == pytest.approx(pc, rel=1e-7)


@pytest.fixture(scope="module")
def packing():
    return generate_packing(SizeDistribution.uniform(25.0, 35.0), n=40, relative_density=0.64, seed=5)


@pytest.fixture(scope="module")
def free_run(packing):
    """Gas-free run to 0.70."""
    return simulate(packing, PARAMS, SCHED, CellControl.free(), StopCondition(density=0.70))


@pytest.fixture(scope="module")
def free_runs(free_run):
    """The gas-free run to 0.70, then on to 0.72 and 0.74 from its final packings (contacts are memoryless)."""
    runs = [free_run]
    for target in (0.72, 0.74):
        runs.append(simulate(runs[-1].final_packing, PARAMS, SCHED, CellControl.free(), StopCondition(density=target)))
    return runs


def test_zero_gas_pressure_is_the_run_without_gas(packing, free_run):
    with_gas = simulate(packing, PARAMS, SCHED, CellControl(gas_closure_density=RHO_C, gas_closure_pressure_Pa=0.0),
                        StopCondition(density=0.70))
    base = free_run.observables
    assert set(with_gas.observables) == set(base)
    for k, v in base.items():
        np.testing.assert_array_equal(with_gas.observables[k], v, err_msg=k)


def sintering_stress(packings):
    """Sigma_s (Pa) of each configuration from the affine response of the volumetric rate."""
    cells = [CellControl(stress_Pa=(s,) * 3 + (0.0,) * 3) for s in (0.0, PROBE_PA)]
    runs = simulate_batch([p for p in packings for _ in cells], [PARAMS] * (2 * len(packings)),
                          [SCHED] * (2 * len(packings)), cells * len(packings),
                          StopCondition(density=0.99, max_steps=2))
    out = []
    for k in range(len(packings)):
        ev = []
        for r in runs[2 * k:2 * k + 2]:
            o = r.observables
            e = o["strain_xx"] + o["strain_yy"] + o["strain_zz"]
            ev.append((e[1] - e[0]) / (o["theta"][1] - o["theta"][0]))
        out.append(-ev[0] * PROBE_PA / (ev[1] - ev[0]))
    return np.array(out)


@pytest.mark.slow
@pytest.mark.xfail(strict=True, reason=(
    "measured: the gas run stops AT closure, not at the rho_inf of the gas-free Sigma_s(rho) (rho_end 0.7000 for "
    "rho_c 0.70, 0.7200 for rho_c 0.72, p_c 3 % below Sigma_s at closure): it densifies past closure at a few % of "
    "the free rate (0.72007 -> 0.72018 in 140 s, no contact opened), then returns to closure (0.72005 at 4000 s) "
    "as the configuration evolves at near-constant density: Sigma_s on the gas path is not the free-path "
    "Sigma_s(rho)"))
def test_gas_stops_free_sintering_at_the_balance(packing, free_runs):
    rho_grid = np.array([r.final_packing.relative_density for r in free_runs])
    sig = sintering_stress([r.final_packing for r in free_runs])
    assert (sig > 0).all() and (np.diff(sig) > 0).all()
    # p_c such that p_gas(RHO_TARGET) = Sigma_s(RHO_TARGET) (ln Sigma_s linear in rho)
    sig_target = np.exp(np.interp(RHO_TARGET, rho_grid, np.log(sig)))
    p_c = gas.closure_pressure_for_limit(RHO_TARGET, sig_target, RHO_C)
    fine = np.linspace(rho_grid[0], rho_grid[-1], 401)
    rho_inf = gas.limit_density(fine, np.exp(np.interp(fine, rho_grid, np.log(sig))), RHO_C, p_c)
    assert rho_inf == pytest.approx(RHO_TARGET, abs=1e-4)

    t_free = sum(r.observables["time_s"][-1] for r in free_runs)
    run = simulate(packing, PARAMS, SCHED, CellControl(gas_closure_density=RHO_C, gas_closure_pressure_Pa=p_c),
                   StopCondition(time_s=20.0 * t_free))
    o = run.observables
    rho_end = o["relative_density"][-1]
    # the gas-free rate at the same density (the last two segments span 0.70 - 0.74)
    fo = {k: np.concatenate([r.observables[k] + (free_runs[1].observables["time_s"][-1] if (k == "time_s" and j) else 0)
                             for j, r in enumerate(free_runs[1:])]) for k in ("time_s", "relative_density")}
    free_rate = np.interp(rho_end, fo["relative_density"], np.gradient(fo["relative_density"], fo["time_s"]))
    n = len(o["time_s"])
    tail = slice(int(0.9 * n), n)
    gas_rate = np.polyfit(o["time_s"][tail], o["relative_density"][tail], 1)[0]
    print(f"Sigma_s {sig} Pa at {rho_grid}; p_c {p_c:.4g} Pa; rho_inf {rho_inf:.4f}; rho_end {rho_end:.4f}; "
          f"rate gas/free {gas_rate / free_rate:.3g}; steps {run.n_steps}")
    print(f"max density {o['relative_density'].max():.5f} at t {o['time_s'][np.argmax(o['relative_density'])]:.0f} s "
          f"of {o['time_s'][-1]:.0f} s")
    assert rho_end > RHO_C + 0.005  # densified past closure, then stopped
    assert abs(gas_rate) < 0.01 * free_rate
    assert rho_end == pytest.approx(rho_inf, abs=0.006)
    # the balance on the gas path itself: at the final configuration the gas pressure equals the
    # sintering stress measured there (affine response: a rate residue r means p / Sigma_s = 1 - r)
    sig_end = sintering_stress([run.final_packing])[0]
    p_end = float(gas.pressure(rho_end, RHO_C, p_c))
    print(f"at the end: p_gas {p_end:.4g} Pa, Sigma_s {sig_end:.4g} Pa")
    assert p_end == pytest.approx(sig_end, rel=0.02)
