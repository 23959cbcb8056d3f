"""Trapped gas in the engine (jaxsinter.core.gas, docs/physics.md "Trapped gas in the engine").

What is tested (N = 40 Cu packing, isothermal 1323 K, free cell):
  * the law: p_gas is 0 below closure, p_c at closure, Boyle's law above (against p V_p = const);
  * null: gas with closure pressure 0 gives exactly the run without gas (every observable, 0
    difference): the hook is a null at its null value;
  * the limit (slow). Sigma_s, the sintering stress of a configuration, is measured from the linear
    response of the rate problem: one step from the exact engine state at hydrostatic tension 0 and
    1e5 Pa; the rate is affine in the applied stress, so Sigma_s = -e_v(0) 1e5 / (e_v(1e5) -
    e_v(0)). Closure at 0.70, p_c = 0.6 Sigma_s(rho_c), of the run's own closure state (357-400 kPa:
    the path to closure is already one realisation, and the CPU's rounding picks it). From the
    closure state, one batch runs on with gas to 3e4 s and without gas to 0.87; Sigma_s is probed on
    the gas-free path (the free-path balance p_gas = Sigma_s_free(rho) is at 0.84-0.86), at the gas
    run's chunk end nearest its maximum density and at its end. What is asserted, with the reasons:
    the maximum is past closure (> rho_c + 0.05, 25 x the data noise) and below the free-path
    balance by 0.03 (the free path is an upper bound; 0.03 is 5 x the 0.006 that a 1 % Sigma_s
    difference moves that crossing); at that chunk end Sigma_s < 0.9 of the free path's at the same
    density (the gas path's configuration is weaker), p_gas lies nearer its own configuration's
    Sigma_s than a quarter of its distance from the free path's (the balance that holds the compact
    is its own), and the rate has the sign of Sigma_s - p_gas (affine response). The path past
    closure is one realisation of a 40-particle compact, and it depends on the floating-point
    rounding (another CPU's vector instructions give another path), so what it does after the
    balance is not asserted. Measured with three vector instruction sets (one 40-particle packing,
    seed 5): (AVX-512, p_c 218 kPa) maximum 0.7801 at 23 034 s, p_gas 331 kPa against Sigma_s 325
    kPa (free path 471), rate -0.86 % of the free rate, then Sigma_s falls and the compact swells to
    0.7607 at 3e4 s; (AVX2, p_c 215 kPa) still densifying at 3e4 s, 0.7928 (971 steps), p_gas 352
    kPa against Sigma_s 364 kPa (free path 456), rate 3.2 % of the free rate; (SSE4.2 through
    XLA_FLAGS=--xla_cpu_max_isa, p_c 240 kPa) maximum 0.7745 at 20 422 s, p_gas 353 kPa against
    Sigma_s 339 kPa (free path 466), rate -0.14 %, then it swells to 0.7695.
  * the hidden data (fast): data_synthetic/hidden_engine_master_gas.json is refused when made
    with other settings, and hidden_trapped_gas/truth.json follows from it (make_hidden.gas_truth).
    Cost of the slow test: the whole file 97 s CPU on the loaded 2-core machine (wall 4 min there; three compiles
    in the slow test: the run to closure, the batch, the probe).
"""
import numpy as np
import pytest

from jaxsinter.core import gas
from jaxsinter.core.engine import StepOptions
from jaxsinter.core.params import make_params
from jaxsinter.core.schedule import isothermal
from jaxsinter.core.size_distribution import SizeDistribution
from jaxsinter.packing.generate import generate_packing
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate, simulate_batch
from jaxsinter.run.sintering_stress import sintering_stress

PARAMS = make_params(gamma_s=1.72, log_delta_ref=np.log(1e-27), Q_b=1e5, psi_rad=np.deg2rad(146.0), eta=0.01,
                     T_ref_K=1323.0)
SCHED = isothermal(1323.0, 1e12)
RHO_C = 0.70
PROBE_PA = 1e5
P_C_FRACTION = 0.6
T_END_S = 3.0e4
CHUNK_STEPS = 25  # chunk ends (where states are seen) ~250 s apart near the maximum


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


def test_zero_gas_pressure_is_the_run_without_gas(packing, free_run):
    with_gas = simulate(packing, PARAMS, SCHED, CellControl(gas_closure_density=RHO_C, gas_closure_pressure_Pa=0.0),
                        StopCondition(density=0.70))
    base = free_run.observables
    assert set(with_gas.observables) == set(base)
    for k, v in base.items():
        np.testing.assert_array_equal(with_gas.observables[k], v, err_msg=k)


def probe_stress(packing, states, keys):
    """Sigma_s (Pa) of each engine state (resumed exactly) from the affine response of the
    volumetric rate: one step at hydrostatic tension 0 and PROBE_PA (module docstring)."""
    return sintering_stress([packing] * len(states), PARAMS, SCHED, states, keys, probe_Pa=PROBE_PA)


