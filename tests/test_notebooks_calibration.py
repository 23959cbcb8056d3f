"""Execute notebooks/calibration.ipynb (small N) with nbclient."""
import os
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
NB = ROOT / "notebooks" / "calibration.ipynb"


@pytest.mark.slow
def test_calibration_notebook_executes(tmp_path):
    import nbformat
    import nbclient
    if not (ROOT / "data_synthetic" / "regular.json").exists():
        pytest.fail("data_synthetic/ is missing; run data_synthetic/make_data.py")
    nb = nbformat.read(NB, as_version=4)
    os.environ.setdefault("NB_N", "80")
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    assert sum("image/png" in o.get("data", {}) for o in outputs) >= 3
    text = "".join(o.get("text", "") for o in outputs)
    assert "Delta_ref" in text and "RMS density error" in text
