"""Execute notebooks/calibration.ipynb (small N) with nbclient."""
import os

import pytest

from helpers import ROOT, execute_notebook


@pytest.mark.slow
def test_calibration_notebook_executes():
    if not (ROOT / "data_synthetic" / "regular.json").exists():
        pytest.fail("data_synthetic/ is missing; run data_synthetic/make_data.py")
    os.environ.setdefault("NB_N", "80")
    text, n_png = execute_notebook("calibration.ipynb")
    assert n_png >= 3
    assert "Delta_ref" in text and "RMS density error" in text
