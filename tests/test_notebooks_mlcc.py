"""Execute notebooks/mlcc_sweep.ipynb (a small batched sweep) with nbclient."""
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
NB = ROOT / "notebooks" / "mlcc_sweep.ipynb"


@pytest.mark.slow
def test_mlcc_notebook_executes():
    import nbformat
    import nbclient
    nb = nbformat.read(NB, as_version=4)
    client = nbclient.NotebookClient(nb, timeout=600, kernel_name="python3",
                                     resources={"metadata": {"path": str(NB.parent)}})
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs)
    assert "initial discontinuity" in text and "'mean'" in text
