"""What ``--show-config`` prints: every leaf setting of a config tree with its value, default,
unit and one-line doc.

The doc of a setting is the docstring under its field (the convention of every config dataclass
here, see `common.config`); the unit comes from the name's suffix (``_m`` metres, ``_s`` seconds,
``_rad`` radians, ...), the project's naming rule for quantities with a unit.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import json
import textwrap
import typing
from typing import Any

from common.config import leaves

#: Name suffix → unit.
UNIT_SUFFIXES = (("_m", "m"), ("_s", "s"), ("_rad", "rad"), ("_deg", "deg"), ("_px", "px"), ("_mm", "mm"), ("_gib", "GiB"),
                 ("_gb", "GiB"), ("_moves", "moves"), ("_fraction", "fraction"))  # fmt: skip


@functools.lru_cache(maxsize=None)
def field_docs(cls: type) -> dict[str, str]:
    """Field name → its docstring (the string literal under the field in the class body)."""
    try:
        tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    except (OSError, TypeError):
        return {}
    body = tree.body[0].body if tree.body and isinstance(tree.body[0], ast.ClassDef) else []
    docs = {}
    for node, after in zip(body, body[1:] + [None]):
        if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and isinstance(after, ast.Expr):
            if isinstance(after.value, ast.Constant) and isinstance(after.value.value, str):
                docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def one_line(doc: str) -> str:
    """The first sentence of a docstring, on one line."""
    flat = " ".join(doc.split())
    end = flat.find(". ")
    return flat if end < 0 else flat[: end + 1]


def unit_of(key: str) -> str:
    """The unit a setting's name declares ('' for counts, flags and names)."""
    leaf = key.rsplit(".", 1)[-1]
    return next((u for suffix, u in UNIT_SUFFIXES if leaf.endswith(suffix)), "")


def _leaf_classes(cls: type, prefix: str = "") -> dict[str, tuple[type, str]]:
    """dotted key → (the dataclass that declares it, field name)."""
    out = {}
    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if dataclasses.is_dataclass(hints[f.name]):
            out |= _leaf_classes(hints[f.name], f"{prefix}{f.name}.")
        else:
            out[prefix + f.name] = (cls, f.name)
    return out


def _plain(value: Any) -> Any:
    return json.loads(json.dumps(value))


def describe(cfg: Any) -> list[dict[str, Any]]:
    """``{"key", "value", "default", "unit", "doc"}`` for every leaf of the config tree `cfg`."""
    default = dict(leaves(type(cfg)()))
    where = _leaf_classes(type(cfg))
    rows = []
    for key, value in leaves(cfg):
        owner, name = where[key]
        rows.append({"key": key, "value": _plain(value), "default": _plain(default[key]), "unit": unit_of(key),
                     "doc": one_line(field_docs(owner).get(name, ""))})  # fmt: skip
    return rows


def show_config_text(cfg: Any, as_json: bool = False) -> str:
    """`describe` as a JSON list, or as aligned text lines (``key = value  [unit]  (default ...)  doc``)."""
    rows = describe(cfg)
    if as_json:
        return json.dumps(rows, indent=1)
    width = max((len(r["key"]) for r in rows), default=0)
    lines = []
    for r in rows:
        value = json.dumps(r["value"])
        changed = "" if r["value"] == r["default"] else f"  (default {json.dumps(r['default'])})"
        unit = f" [{r['unit']}]" if r["unit"] else ""
        lines.append(f"{r['key']:<{width}} = {value}{unit}{changed}  {r['doc']}".rstrip())
    return "\n".join(lines)
