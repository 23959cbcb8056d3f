"""Execute notebooks/discrepancy.ipynb with nbclient and check its numbers."""
import json
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
NB = ROOT / "notebooks" / "discrepancy.ipynb"


@pytest.mark.slow
def test_discrepancy_notebook_names_grain_growth_and_closes_the_gap():
    import nbclient
    import nbformat

    nb = nbformat.read(NB, as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 1
    text = "".join(o.get("text", "") for o in outputs)
    res = json.loads(next(line[len("RESULT "):] for line in text.splitlines() if line.startswith("RESULT ")))
    assert res["verdict"] == "missing effect named" and res["named"] == ["grain_growth"]
    assert res["gap_after"] <= 0.003 and res["gap_before"] > 2 * res["gap_after"]
    assert "[1/4] base fit" in text
