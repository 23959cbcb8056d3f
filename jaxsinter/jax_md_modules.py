"""jax-md's submodules without its package ``__init__``.

``import jax_md.space`` runs ``jax_md/__init__.py`` first, and that imports every part of jax-md:
the neural-network potentials (e3nn-jax, which loads scipy.signal) and ``rigid_body``, which
computes at import. Measured here: 8.5 s of the 9.3 s that ``jaxsinter --help`` took, paid again by
every command, worker process and test subprocess; jaxsinter uses ``space``, ``partition`` and
``minimize`` (0.06 s).

:func:`install` registers an unexecuted package module for ``jax_md`` (its ``__path__`` and
``__spec__`` from the installed package) when jax-md has not been imported yet, so that
``from jax_md import space`` loads that submodule alone. Any other part of jax-md is imported on
first attribute access (PEP 562), so ``import jax_md; jax_md.energy`` still works after it.
"""
from __future__ import annotations

import importlib
import importlib.util
import sys


def install() -> None:
    if "jax_md" in sys.modules:  # already imported (or installed): nothing to do
        return
    spec = importlib.util.find_spec("jax_md")
    if spec is None or spec.submodule_search_locations is None:
        return  # not installed as a package: the plain import raises its own error later
    package = importlib.util.module_from_spec(spec)

    def __getattr__(name):
        if name.startswith("__"):
            raise AttributeError(name)
        try:
            return importlib.import_module(f"jax_md.{name}")
        except ModuleNotFoundError as e:
            if e.name != f"jax_md.{name}":
                raise
            raise AttributeError(f"module 'jax_md' has no attribute {name!r}") from None

    package.__getattr__ = __getattr__
    sys.modules["jax_md"] = package
