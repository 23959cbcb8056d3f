"""The command lines' compilation cache (jaxsinter.run.compilation_cache): where it goes, and that a
second run of one command compiles nothing anew and gives the same run."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

from jaxsinter.io.hdf5 import read_run
from jaxsinter.run.compilation_cache import ENV, cache_folder

from helpers import DP3D_CU400


def test_cache_folder_follows_the_environment(tmp_path):
    assert cache_folder({ENV: "off"}) is None
    assert cache_folder({ENV: " OFF "}) is None
    assert cache_folder({ENV: str(tmp_path)}) == tmp_path
    assert cache_folder({"XDG_CACHE_HOME": str(tmp_path)}) == tmp_path / "jaxsinter" / "xla"
    assert cache_folder({}) == Path.home() / ".cache" / "jaxsinter" / "xla"


def test_second_run_compiles_nothing_and_gives_the_same_run(tmp_path):
    """Two runs of one dp3D command with one cache folder: the first fills it, the second adds no
    entry (every program it needs was served from the cache) and records the same run bitwise."""
    cache = tmp_path / "xla"

    def run(name):
        out = tmp_path / f"{name}.h5"
        r = subprocess.run([sys.executable, "-m", "jaxsinter", "simulate", "--dp3d", str(DP3D_CU400 / "input_dp3D"),
                            "--until", "density>=0.645", "--out", str(out), "--quiet"],
                           capture_output=True, text=True, timeout=600, env={**os.environ, ENV: str(cache)})
        assert r.returncode == 0, r.stderr
        return read_run(out).observables, sorted(p.name for p in cache.iterdir())

    first, entries = run("first")
    assert len(entries) > 10  # the chunk, jax-md's neighbour-list programs, the driver's eager operations
    second, entries_after = run("second")
    assert entries_after == entries
    assert first.keys() == second.keys()
    for k in first:
        np.testing.assert_array_equal(first[k], second[k], err_msg=k)
