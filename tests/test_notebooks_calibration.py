"""Execute notebooks/calibration.ipynb with nbclient, at the settings of `fitting demo` (in CI its master
curves come from the cache the demo filled)."""
import pytest

from helpers import ROOT, execute_notebook


@pytest.mark.slow
def test_calibration_notebook_executes():
    if not (ROOT / "data_synthetic" / "regular.json").exists():
        pytest.fail("data_synthetic/ is missing; run data_synthetic/make_data.py")
    text, n_png = execute_notebook("calibration.ipynb")
    assert n_png >= 3
    assert "Delta_ref" in text and "RMS density error" in text
