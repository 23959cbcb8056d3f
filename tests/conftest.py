"""Test configuration: float64 everywhere (set once, before any array is made)."""
import os

import jax

jax.config.update("jax_enable_x64", True)

# Files whose slow tests take minutes (CI's slow step, 2 workers, --dist loadfile, measured 296 /
# 155 / 102 s): run first, so that the last file to be handed out is not one that then runs alone
# for minutes while the other worker idles (measured: test_mlcc_trends.py last, 296 s alone).
LONGEST_FILES_FIRST = ("test_mlcc_trends.py", "test_fitting_calibration.py", "test_size_ratio.py")


def pytest_collection_modifyitems(config, items):
    rank = {name: k for k, name in enumerate(LONGEST_FILES_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable: the rest keep their order


# The command lines cache compiled programs (jaxsinter.run.compilation_cache); the tests leave the
# user's cache folder alone, and the test of the cache gives its own folder
os.environ.setdefault("JAXSINTER_XLA_CACHE", "off")
