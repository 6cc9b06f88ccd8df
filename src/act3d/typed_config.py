"""Typed configs: plain dataclasses built from JSON-like dicts by pydantic, errors naming the dotted field.

A config dataclass sets ``__pydantic_config__ = STRICT``: unknown keys are refused, and values are
checked strictly (``1`` is not a bool, ``2.5`` not an int, ``"60"`` not a number; an int is a float).
Its ``__post_init__`` may add range checks raising :class:`ConfigError`; they run while building.

    config = build(TrainConfig, {"optim": {"lr": 3e-4}})   # ConfigError("optim.lr='x': ...")
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import typing
from pathlib import Path
from typing import Annotated, Any, ClassVar, TypeVar

from pydantic import BeforeValidator, ConfigDict, Strict, TypeAdapter, ValidationError

from act3d.errors import ConfigError

STRICT = ConfigDict(extra="forbid", strict=True)

T = TypeVar("T")


def parse_value(text: str) -> Any:
    """``text`` as JSON (``3e-4``, ``[1,2]``, ``null``), else the text itself."""
    try:
        return json.loads(text)
    except json.JSONDecodeError:
        return text


def _split_commas(value: Any) -> Any:
    return [parse_value(v) for v in value.split(",") if v] if isinstance(value, str) else value


# A list or tuple field that also takes a comma-separated string: "0.16,0.04" -> (0.16, 0.04),
# "front,wrist" -> ["front", "wrist"] (each item JSON, else text; the items are still checked strictly).
CommaList = Annotated[T, Strict(False), BeforeValidator(_split_commas)]


@functools.cache
def _adapter(cls: type) -> TypeAdapter:
    return TypeAdapter(cls)


def build(cls: type[T], data: Any) -> T:
    """A ``cls`` from a (possibly partial) dict over its defaults; anything wrong -> :class:`ConfigError`."""
    try:
        return _adapter(cls).validate_json(json.dumps(data, default=str))
    except ValidationError as err:
        raise ConfigError("; ".join(_describe(cls, e) for e in err.errors(include_url=False))) from None


class TypedConfig:
    """Base of a config dataclass: ``to_dict`` / ``from_dict`` / ``save`` (indented JSON, field order).

    ``RETIRED`` names fields that older versions had and this one removed, by dotted path, each with the value
    that meant "off" and where the field last existed: a saved config (an old checkpoint) that holds the field
    at that value loads as before; any other value is refused, naming the field.
    """

    RETIRED: ClassVar[dict[str, tuple[Any, str]]] = {}

    def to_dict(self) -> dict[str, Any]:
        return to_dict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]):
        """Build from a (possibly partial) dict over the defaults; unknown keys / wrong types -> ConfigError."""
        return build(cls, drop_retired(d, cls.RETIRED))

    def save(self, path: str | Path) -> None:
        Path(path).write_text(json.dumps(self.to_dict(), indent=2) + "\n")


def drop_retired(data: Any, retired: dict[str, tuple[Any, str]]) -> Any:
    """``data`` without the retired fields (dotted paths) that hold their "off" value; a retired field with
    another value -> :class:`ConfigError` naming it."""
    if not retired or not isinstance(data, dict):
        return data
    data = copy.deepcopy(data)
    for path, (off, where) in retired.items():
        *parents, name = path.split(".")
        node = data
        for key in parents:
            node = node.get(key) if isinstance(node, dict) else None
        if not isinstance(node, dict) or name not in node:
            continue
        value = node.pop(name)
        if value != off and not (isinstance(off, tuple | list) and list(off) == value):
            raise ConfigError(f"{path}={value!r}: this option was removed (it last existed in {where}, where its "
                              f"results are recorded); only its off value {off!r} is still read")
    return data


def to_dict(config: Any) -> dict[str, Any]:
    """The JSON-ready dict of a config dataclass (tuples as lists), as :func:`build` reads it back."""
    return _adapter(type(config)).dump_python(config, mode="json", warnings=False)


def _describe(cls: type, error: dict[str, Any]) -> str:
    """One pydantic error as ``model.num_heads='x': input should be a valid integer``."""
    loc = error["loc"]
    name = "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in loc).lstrip(".")
    cause = error.get("ctx", {}).get("error")
    if isinstance(cause, ConfigError):  # a range check of __post_init__: its message starts with the field
        return f"{name}.{cause}" if name else str(cause)
    if error["type"] == "unexpected_keyword_argument":
        known = [f.name for f in dataclasses.fields(_field_type(cls, loc[:-1]))]
        return f"unknown config field {name} (known in {'.'.join(loc[:-1]) or 'the top level'}: {', '.join(known)})"
    value = "" if error["type"] == "missing" else f"={error['input']!r}"
    return f"{name or 'config'}{value}: {error['msg'][0].lower()}{error['msg'][1:]}"


def _field_type(cls: type, path: tuple) -> type:
    for part in path:
        cls = typing.get_type_hints(cls)[part]
    return cls
