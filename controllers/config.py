"""Building frozen-dataclass configs from plain keys (suite files, keyword arguments).

Unknown keys are rejected with a "did you mean"; values are checked against the
field's annotation (numbers, bools, strings, tuples of numbers, matrices as tuples of
rows, optional values) and lists become tuples so configs stay hashable.
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing

from lanebench.plants.errors import ConfigError, check_keys


def build_config(cls: type, params: dict, where: str = ""):
    """``cls(**params)`` with every key and value checked; raises ConfigError naming the field."""
    check_keys(params, [f.name for f in dataclasses.fields(cls)], owner=where)
    hints = typing.get_type_hints(cls)
    values = {key: _coerce(key, value, hints[key]) for key, value in params.items()}
    missing = [f.name for f in dataclasses.fields(cls)
               if f.name not in values and f.default is dataclasses.MISSING
               and f.default_factory is dataclasses.MISSING]
    if missing:
        raise ConfigError(missing[0], None, f"required{' by ' + where if where else ''}")
    return cls(**values)


def _coerce(name: str, value, hint):
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _coerce(name, value, inner[0]) if len(inner) == 1 else value
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(name, value, f"must be one of {', '.join(map(repr, args))}")
        return value
    if hint is bool:
        if not isinstance(value, bool):
            raise ConfigError(name, value, "must be true or false")
        return value
    if hint in (int, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or (hint is int and not isinstance(value, int)):
            raise ConfigError(name, value, f"must be {'an integer' if hint is int else 'a number'}")
        if not math.isfinite(value):
            raise ConfigError(name, value, "must be finite (no NaN or Inf)")
        return hint(value)
    if hint is str:
        if not isinstance(value, str):
            raise ConfigError(name, value, "must be a string")
        return value
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ConfigError(name, value, "must be a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(name, v, args[0]) for v in value)
        if len(value) != len(args):
            raise ConfigError(name, value, f"must have {len(args)} entries")
        return tuple(_coerce(name, v, a) for v, a in zip(value, args))
    if origin is dict or hint is dict:
        if not isinstance(value, dict):
            raise ConfigError(name, value, "must be a table")
        return dict(value)
    return value


def config_dict(config) -> dict:
    """Plain (TOML/JSON-friendly) dict of a config; tuples become lists."""
    def plain(v):
        return [plain(x) for x in v] if isinstance(v, (tuple, list)) else v
    return {f.name: plain(getattr(config, f.name)) for f in dataclasses.fields(config)}
