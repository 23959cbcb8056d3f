"""Execute notebooks/discrepancy.ipynb with nbclient and check its numbers."""
import json

import pytest

from helpers import execute_notebook


@pytest.mark.slow
def test_discrepancy_notebook_names_grain_growth_and_closes_the_gap():
    text, n_png = execute_notebook("discrepancy.ipynb")
    assert n_png >= 1
    res = json.loads(next(line[len("RESULT "):] for line in text.splitlines() if line.startswith("RESULT ")))
    assert res["verdict"] == "missing effect named" and res["named"] == ["grain_growth"]
    assert res["gap_after"] <= 0.003 and res["gap_before"] > 2 * res["gap_after"]
    assert "[1/4] base fit" in text
