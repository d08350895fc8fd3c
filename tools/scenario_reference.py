"""Print (or write into README.md) the table of every scenario key, its unit, default and range.

Usage: python tools/scenario_reference.py [--write README.md]
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path
from types import UnionType
from typing import Annotated, Literal, Union, get_args, get_origin

from pydantic import BaseModel
from pydantic.fields import FieldInfo
from pydantic_core import PydanticUndefined

from hil.config import Scenario

START, END = "<!-- scenario-reference:start -->", "<!-- scenario-reference:end -->"
_UNIT_SUFFIXES = {
    "_mm": "mm", "_deg": "deg", "_s": "s", "_kg": "kg", "_n_m": "N·m", "_kpa": "kPa", "_px": "px",
    "_mm_s": "mm/s", "_mm_s2": "mm/s²", "_mm_s3": "mm/s³", "_deg_s": "deg/s", "_deg_s2": "deg/s²",
    "_deg_s3": "deg/s³", "_m_s2": "m/s²", "_ms": "ms", "_kg_m2": "kg·m²",
}


def _unit(name: str) -> str:
    matches = [suffix for suffix in _UNIT_SUFFIXES if name.endswith(suffix)]
    return _UNIT_SUFFIXES[max(matches, key=len)] if matches else ""


def _model_of(annotation) -> type[BaseModel] | None:
    """The section model a field holds directly (not inside a list or dict), if any."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return annotation
    if get_origin(annotation) in (Union, UnionType):
        models = [a for a in get_args(annotation) if isinstance(a, type) and issubclass(a, BaseModel)]
        return models[0] if models else None
    return None


def _bounds(metadata) -> list[str]:
    """`> 0`, `≤ 5000.0`, `length ≥ 1` ... for the constraints in pydantic field metadata."""
    parts = []
    for meta in metadata:
        for attr, symbol in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
            value = getattr(meta, attr, None)
            if value is not None:
                parts.append(f"{symbol} {value}")
        if getattr(meta, "min_length", None):
            parts.append(f"length ≥ {meta.min_length}")
        if getattr(meta, "max_length", None):
            parts.append(f"length ≤ {meta.max_length}")
    return parts


def _annotated_bounds(annotation) -> str:
    """The bounds an `Annotated[...]` type carries, and those of its tuple items."""
    if get_origin(annotation) is not Annotated:
        return _item_bounds(annotation)
    base, *metadata = get_args(annotation)
    flat = [m for meta in metadata for m in (meta.metadata if isinstance(meta, FieldInfo) else [meta])]
    return ", ".join(filter(None, [", ".join(_bounds(flat)), _item_bounds(base)]))


def _item_bounds(annotation) -> str:
    """`each ≥ 0` for a tuple of like items, `[…; …]` for a tuple of different ones."""
    if get_origin(annotation) is not tuple:
        return ""
    parts = [_annotated_bounds(a) for a in get_args(annotation) if a is not Ellipsis]
    if not any(parts):
        return ""
    return f"each {parts[0]}" if len(set(parts)) == 1 else "[" + "; ".join(parts) + "]"


def _range(field) -> str:
    parts = _bounds(field.metadata)
    if get_origin(field.annotation) in (Union, UnionType):
        parts += [b for a in get_args(field.annotation) if (b := _annotated_bounds(a))]
    elif item_bounds := _item_bounds(field.annotation):
        parts.append(item_bounds)
    literal = [a for a in get_args(field.annotation) if isinstance(a, str)]
    if get_origin(field.annotation) is Literal:
        parts.append(" \\| ".join(f'"{a}"' for a in literal))
    return ", ".join(parts)


def _shown(value) -> str:
    if isinstance(value, (tuple, list)) and value and isinstance(value[0], BaseModel):
        return "[" + ", ".join(_shown(v.model_dump()) for v in value) + "]"
    if isinstance(value, BaseModel):
        return _shown(value.model_dump())
    if isinstance(value, dict):
        return "{" + ", ".join(f"{k} = {_shown(v)}" for k, v in value.items()) + "}"
    if isinstance(value, tuple):
        return "[" + ", ".join(_shown(v) for v in value) + "]"
    return "" if value is None else repr(value).replace("\'", '"').replace("'", '"')


def rows(model: type[BaseModel] = Scenario, prefix: str = "", instance: BaseModel | None = None):
    """(dotted key, unit, default, range, description) for every key, sub-tables after their parent's keys."""
    own, nested = [], []
    for name, field in model.model_fields.items():
        if field.exclude:
            continue
        key = f"{prefix}{name}"
        required = field.default is PydanticUndefined and field.default_factory is None
        if instance is not None:
            value = getattr(instance, name)
        else:
            value = None if required else (field.default_factory() if field.default_factory else field.default)
        sub = _model_of(field.annotation)
        if sub is not None and (value is None or isinstance(value, BaseModel)) and sub is not type(None):
            nested += rows(sub, f"{key}.", value if isinstance(value, BaseModel) else None)
            continue
        description = (field.description or "").replace("|", "\\|")
        shown = "required" if required and instance is None else _shown(value)
        own.append((key, _unit(name), shown, _range(field), description))
    return own + nested


def markdown() -> str:
    """The reference as a Markdown table."""
    lines = ["| key | unit | default | allowed | notes |", "|---|---|---|---|---|"]
    lines += [f"| `{k}` | {u} | {d} | {r} | {n} |" for k, u, d, r, n in rows()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    """Print the table, or replace the marked block of a README with it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--write", type=Path, default=None, metavar="README", help="update this file in place")
    args = parser.parse_args(argv)
    table = markdown()
    if args.write is None:
        print(table)
        return 0
    text = args.write.read_text(encoding="utf-8")
    pattern = re.compile(re.escape(START) + ".*?" + re.escape(END), re.S)
    if not pattern.search(text):
        print(f"{args.write}: markers {START} ... {END} not found", file=sys.stderr)
        return 2
    args.write.write_text(pattern.sub(lambda _: f"{START}\n{table}\n{END}", text), encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
