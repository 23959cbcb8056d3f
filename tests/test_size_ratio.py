"""Steps to density 0.70 do not grow with the spread of particle sizes, and stay converged.

Copper powders of one median diameter (30 µm) and one N, lognormal by number with sigma 1.0,
truncated at size ratios d_max / d_min = 2, 4, 8 (ratio 1: monodisperse), each packed by
jaxsinter.packing.generate_packing with its own seed; free sintering at 1323 K, default step
options (docs/physics.md §2.3).

Why N = 100 and sigma = 1.0 represent the step behaviour: what sets the steps is the range of
pair radii present, not the count of particles. sigma = 1.0 spreads the sizes over the whole
truncation range at this N (the ratio-8 packing's R_max / R_min is 7.4, against 4.6 for the
sigma-0.35 powder of issue 16 at the same N); N = 100 is the smallest N at which the packer
accepts the ratio-8 powder (the cell must exceed two largest pair ranges). Measured with the
explicit criterion before this change, ratio 8 took 1 880 steps against 832 monodisperse
(2.3x; notebooks/engine_checks/size_ratio_steps.py), the growth issue 16 reports at N = 400.
"""
import numpy as np
import pytest

from jaxsinter.core import params as P
from jaxsinter.core.engine import StepOptions
from jaxsinter.packing.generate import generate_packing
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate
from jaxsinter.core.size_distribution import SizeDistribution

N, MEDIAN_UM, SIGMA, T_K = 100, 30.0, 1.0, 1323.15
RATIOS = (1, 2, 4, 8)


def powder(ratio):
    if ratio == 1:
        return SizeDistribution.uniform(MEDIAN_UM, MEDIAN_UM)
    return SizeDistribution.lognormal(MEDIAN_UM, SIGMA, truncate_um=(MEDIAN_UM / ratio**0.5, MEDIAN_UM * ratio**0.5))


@pytest.fixture(scope="module")
def runs():
    pr = P.params_from_materials([P.COPPER], T_ref_K=T_K, eta=0.01)
    out = {}
    for ratio in RATIOS:
        pk = generate_packing(powder(ratio), n=N, relative_density=0.62, seed=ratio)
        run = lambda opts: simulate(pk, pr, isothermal(T_K, 1e9), CellControl.free(),  # noqa: E731
                                    StopCondition(density=0.70), opts)
        out[ratio] = pk, run(StepOptions()), run(StepOptions(max_delta_fraction=StepOptions().max_delta_fraction / 2))
    return out


@pytest.mark.slow
def test_steps_to_070_within_twice_the_monodisperse_count(runs):
    pk8 = runs[8][0]
    assert pk8.radii_m.max() / pk8.radii_m.min() > 6  # the ratio-8 powder spans its range
    steps = {r: runs[r][1].n_steps for r in RATIOS}
    for r in RATIOS:
        assert runs[r][1].observables["relative_density"][-1] >= 0.70
    assert max(steps.values()) <= 2 * steps[1], steps


@pytest.mark.slow
@pytest.mark.parametrize("ratio", RATIOS)
def test_halving_the_step_moves_the_density_by_less_than_0001(runs, ratio):
    _, base, fine = runs[ratio]
    t = base.observables["time_s"]
    t = t[t <= fine.observables["time_s"][-1]]
    assert t.size > 0.9 * base.observables["time_s"].size
    d = np.abs(base.at_times(t) - fine.at_times(t))
    assert d.max() < 1e-3, (ratio, d.max())
