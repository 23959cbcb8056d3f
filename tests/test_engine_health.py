"""Runs that cannot go on stop with an error that says why: stalled steps, unconverged solves,
non-finite states; and every step records what set it."""
from pathlib import Path

import numpy as np
import pytest

from jaxsinter.core import params as P
from jaxsinter.core.engine import StepOptions
from jaxsinter.errors import SolverError, StallError
from jaxsinter.io.packing_file import load_packing
from jaxsinter.run.health import StallCheck
from jaxsinter.core.schedule import isothermal
from jaxsinter.run.control import CellControl, StopCondition
from jaxsinter.run.simulate import simulate


T_AL = 1773.0
# a sub-micron lognormal alumina powder (tests/data/README.md): with pure Parhami-McMeeking
# contacts a loosely bonded particle rolls against the regularising drag and holds the step
ALUMINA = Path(__file__).parent / "data" / "alumina_lognormal_n120.h5"


@pytest.fixture(scope="module")
def alumina():
    return load_packing(ALUMINA), P.params_from_materials([P.ALUMINA], T_ref_K=T_AL, eta=0.01)


def _run(pk, pr, opts, steps, check=StallCheck(window_steps=100)):
    return simulate(pk, pr, isothermal(T_AL, 1e12), CellControl.free(),
                    StopCondition(density=0.95, max_steps=steps), opts, stall=check)


def test_pure_pm_contacts_stall_and_the_error_names_the_holding_pairs(alumina):
    """Neck moments off: the limiting pairs move ~200x faster than their necks grow (measured
    median 210-290 over the first 600 steps); the run stops within its first 150 steps with a
    StallError that names pairs and their particles. The same run with ``gaps_close_freely``
    does not stall: the gap of a particle rolling against the regularising drag no longer holds
    the step (measured: 642 steps, density 0.587 -> 0.608, no stall)."""
    pk, pr = alumina
    with pytest.raises(StallError) as err:
        _run(pk, pr, StepOptions(neck_bending=False, chunk_steps=50), 150)
    msg = str(err.value)
    assert "stalled" in msg and "neck_bending" in msg
    pairs = [tuple(int(x) for x in m.split(")")[0].split(", ")) for m in msg.split("gap (")[1:] + msg.split("neck (")[1:]]
    assert pairs and all(0 <= a < pk.n and 0 <= b < pk.n and a != b for a, b in pairs), msg
    res = _run(pk, pr, StepOptions(neck_bending=False, gaps_close_freely=True, chunk_steps=50), 150)
    rho = res.observables["relative_density"]
    assert res.n_steps >= 150 and rho[-1] - rho[0] > 0.005, (res.n_steps, rho[[0, -1]])


@pytest.mark.slow
def test_default_run_of_the_alumina_powder_reaches_095_without_a_stall(alumina):
    """Issue 16's must-show: the realisation that stalled at the former defaults (0.587 -> 0.593
    in 14 min) reaches 0.95 at today's defaults under the stall check, in no more steps than the
    5 989 that neck moments alone needed (measured: 5 012 with the packing-radius step floor)."""
    pk, pr = alumina
    res = _run(pk, pr, StepOptions(), 20_000)
    assert res.observables["relative_density"][-1] >= 0.95 - 1e-6
    assert res.n_steps <= 5_989, res.n_steps


@pytest.mark.slow
def test_default_neck_moments_do_not_stall_the_same_powder(alumina):
    """The same packing at the defaults (neck moments on) runs its 300 steps under the same check
    and densifies; the steps are set by necks growing at their own pace (median excess < 3)."""
    pk, pr = alumina
    res = _run(pk, pr, StepOptions(chunk_steps=100), 300)
    o = res.observables
    # max_steps is checked between chunks: after a neighbour-list rebuild inside a chunk the run
    # ends within one chunk past it (measured 351)
    assert 300 <= res.n_steps < 300 + 100
    assert o["relative_density"][-1] > pk.relative_density + 0.01
    assert np.nanmedian(o["limit_excess"][:-1]) < 3.0
    shares = res.step_limits()
    assert abs(sum(shares.values()) - 1.0) < 1e-12
    assert max(shares, key=shares.get)[0] in ("neck", "gap")


@pytest.mark.slow
def test_cg_reaching_maxiter_stops_the_run(alumina):
    pk, pr = alumina
    with pytest.raises(SolverError, match="cg_maxiter = 3"):
        _run(pk, pr, StepOptions(cg_maxiter=3, chunk_steps=5), 10)


def test_non_finite_state_stops_the_run(alumina):
    pk, pr = alumina
    bad = pr._replace(pair=pr.pair._replace(log_delta_ref=pr.pair.log_delta_ref * np.nan))
    with pytest.raises(SolverError, match="not finite"):
        _run(pk, bad, StepOptions(neck_bending=False, chunk_steps=50), 50)  # the stall test's compiled chunk
