"""Execute notebooks/mlcc_sweep.ipynb (a small batched sweep) with nbclient."""
import pytest

from helpers import ROOT, execute_notebook


@pytest.mark.slow
def test_mlcc_notebook_executes():
    text, _ = execute_notebook("mlcc_sweep.ipynb", cwd=ROOT / "notebooks")
    assert "initial discontinuity" in text and "'mean'" in text
