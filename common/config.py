"""Typed configuration: frozen dataclasses, TOML files and ``key=value`` overrides.

Every stage has a frozen dataclass whose fields carry the defaults (and, in a docstring under each
field, the unit). A user file may override any subset of keys; unknown keys are errors naming the
nearest valid key, so a typo never falls back to a default silently. The resolved config is saved
as canonical JSON (sorted keys) beside the artefact it produced, and its hash keys the cache.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import hashlib
import json
import tomllib
import types
import typing
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, TypeVar

from common.errors import ConfigError
from common.json_files import read_user_text

T = TypeVar("T")


def to_dict(cfg: Any) -> dict[str, Any]:
    """A config dataclass as plain JSON-able data (tuples become lists)."""
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


def canonical_json(data: Any) -> str:
    """JSON with sorted keys and fixed separators: equal data gives equal text and hash."""
    return json.dumps(data, sort_keys=True, separators=(",", ":"), ensure_ascii=True)


def config_hash(cfg: Any) -> str:
    """sha256 of the canonical JSON of a config dataclass (or plain data)."""
    data = to_dict(cfg) if dataclasses.is_dataclass(cfg) else cfg
    return hashlib.sha256(canonical_json(data).encode()).hexdigest()


def _nearest(key: str, valid: list[str]) -> str:
    match = difflib.get_close_matches(key, valid, n=1, cutoff=0.0)
    return f"; did you mean {match[0]!r}?" if match else ""


def _coerce(value: Any, tp: Any, where: str) -> Any:
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"{where}: expected a table, got {value!r}")
        return from_dict(tp, value, prefix=f"{where}.")
    if origin in (typing.Union, types.UnionType):
        args = [a for a in typing.get_args(tp) if a is not type(None)]
        # TOML has no null: an optional key is switched off with the string "none"
        if value is None or (type(None) in typing.get_args(tp) and isinstance(value, str) and value.lower() == "none"):
            return None
        return _coerce(value, args[0], where)
    if origin is tuple:
        args = typing.get_args(tp)
        if isinstance(value, str):
            value = [v for v in value.split(",") if v]
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], where) for v in value)
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
        return tuple(_coerce(v, a, where) for v, a in zip(value, args))
    if origin is typing.Literal:
        if value not in typing.get_args(tp):
            raise ConfigError(f"{where}: {value!r} is not one of {list(typing.get_args(tp))}")
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, (int, str)):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        try:
            return int(value)
        except ValueError:
            raise ConfigError(f"{where}: expected an integer, got {value!r}") from None
    if tp is float:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        try:
            return float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"{where}: expected a number, got {value!r}") from None
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    return value


def from_dict(cls: type[T], data: dict[str, Any], prefix: str = "") -> T:
    """Build config `cls` from a (possibly partial) dict; unknown keys raise ConfigError."""
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls)]
    kwargs: dict[str, Any] = {}
    for key, value in data.items():
        if key not in names:
            raise ConfigError(f"unknown config key {prefix + key!r}{_nearest(key, names)}")
        kwargs[key] = _coerce(value, hints[key], prefix + key)
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{prefix.rstrip('.') or cls.__name__}: {exc}") from None


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise ConfigError(f"override {text!r} is not key=value")
    key, raw = text.split("=", 1)
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw  # a bare word: keep it as a string
    return key.strip().split("."), value


def _all_keys(cls: type, prefix: str = "") -> list[str]:
    keys = []
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            keys += _all_keys(hints[f.name], f"{prefix}{f.name}.")
        else:
            keys.append(prefix + f.name)
    return keys


def read_toml(file: str | Path) -> dict[str, Any]:
    """A user's TOML config file as data; a one-line `ConfigError` when it cannot be read."""
    path = Path(file)
    text = read_user_text(path, ConfigError, "config file")  # a regular file, at most 64 MiB
    if text is None:
        raise ConfigError(f"{path}: config file not found")
    try:
        return tomllib.loads(text)
    except RecursionError:
        raise ConfigError(f"{path}: not valid TOML (nested too deep)") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML ({exc})") from None


def from_data(cls: type[T], data: dict[str, Any], overrides: Sequence[str] = ()) -> T:
    """Config `cls` from (partial) `data`, then ``dotted.key=value`` overrides; unknown keys raise
    `ConfigError` naming the nearest valid key."""
    data = copy.deepcopy(data)  # overrides write into it
    valid = _all_keys(cls)
    for text in overrides:
        parts, value = _parse_override(text)
        if ".".join(parts) not in valid:
            raise ConfigError(f"unknown config key {'.'.join(parts)!r}{_nearest('.'.join(parts), valid)}")
        node = data
        for p in parts[:-1]:
            node = node.setdefault(p, {})
        node[parts[-1]] = value
    return from_dict(cls, data)


def load_config(cls: type[T], file: str | Path | None = None, overrides: Sequence[str] = ()) -> T:
    """Defaults of `cls`, updated by a TOML `file`, then by ``dotted.key=value`` overrides."""
    return from_data(cls, read_toml(file) if file is not None else {}, overrides)

def _render(value: Any) -> str:
    """A leaf value as ``--set`` text reads it back (TOML: true/false, numbers, [lists]; bare words)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if value is None:
        return "none"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(json.dumps(v) if isinstance(v, str) else _render(v) for v in value) + "]"
    return str(value) if isinstance(value, str) else repr(value)


def leaves(cfg: Any, prefix: str = "") -> list[tuple[str, Any]]:
    """``(dotted key, value)`` of every leaf setting of a config dataclass, in field order."""
    out: list[tuple[str, Any]] = []
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        if dataclasses.is_dataclass(value):
            out += leaves(value, f"{prefix}{f.name}.")
        else:
            out.append((prefix + f.name, value))
    return out


def changed_settings(cfg: Any) -> tuple[str, ...]:
    """``dotted.key=value`` of every leaf of `cfg` that differs from its class's default, in field
    order: the overrides that rebuild `cfg` from the defaults (`load_config(type(cfg), None, ...)`)."""
    default = dict(leaves(type(cfg)()))
    return tuple(f"{k}={_render(v)}" for k, v in leaves(cfg) if v != default[k])


def translate_overrides(overrides: Sequence[str], groups: Sequence[str], legacy: Callable[[str, str], list[str] | None]) -> tuple[list[str], list[str]]:
    """``GROUP.KEY=VALUE`` texts for a command whose config tree has `groups`, and the notices of
    the old forms met: a text whose head is not a group is handed to `legacy(key, raw value)`,
    which returns its new texts (None: not an old form, left for the nearest-key error)."""
    new, notices = [], []
    for text in overrides:
        key, eq, raw = text.partition("=")
        head = key.strip().split(".")[0]
        if not eq or head in groups:
            new.append(text)
            continue
        translated = legacy(key.strip(), raw)
        if translated is None:
            new.append(text)
            continue
        new += translated
        notices.append(f"--set {text}: an old form; use --set {' '.join(translated) or '(nothing)'}" if translated else f"--set {text}: an old form, nothing to set")
    return new, notices


def override_list(raw: str, where: str) -> list[str]:
    """The strings of an old ``NAME_overrides=[...]`` value (a TOML array of ``key=value`` strings)."""
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        raise ConfigError(f"{where}: expected a list of \"key=value\" strings, got {raw!r}") from None
    if isinstance(value, str):
        value = [value]
    if not isinstance(value, list) or not all(isinstance(v, str) for v in value):
        raise ConfigError(f"{where}: expected a list of \"key=value\" strings, got {raw!r}")
    return value
