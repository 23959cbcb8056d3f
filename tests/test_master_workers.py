"""Master curves from worker processes (fitting.master_worker): a realisation's curve does not depend
on how many processes ran it or which other seeds ran beside it, and a worker's error reaches the
caller with its type and message (fast: N = 60, to density 0.645)."""
import dataclasses

import numpy as np
import pytest

from fitting import production as prod
from jaxsinter.errors import InputError

META = dict(sample="w", size_distribution=dict(kind="lognormal", quantity="diameter", median_um=35.0, sigma=0.2,
                                               truncate_um=[25.0, 50.0]),
            initial_relative_density=0.64, formers=None)
SETTINGS = prod.EngineSettings(n_particles=60, stop_density=0.645, options=prod.StepOptions(max_delta_fraction=0.1))


def test_worker_processes_give_the_curve_of_a_seed_run_alone_in_this_process(capsys):
    alone = prod.simulate_master_curves(META, [3], dataclasses.replace(SETTINGS, workers=1), log=None)[0]
    lines = []
    pooled = prod.simulate_master_curves(META, [4, 3], dataclasses.replace(SETTINGS, workers=2), log=lines.append)
    assert "2 at a time (worker processes)" in lines[0]
    bar = capsys.readouterr().err  # the progress bar over both realisations ends complete
    assert "master curves (2 realisations)" in bar and "100%" in bar and "done=2" in bar, bar[-400:]
    assert [m.info["seed"] for m in pooled] == [4, 3]
    assert alone.info["n_steps"] == pooled[1].info["n_steps"]
    # same program, same inputs, another process: bitwise (XLA's CPU code is deterministic)
    np.testing.assert_array_equal(alone.log_theta, pooled[1].log_theta)
    np.testing.assert_array_equal(alone.relative_density, pooled[1].relative_density)
    assert min(m.relative_density[-1] for m in pooled) >= SETTINGS.stop_density
    assert not np.array_equal(pooled[0].relative_density, pooled[1].relative_density)  # two packings


def test_an_error_in_a_worker_is_raised_with_its_type_field_and_value():
    bad = dict(META, initial_relative_density=1.3)
    with pytest.raises(InputError) as err:
        prod.simulate_master_curves(bad, [1, 2], dataclasses.replace(SETTINGS, workers=2), log=None)
    assert "relative_density" in err.value.field and err.value.value == pytest.approx(1.3)


def test_workers_is_read_from_the_config_and_checked():
    from fitting.calibrate import engine_settings
    from fitting.master_worker import worker_count

    assert worker_count(3, 2) == 2 and worker_count(1, 5) == 1 and 1 <= worker_count(0, 8) <= 8

    assert engine_settings({"simulation": {"workers": 3}}).workers == 3
    assert engine_settings({}).workers == 0
    with pytest.raises(InputError, match=r"\[simulation\].workers"):
        engine_settings({"simulation": {"workers": -1}})
