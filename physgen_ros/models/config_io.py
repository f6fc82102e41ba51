"""Frozen config dataclasses ↔ plain dicts: the contract of checkpoint ``config.json`` files and
of every experiment config (unknown keys rejected, types checked).

Type rules (:func:`from_dict`): ints are not bools; a float field takes ints and numeric
strings (PyYAML reads ``3e-4`` — no dot — as a string, a YAML 1.1 quirk); tuples come from
lists; a ``tuple[str, ...]`` field also takes one string; ``X | None`` takes null; nested
dataclasses take mappings. Reading config files and dotted overrides: ``train.config``.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import types
import typing
from collections.abc import Mapping
from typing import Any, TypeVar

T = TypeVar("T")


def from_dict(cls: type[T], data: Mapping[str, Any], where: str = "") -> T:
    """Build dataclass ``cls`` from a mapping, rejecting unknown keys and wrong types.

    Parameters
    ----------
    cls : dataclass type
        The (frozen) config class; nested dataclass fields take nested mappings.
    data : mapping
        Keys are field names; missing keys keep their defaults.
    where : str
        Dotted prefix used in error messages.
    """
    if not isinstance(data, Mapping):
        raise ValueError(f"{where or 'config'} must be a mapping, got {type(data).__name__}")
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        raise ValueError(unknown_key_message(where, unknown[0], fields))
    hints = typing.get_type_hints(cls)
    kwargs = {k: _convert(v, hints[k], join_key(where, k)) for k, v in data.items()}
    return cls(**kwargs)


def to_dict(cfg: Any) -> dict:
    """A JSON-ready dict of a config dataclass (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def join_key(where: str, key: str) -> str:
    """The dotted name of ``key`` under section ``where`` (messages)."""
    return f"{where}.{key}" if where else key


def unknown_key_message(where: str, key: str, fields: Mapping[str, Any]) -> str:
    """The error for an unknown key ``where.key``, naming the known ones and a close match."""
    close = difflib.get_close_matches(key, list(fields), n=1)
    hint = f"; did you mean {close[0]!r}?" if close else ""
    return f"unknown key {join_key(where, key)!r} (known: {', '.join(fields)}){hint}"


def _convert(value: Any, hint: Any, where: str) -> Any:
    """Check ``value`` against type ``hint`` and convert lists/mappings; raise ``ValueError``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        options = [a for a in args if a is not type(None)]
        errors = []
        for option in options:
            try:
                return _convert(value, option, where)
            except ValueError as exc:
                errors.append(str(exc))
        raise ValueError(
            errors[0] if len(errors) == 1 else f"{where}: {value!r} matches none of {hint}"
        )
    if isinstance(hint, type) and dataclasses.is_dataclass(hint):
        return from_dict(hint, value, where)
    if origin is tuple:
        if isinstance(value, str) and len(args) == 2 and args[1] is Ellipsis:
            value = [value]  # one folder where a list of folders is expected
        if not isinstance(value, list | tuple):
            raise ValueError(f"{where} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ValueError(f"{where} must have {len(args)} entries, got {len(value)}: {value!r}")
        return tuple(
            _convert(v, a, f"{where}[{i}]")
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError(f"{where} must be true or false, got {value!r}")
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"{where} must be an integer, got {value!r}")
        return value
    if hint is float:
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                raise ValueError(f"{where} must be a number, got {value!r}") from None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError(f"{where} must be a number, got {value!r}")
        return float(value)
    if hint is str:
        if not isinstance(value, str):
            raise ValueError(f"{where} must be a string, got {value!r}")
        return value
    raise TypeError(f"{where}: unsupported config field type {hint!r}")
