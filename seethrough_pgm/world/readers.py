"""Field readers of the ``seethrough.*`` documents: typed reads that name the offending field.

Every reader takes the dict, the key and the dotted path of the dict (``where``) and raises
:class:`SchemaError` as ``where.key: what is wrong``. :mod:`seethrough_pgm.world.schema` and
:mod:`seethrough_pgm.world.camera` read their documents with them (and ``schema`` re-exports them).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = [
    "SCHEMA_VERSION",
    "SchemaError",
    "check_schema_tag",
    "read_array",
    "read_float",
    "read_int",
    "read_str",
]

#: Current version of every document in the family.
SCHEMA_VERSION = 1


class SchemaError(ValueError):
    """A document does not follow the schema; the message starts with the field's path."""


# ------------------------------------------------------------------ field readers
def _finite(v: Any) -> bool:
    try:
        return math.isfinite(v)
    except OverflowError:  # an integer beyond float range
        return False


def _short(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 60 else r[:57] + "..."


def _get(d: dict, key: str, where: str) -> Any:
    if not isinstance(d, dict):
        raise SchemaError(f"{where}: expected an object, got {type(d).__name__}")
    if key not in d:
        raise SchemaError(f"{where}.{key}: missing")
    return d[key]


def read_float(d: dict, key: str, where: str, minimum: float | None = None,
               positive: bool = False, default: Any = ..., absmax: float | None = None) -> float:
    """Read a finite number ``d[key]`` (``|v| <= absmax`` where given); errors name ``where.key``."""
    if default is not ... and isinstance(d, dict) and key not in d:
        return default
    v = _get(d, key, where)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v):
        raise SchemaError(f"{where}.{key}: expected a finite number, got {_short(v)}")
    if positive and v <= 0:
        raise SchemaError(f"{where}.{key}: must be > 0, got {v!r}")
    if minimum is not None and v < minimum:
        raise SchemaError(f"{where}.{key}: must be >= {minimum}, got {v!r}")
    if absmax is not None and abs(v) > absmax:
        raise SchemaError(f"{where}.{key}: must lie in [-{absmax:g}, {absmax:g}], got {v!r}")
    return float(v)


def read_int(d: dict, key: str, where: str, minimum: int | None = None,
             default: Any = ...) -> int:
    """Read an integer ``d[key]`` (floats with integral value are accepted)."""
    if default is not ... and isinstance(d, dict) and key not in d:
        return default
    v = _get(d, key, where)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not _finite(v) \
            or not float(v).is_integer():
        raise SchemaError(f"{where}.{key}: expected an integer, got {_short(v)}")
    if minimum is not None and v < minimum:
        raise SchemaError(f"{where}.{key}: must be >= {minimum}, got {v!r}")
    return int(v)


def read_str(d: dict, key: str, where: str, choices: tuple[str, ...] | None = None,
             default: Any = ...) -> str:
    """Read a string ``d[key]``, optionally one of ``choices``."""
    if default is not ... and isinstance(d, dict) and key not in d:
        return default
    v = _get(d, key, where)
    if not isinstance(v, str):
        raise SchemaError(f"{where}.{key}: expected a string, got {v!r}")
    if choices is not None and v not in choices:
        raise SchemaError(f"{where}.{key}: expected one of {list(choices)}, got {v!r}")
    return v


def read_array(d: dict, key: str, where: str, shape: tuple, allow_nan: bool = False) -> np.ndarray:
    """Read a numeric array ``d[key]`` of the given shape (``-1`` matches any length)."""
    v = _get(d, key, where)
    try:
        a = np.asarray(v, dtype=float)
    except (TypeError, ValueError, OverflowError):
        raise SchemaError(f"{where}.{key}: expected a numeric array of shape {shape}") from None
    if v is None:
        a = np.asarray([], float)
    ok = a.ndim == len(shape) and all(s == -1 or s == n for s, n in zip(shape, a.shape, strict=False))
    if not ok:
        raise SchemaError(f"{where}.{key}: expected shape {shape}, got {a.shape}")
    if not allow_nan and not np.all(np.isfinite(a)):
        raise SchemaError(f"{where}.{key}: has non-finite entries")
    return a


def check_schema_tag(d: dict, tag: str, where: str, required: bool = True) -> int:
    """Check ``d['schema'] == tag`` and a supported ``version``; return the version."""
    if not isinstance(d, dict):
        raise SchemaError(f"{where}: expected an object, got {type(d).__name__}")
    if "schema" not in d and not required:
        return SCHEMA_VERSION
    s = read_str(d, "schema", where)
    if s != tag:
        raise SchemaError(f"{where}.schema: expected {tag!r}, got {s!r}")
    v = read_int(d, "version", where)
    if v != SCHEMA_VERSION:
        raise SchemaError(f"{where}.version: unsupported version {v} (this code reads {SCHEMA_VERSION})")
    return v
