"""Execute notebooks/tomography.ipynb with nbclient and check its numbers."""
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
NB = ROOT / "notebooks" / "tomography.ipynb"


@pytest.mark.slow
def test_tomography_notebook_executes(tmp_path):
    import nbclient
    import nbformat

    nb = nbformat.read(NB, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 4
    text = "".join(o.get("text", "") for o in outputs)
    diff = float(re.search(r"max \|rho_img - rho_dem\| = ([0-9.]+)", text).group(1))
    assert diff <= 0.005, diff
    p = float(re.search(r"KS p-value = ([0-9.]+)", text).group(1))
    assert p > 0.05, p
    assert "flagged (rearranging) particles" in text
