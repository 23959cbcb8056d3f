"""Test configuration: float64 everywhere (set once, before any array is made)."""
import os
from pathlib import Path

import jax

jax.config.update("jax_enable_x64", True)

from jaxsinter.run.compilation_cache import ENV, enable_compilation_cache  # noqa: E402  (after x64)

# Files whose slow tests take minutes (CI's slow step, 2 workers, --dist loadfile, measured 296 /
# 155 / 102 s): run first, so that the last file to be handed out is not one that then runs alone
# for minutes while the other worker idles (measured: test_mlcc_trends.py last, 296 s alone).
LONGEST_FILES_FIRST = ("test_mlcc_trends.py", "test_fitting_calibration.py", "test_size_ratio.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


# Compiled programs are cached on disk for the tests (jaxsinter.run.compilation_cache: JAX keys an
# entry by the whole program, the compiler options, the device and the versions; it holds compiled
# code, never results), in the checkout's git-ignored build/ folder, never the user's. The tests
# re-trace the same programs in many places (a test file, the other xdist worker, the command lines
# and the fitter's worker processes they start inherit the folder), and compilation is most of a
# short run: tests/test_engine_packing.py's fast tests took 291 s with an empty cache and 112 s
# with a filled one, on one core. JAXSINTER_XLA_CACHE=off turns it off; the test of the cache
# gives its own folder.
os.environ.setdefault(ENV, str(Path(__file__).resolve().parents[1] / "build" / "xla-cache-tests"))
enable_compilation_cache()
