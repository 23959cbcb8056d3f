"""jaxsinter loads jax-md's submodules one by one (jaxsinter/jax_md_modules.py), never the package
``__init__`` that imports all of jax-md (8.5 s per process here), and the rest of jax-md stays
reachable. Run in a fresh interpreter: the test session has long imported everything."""
import subprocess
import sys

CODE = """
import sys
import jaxsinter.cli.main, jaxsinter.packing.compaction, jaxsinter.run.neighbours
loaded = sorted(k for k in sys.modules if k.startswith("jax_md"))
heavy = [k for k in ("jax_md.rigid_body", "jax_md.nn", "jax_md.energy", "e3nn_jax") if k in sys.modules]
import jax_md
from jax_md import energy
assert jax_md.energy is energy and callable(jax_md.energy.soft_sphere_pair)
assert not hasattr(jax_md, "no_such_part")  # an unknown name is an AttributeError, not an ImportError
print(heavy, loaded)
"""


def test_jaxsinter_imports_only_the_jax_md_parts_it_uses_and_the_rest_stays_reachable():
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    heavy, _ = out.stdout.strip().split("] ", 1)
    assert heavy == "[", out.stdout  # none of the heavy parts was imported by jaxsinter
    assert "jax_md.partition" in out.stdout and "jax_md.minimize" in out.stdout
