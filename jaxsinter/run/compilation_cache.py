"""JAX's persistent compilation cache for the command lines (``jaxsinter``, ``fitting`` and the
fitter's worker processes), so that a command run again does not compile its programs again.

A run's compiled programs (its chunk of steps, the neighbour-list programs of jax-md, the eager
operations of the host driver) depend on the particle count, the pair capacity and the static
options only, and JAX keys each cached executable by its whole program, the compiler options, the
device and the jax/jaxlib versions: an entry is never served to a different program, and it holds
compiled code, never results. Every program is cached, however short its compilation (JAX's
default keeps only those over 1 s: the chunk alone), because a run compiles some 150 short ones.
Measured on 2 CPU cores, the dp3D case to density 0.90 from the command line, from process start
(``python -m jaxsinter.bench engine``, row ``cli_dp3d_400_to_0.90``): 18.6 s with the cache off,
19.3 s with it empty, 10.5 s with it filled by that run (146 entries, 288 KB).

``JAXSINTER_XLA_CACHE``: the cache folder (default ``$XDG_CACHE_HOME/jaxsinter/xla``, else
``~/.cache/jaxsinter/xla``), or ``off``. A folder already set for JAX (``JAX_COMPILATION_CACHE_DIR``)
is left as it is. The library (``import jaxsinter``) does not turn the cache on: that choice
belongs to the program that imports it. The folder is not pruned (a size limit would need the
``filelock`` package): a few hundred KB per particle count and options, deleted at any time.
"""
from __future__ import annotations

import os
from pathlib import Path

ENV = "JAXSINTER_XLA_CACHE"


def cache_folder(environ=None) -> Path | None:
    """The folder the command lines cache compiled programs in (``JAXSINTER_XLA_CACHE``), None when off."""
    environ = os.environ if environ is None else environ
    where = environ.get(ENV, "").strip()
    if where.lower() == "off":
        return None
    if where:
        return Path(where).expanduser()
    return Path(environ.get("XDG_CACHE_HOME") or Path.home() / ".cache").expanduser() / "jaxsinter" / "xla"


def enable_compilation_cache(environ=None) -> Path | None:
    """Turn JAX's persistent compilation cache on in :func:`cache_folder` (every program, however
    short its compilation); returns the folder in use, None when off."""
    import jax

    if jax.config.values.get("jax_compilation_cache_dir"):
        return Path(jax.config.values["jax_compilation_cache_dir"])
    folder = cache_folder(environ)
    if folder is None:
        return None
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    return folder
