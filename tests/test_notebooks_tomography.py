"""Execute notebooks/tomography.ipynb with nbclient and check its numbers."""
import re

import pytest

from helpers import execute_notebook


@pytest.mark.slow
def test_tomography_notebook_executes():
    text, n_png = execute_notebook("tomography.ipynb")
    assert n_png >= 4
    diff = float(re.search(r"max \|rho_img - rho_dem\| = ([0-9.]+)", text).group(1))
    assert diff <= 0.005, diff
    p = float(re.search(r"KS p-value = ([0-9.]+)", text).group(1))
    assert p > 0.05, p
    assert "flagged (rearranging) particles" in text
