"""Names of a package resolved from its submodules on first use (PEP 562), so that importing the
package (or one of its command lines) loads only the layers it needs."""
from __future__ import annotations

import importlib
from typing import Callable, Mapping


def lazy_exports(package: str, where: Mapping[str, str], package_globals: dict,
                 eager: tuple[str, ...] = ()) -> tuple[list[str], Callable, Callable]:
    """(``__all__``, ``__getattr__``, ``__dir__``) for ``package``: each name of ``where`` is imported
    from its submodule ``where[name]`` when first asked for, then kept in the package's globals;
    ``eager`` names are already there."""
    names = sorted([*where, *eager])

    def __getattr__(name):
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        value = getattr(importlib.import_module(f".{where[name]}", package), name)
        package_globals[name] = value  # resolve once
        return value

    def __dir__():
        return sorted(set(package_globals) | set(names))

    return names, __getattr__, __dir__
