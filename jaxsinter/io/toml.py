"""Strict TOML configurations: one reader and one key check for every configuration file of both
packages (run, packing, sweep and calibration configurations). A file that is missing or not TOML,
and any key or table a schema does not list, is an :class:`InputError` naming it (a misspelt key
must never fall back silently to a default)."""
from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Iterable, Mapping

from ..errors import InputError, check_keys

__all__ = ["parse_toml", "read_toml", "check_keys", "check_tables"]


def parse_toml(text: str, field: str = "config") -> dict:
    """The TOML document ``text``; InputError(field) when it is not valid TOML."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(field, str(e), "not valid TOML") from None


def read_toml(path, field: str | None = None) -> dict:
    """The TOML file ``path``; InputError (``field``, default the path) when it is missing or not TOML."""
    path = Path(path)
    field = str(path) if field is None else field
    if not path.is_file():
        raise InputError(field, str(path), "file not found")
    return parse_toml(path.read_text(), field)


def check_tables(doc: Mapping, schema: Mapping[str, Iterable[str]], where: str = "") -> None:
    """Every table of ``doc`` is a table of ``schema`` and holds only its keys; a table is named
    ``{where}[{name}]`` in errors."""
    for sec, vals in doc.items():
        if sec not in schema:
            raise InputError(f"{where}[{sec}]", sec, f"unknown table; allowed: {sorted(schema)}")
        if not isinstance(vals, Mapping):
            raise InputError(f"{where}[{sec}]", vals, "must be a table")
        check_keys(vals, schema[sec], f"{where}[{sec}]")
