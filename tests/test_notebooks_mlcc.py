"""Execute notebooks/mlcc_sweep.ipynb (a small batched sweep and the study's figure) and check its numbers."""
import re

import pytest

from helpers import ROOT, execute_notebook


@pytest.mark.slow
def test_mlcc_notebook_executes():
    from jaxsinter.mlcc import sweep
    from jaxsinter.mlcc.discontinuity import discontinuity

    text, n_png = execute_notebook("mlcc_sweep.ipynb", cwd=ROOT / "notebooks")
    assert n_png >= 1 and "'mean'" in text
    # the green discontinuity it prints is that of the sweep's film, recomputed here
    green = float(re.search(r"initial discontinuity ([0-9.]+) %", text).group(1))
    cfg = sweep.load_config(ROOT / "data_synthetic" / "mlcc_sweep.toml")
    ref = 100 * discontinuity(sweep.make_packing(sweep.build_variants(cfg, {})[0].config)).discontinuity
    assert green == pytest.approx(ref, abs=0.006), (green, ref)
    # the study table it reads back shows the committed trends: faster heating and the sub-grid
    # additive lower the mean discontinuity of the constrained film
    rows = {(c, float(r), float(a), m): float(v) for c, r, a, m, v in re.findall(
        r"(\w+)\s+([0-9.]+) K/min additive ([0-9.]+) \((\w+)\): ([0-9.]+) ±", text)}
    assert rows[("bt", 50.0, 0.0, "none")] < rows[("bt", 5.0, 0.0, "none")] / 3, rows
    assert rows[("bt", 5.0, 0.1, "neck")] < rows[("bt", 5.0, 0.0, "none")], rows
    assert rows[("free", 5.0, 0.0, "none")] < 1.0, rows
