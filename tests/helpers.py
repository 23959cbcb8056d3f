"""Shared test fixtures: the bundled dp3D reference data path and tiny packings (SI units)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from jaxsinter.core.engine import StepOptions
from jaxsinter.core.particles import Packing

# the engine's default step rule, which jaxsinter.mlcc.model.study_step_options relaxes (MLCC tests
# compare against it or keep the path their tolerances were measured on)
ENGINE_STEP_RULE = {k: getattr(StepOptions(), k) for k in ("delta_floor_fraction", "gaps_close_freely")}

# dp3D's 400-particle copper example, copied into the repository (data_reference/dp3d_cu400/README.md)
DP3D_CU400 = Path(__file__).resolve().parents[1] / "data_reference" / "dp3d_cu400"


def pair_packing(R1: float, R2: float, a0_over_Rmin: float, box_factor: float = 8.0) -> Packing:
    """Two spheres along x with initial neck a0 (a^2 = 4 R* delta) in a cubic cell far larger than the pair."""
    R_star = R1 * R2 / (R1 + R2)
    a0 = a0_over_Rmin * min(R1, R2)
    delta0 = a0**2 / (4 * R_star)
    L = box_factor * (R1 + R2)
    c = np.array([L / 2, L / 2, L / 2])
    d = R1 + R2 - delta0
    pos = np.array([c - [d * R2 / (R1 + R2), 0, 0], c + [d * R1 / (R1 + R2), 0, 0]])
    return Packing(pos, np.array([R1, R2]), np.eye(3) * L, np.zeros(2, int), ("Cu",))


ROOT = Path(__file__).resolve().parents[1]


def execute_notebook(name: str, cwd: Path = ROOT) -> tuple[str, int]:
    """Run notebooks/NAME with nbclient from ``cwd``; assert no cell raised. Returns the cells'
    printed text and the number of PNG figures they showed."""
    import nbclient
    import nbformat

    nb = nbformat.read(ROOT / "notebooks" / name, as_version=4)
    nbclient.NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(cwd)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    n_png = sum("image/png" in o.get("data", {}) for o in outputs)
    return "".join(o.get("text", "") for o in outputs), n_png