@pytest.mark.slow
def test_gas_holds_densification_at_its_own_configurations_balance_below_the_free_paths(packing, free_run):
    # p_c from this path's own closure state: at N = 40 the path to 0.70 is itself one realisation
    sig_closure = float(probe_stress(packing, [free_run.final_state], [free_run.ever_contact_keys])[0])
    assert 3.0e5 < sig_closure < 4.5e5, sig_closure  # measured 357-400 kPa with three vector instruction sets
    p_c = P_C_FRACTION * sig_closure
    gas_cell = CellControl(gas_closure_density=RHO_C, gas_closure_pressure_Pa=p_c)
    chunk_ends = ([], [])  # (density, time, state, contact keys) of the gas (0) and gas-free (1) runs

    def keep(b, rows, state, keys):
        chunk_ends[b].append((float(rows["relative_density"][-1]), float(rows["time_s"][-1]), state, keys))

    gas_run, free = simulate_batch([packing] * 2, [PARAMS] * 2, [SCHED] * 2, [gas_cell, CellControl.free()],
                                   [StopCondition(time_s=T_END_S), StopCondition(density=0.87)],
                                   initial_states=[free_run.final_state] * 2,
                                   initial_ever_keys=[free_run.ever_contact_keys] * 2, on_chunk=keep,
                                   options=StepOptions(chunk_steps=CHUNK_STEPS))
    o, fo = gas_run.observables, free.observables
    rho, t = o["relative_density"], o["time_s"]
    k_max = int(np.argmax(rho))
    rho_max, t_max, rho_end = rho[k_max], t[k_max], rho[-1]
    # the gas run's chunk end nearest its maximum (where the rate changes sign)
    near = min(chunk_ends[0], key=lambda c: abs(c[1] - t_max))
    free_ends = chunk_ends[1][::4] + chunk_ends[1][-1:]  # every 4th (0.01 apart in density) and the last
    states = ([free_run.final_state] + [c[2] for c in free_ends] + [near[2], gas_run.final_state])
    keys = ([free_run.ever_contact_keys] + [c[3] for c in free_ends] + [near[3], gas_run.ever_contact_keys])
    sig = probe_stress(packing, states, keys)
    rho_free = np.array([free_run.observables["relative_density"][-1]] + [c[0] for c in free_ends])
    sig_free, sig_near, sig_end = sig[:-2], sig[-2], sig[-1]
    sig_free_at = lambda r: float(np.exp(np.interp(r, rho_free, np.log(sig_free))))
    fine = np.linspace(rho_free[0], rho_free[-1], 801)
    rho_inf_free = gas.limit_density(fine, np.exp(np.interp(fine, rho_free, np.log(sig_free))), RHO_C, p_c)
    p_near, p_end = float(gas.pressure(near[0], RHO_C, p_c)), float(gas.pressure(rho_end, RHO_C, p_c))
    free_rate = np.interp(near[0], fo["relative_density"], np.gradient(fo["relative_density"], fo["time_s"]))
    w = np.abs(t - near[1]) < 250.0  # the gas run's rate at that chunk end (500 s window)
    rate_near = np.polyfit(t[w], rho[w], 1)[0]
    print(f"\nSigma_s free path {np.round(sig_free / 1e3, 1)} kPa at {np.round(rho_free, 4)}; p_c {p_c:.4g} Pa "
          f"({p_c / sig_free[0]:.3f} Sigma_s(rho_c)); free-path rho_inf {rho_inf_free:.4f}; gas run: max {rho_max:.4f} "
          f"at {t_max:.0f} s, end {rho_end:.4f} at {t[-1]:.0f} s, {gas_run.n_steps} steps; chunk end at {near[1]:.0f} s, "
          f"rho {near[0]:.4f}: p_gas {p_near:.4g} Pa, Sigma_s {sig_near:.4g} Pa (free path {sig_free_at(near[0]):.4g}), "
          f"rate gas/free {rate_near / free_rate:.3g}; end: p_gas {p_end:.4g} Pa, Sigma_s {sig_end:.4g} Pa")
    assert sig_free[0] == pytest.approx(sig_closure, rel=1e-9)  # the probe is a function of the state
    # held past closure, below the free-path balance
    assert rho_max > RHO_C + 0.05
    assert rho_max < rho_inf_free - 0.03
    # by its own configuration's balance: weaker than the free path's, p_gas near it, the rate's sign
    assert sig_near < 0.9 * sig_free_at(near[0])
    assert abs(p_near - sig_near) < 0.25 * (sig_free_at(near[0]) - p_near)
    assert np.sign(rate_near) == np.sign(sig_near - p_near)


def _make_hidden():
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).resolve().parent.parent / "data_synthetic" / "make_hidden.py"
    spec = importlib.util.spec_from_file_location("make_hidden", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_hidden_gas_data_file_is_checked_and_its_truth_follows_from_it(tmp_path):
    """The hidden trapped-gas data's engine file (data_synthetic/hidden_engine_master_gas.json) is
    refused when made with other settings, and truth.json is what make_hidden.gas_truth gives from
    it: rho_inf between the engine curve's maximum and the Sigma_s(rho_c) value, the maximum
    reached within the noise (0.002) by the data's largest Theta (1.69e-23 m^6/J, measured
    0.0010 below it)."""
    import json

    mh = _make_hidden()
    d = json.loads(mh.GAS_FILE.read_text())
    curves = mh.load_masters_gas(mh.GAS_FILE)
    g = mh.gas_truth(curves, d["sigma_s_closure_Pa"], d["sigma_s_gas_path"])
    truth = json.loads((mh.HERE / "hidden_trapped_gas" / "truth.json").read_text())
    assert truth["effects"] == {"trapped_gas": {"rho_closure": mh.GAS_CLOSURE_DENSITY,
                                                "rho_inf_gap": round(g["rho_inf"] - mh.GAS_CLOSURE_DENSITY, 5)}}
    assert g["plateau_density"] < g["rho_inf"] < g["rho_inf_from_closure_sigma"]
    m = mh.gas_master(curves)
    at_data_end = np.interp(np.log(1.69e-23), m.log_theta, m.relative_density)
    assert g["plateau_density"] - 0.002 < at_data_end < g["plateau_density"]
    bad = dict(d, masters=[dict(c, info=dict(c["info"], gas_closure_pressure_Pa=1e5)) for c in d["masters"]])
    (tmp_path / "gas.json").write_text(json.dumps(bad))
    with pytest.raises(RuntimeError, match="--engine-gas"):
        mh.load_masters_gas(tmp_path / "gas.json")
