"""One strict loader for every configuration dataclass (TOML tables, JSON, CLI ``--config``).

:func:`from_mapping` builds a (frozen) dataclass from a plain mapping: unknown keys are
rejected, nested dataclass fields are built recursively, and every failure is one-line
:class:`~metacal.MetacalError` that names the offending key. The dataclass's own
``__post_init__`` does the value checks (ranges, units), so this module only owns the shape
of the mapping. :func:`to_mapping` is the inverse (tuples and arrays become lists), so a
resolved config saved beside a result loads back to an equal object.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

from metacal import MetacalError

T = TypeVar("T")


def _field_types(cls: type) -> dict[str, Any]:
    try:
        return typing.get_type_hints(cls)
    except Exception:  # unresolvable annotations: fall back to no nested building
        return {}


def from_mapping(cls: type[T], data: Mapping[str, Any], what: str = "") -> T:
    """``cls(**data)`` with unknown keys rejected and nested dataclasses built recursively.

    ``what`` prefixes error messages (e.g. ``"gains file"`` or ``"[observer]"``). Keys of
    ``data`` must be field names of ``cls`` that take part in ``__init__``.
    """
    label = what or cls.__name__
    if not isinstance(data, Mapping):
        raise MetacalError(f"{label} must be a table, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise MetacalError(f"{label}: unknown key(s) {', '.join(map(str, unknown))}; "
                           f"allowed: {', '.join(fields)}")
    hints = _field_types(cls)
    kwargs = {}
    for key, value in data.items():
        typ = hints.get(key)
        if isinstance(typ, type) and dataclasses.is_dataclass(typ) and isinstance(value, Mapping):
            value = from_mapping(typ, value, f"{label}.{key}" if what else f"[{key}]")
        kwargs[key] = value
    try:
        return cls(**kwargs)
    except MetacalError as exc:
        raise MetacalError(f"{label}: {exc}" if what else str(exc)) from None
    except (TypeError, ValueError) as exc:
        raise MetacalError(f"{label}: {exc}") from None


def to_mapping(obj: Any) -> Any:
    """Plain, TOML/JSON-ready form of a dataclass (recursively; tuples/arrays -> lists)."""
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        if hasattr(obj, "to_dict"):
            return obj.to_dict()
        return {f.name: to_mapping(getattr(obj, f.name))
                for f in dataclasses.fields(obj) if f.init}
    if isinstance(obj, tuple | list):
        return [to_mapping(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, Mapping):
        return {str(k): to_mapping(v) for k, v in obj.items()}
    return obj


def names_from_list(text: str, choices: Iterable[str], what: str) -> list[str]:
    """The names of a comma-separated list (``--estimators a,b``), each one of ``choices``;
    an unknown name, or none at all, is the one-line error ``unknown {what}(s) ...; choose
    from ...``."""
    choices = list(choices)
    names = [s.strip() for s in text.split(",") if s.strip()]
    bad = [n for n in names if n not in choices]
    if bad or not names:
        raise MetacalError(f"unknown {what}(s) {', '.join(bad) or repr(text)}; choose from "
                           f"{', '.join(choices)}")
    return names
