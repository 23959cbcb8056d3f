"""The repository stands alone: its data are inside, a wheel carries the bundled data, the public
API imports in float64, and the README's Python example runs as written."""
from __future__ import annotations

import json
import math
import os
import re
import subprocess
import sys
import tomllib
from pathlib import Path

from helpers import DP3D_CU400

ROOT = Path(__file__).resolve().parents[1]
# where code, tests and docs may not point: a folder beside the checkout, or a file outside it
OUTSIDE = re.compile(r"\.\./shared|/shared/reference|/work/shared|PHYSICS\.md")
CHECKED = ("jaxsinter", "fitting", "tests", "notebooks", "docs", "data_synthetic", "data_reference")


def _python(code: str, cwd: Path, pythonpath: Path = ROOT, timeout: int = 300) -> str:
    """Run ``code`` in a fresh interpreter (so that nothing of conftest's setup is inherited)."""
    env = dict(os.environ, PYTHONPATH=str(pythonpath))
    out = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=env, capture_output=True, text=True,
                         timeout=timeout)
    assert out.returncode == 0, out.stderr[-3000:]
    return out.stdout


def test_reference_data_is_inside_the_repository_and_nothing_points_outside():
    assert DP3D_CU400.is_relative_to(ROOT)
    for name in ("p400p6365R6p75", "input_dp3D", "README.md"):
        assert (DP3D_CU400 / name).is_file(), name
    assert "dp3D" in (DP3D_CU400 / "README.md").read_text()
    offenders = []
    files = [ROOT / "README.md"] + [p for d in CHECKED for p in (ROOT / d).rglob("*")
                                    if p.suffix in {".py", ".md", ".ipynb", ".toml"} and p.is_file()]
    for p in files:
        if p == Path(__file__).resolve():
            continue
        for k, line in enumerate(p.read_text(errors="replace").splitlines(), 1):
            if OUTSIDE.search(line):
                offenders.append(f"{p.relative_to(ROOT)}:{k}: {line.strip()[:100]}")
    assert not offenders, "\n".join(offenders)


def test_public_api_imports_in_float64_from_outside_the_checkout(tmp_path):
    code = """
import jax
import jaxsinter, fitting
import jaxsinter.core.params
assert jax.config.jax_enable_x64, "import jaxsinter must switch JAX to float64"
missing = [n for m in (jaxsinter, fitting) for n in m.__all__ if not hasattr(m, n)]
assert not missing, missing
assert callable(jaxsinter.simulate) and isinstance(jaxsinter.CellControl.free(), jaxsinter.CellControl)
c = jaxsinter.COPPER
print(float(jaxsinter.core.params.delta_b(1323.0, c.delta_D0b, c.Q_b, c.omega)))
"""
    delta_b = float(_python(code, tmp_path).split()[-1])
    # Omega delta_b D_0b exp(-Q_b / R_g T) / (k_B T) for Cu at 1323 K in Python floats (float64,
    # CODATA R_g and k_B); the same product is 0 in float32 (Omega delta_b D_0b = 6e-44 underflows)
    by_hand = 1.18e-29 * 5.12e-15 * math.exp(-105e3 / (8.314462618 * 1323.0)) / (1.380649e-23 * 1323.0)
    assert abs(delta_b / by_hand - 1) < 1e-12, (delta_b, by_hand)


def test_wheel_build_ships_the_bundled_data(tmp_path):
    """setup.py's build_py (what a wheel is made of) copies data_synthetic/ into fitting/, and the
    installed ``fitting demo`` then reads it there, not from a source tree."""
    lib = tmp_path / "lib"
    out = subprocess.run([sys.executable, "setup.py", "-q", "build_py", "--build-lib", str(lib)], cwd=ROOT,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    shipped = lib / "fitting" / "data_synthetic"
    for cfg_name in ("calibrate.toml", "predict.toml"):
        cfg = tomllib.loads((shipped / cfg_name).read_text())
        sample = shipped / cfg["data"]["sample"]
        needed = [sample] + [shipped / r["csv"] for r in json.loads(sample.read_text())["runs"]]
        for f in needed:
            assert f.read_bytes() == (ROOT / "data_synthetic" / f.name).read_bytes(), f.name
    data = _python("import fitting.cli as c; print(c.DATA)", tmp_path, pythonpath=lib).strip()
    assert Path(data) == shipped.resolve()


def test_readme_python_example_runs_as_written(tmp_path):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) == 1, "README.md has one Python example"
    stdout = _python(blocks[0], tmp_path)
    m = re.search(r"density ([0-9.]+) -> ([0-9.]+)", stdout)
    assert m, stdout
    rho0, rho1 = map(float, m.groups())
    assert 0.63 < rho0 < 0.65 and rho1 >= 0.66, stdout
