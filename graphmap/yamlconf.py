"""Small helpers for reading YAML configuration with line numbers in errors.

``read_yaml(text, path)`` returns a ``Section`` tree: plain Python values plus, for
every mapping key and sequence item, the 1-based line where it was written, so a
bad value is reported as ``file:line: what is wrong``. The YAML is composed by
``graphmap.yamlnodes``; the tree is built eagerly because ``Section.take`` hands
out plain values and ``finish`` rejects the keys nobody took.
"""

from __future__ import annotations

from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import yaml

from graphmap.errors import InputError
from graphmap.yamlnodes import compose, construct, line_of


@dataclass
class Section:
    """A YAML mapping with the line of each key; ``take`` pops keys so that
    ``finish`` can reject whatever is left (unknown keys)."""

    path: str
    where: str  # dotted key path, for messages
    line: int
    values: dict[str, Any]
    lines: dict[str, int]

    def error(self, key: str | None, message: str) -> InputError:
        line = self.lines.get(key, self.line) if key is not None else self.line
        name = f"{self.where}.{key}" if self.where and key else (key or self.where or "document")
        return InputError(self.path, line, f"{name}: {message}")

    def has(self, key: str) -> bool:
        return key in self.values

    def take(self, key: str, default: Any = ..., *, kind: type | tuple = object) -> Any:
        if key not in self.values:
            if default is ...:
                raise self.error(None, f"missing required key '{key}'" + (f" in {self.where}" if self.where else ""))
            return default
        value = _plain(self.values.pop(key))
        if value is None and default is not ...:
            return default
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (isinstance(value, bool) and kind in (int, float)):
            kname = kind.__name__ if isinstance(kind, type) else "/".join(k.__name__ for k in kind)
            raise self.error(key, f"expected {kname}, got {value!r}")
        return value

    def number(self, key: str, default: Any = ..., *, minimum: float | None = None,
               positive: bool = False) -> float:
        value = self.take(key, default, kind=float)
        if value is None:
            return value
        if positive and not value > 0:
            raise self.error(key, f"must be positive, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be >= {minimum}, got {value!r}")
        return float(value)

    def vector(self, key: str, n: int, default: Any = ...) -> list[float]:
        value = self.take(key, default, kind=list)
        if value is None:
            return value
        if len(value) != n or not all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in value):
            raise self.error(key, f"expected a list of {n} numbers, got {value!r}")
        return [float(x) for x in value]

    def sections(self, key: str) -> list["Section"]:
        """A required list of mappings (e.g. the pieces of a pipe)."""
        if key not in self.values:
            raise self.error(None, f"missing required key '{key}'")
        node = self.values.pop(key)
        if not isinstance(node, Items) or not node.values or not all(isinstance(v, Section) for v in node.values):
            raise self.error(key, "expected a non-empty list of mappings")
        return list(node.values)

    def section(self, key: str, required: bool = True) -> "Section | None":
        if key not in self.values:
            if required:
                raise self.error(None, f"missing required section '{key}'")
            return None
        node = self.values.pop(key)
        if not isinstance(node, Section):
            raise self.error(key, "expected a mapping")
        return node

    def plain(self) -> dict[str, Any]:
        """The remaining keys as plain Python values (consumes them)."""
        out = {k: _plain(v) for k, v in self.values.items()}
        self.values.clear()
        return out

    def finish(self) -> None:
        for key in self.values:
            raise self.error(key, "unknown key")


@dataclass
class Items:
    """A YAML sequence with the line of each item."""

    values: list[Any]
    lines: list[int]


def _plain(value: Any) -> Any:
    if isinstance(value, Items):
        return [_plain(v) for v in value.values]
    if isinstance(value, Section):
        return {k: _plain(v) for k, v in value.values.items()}
    return value


def _convert(node: yaml.Node, path: str, where: str) -> Any:
    if isinstance(node, yaml.MappingNode):
        values: dict[str, Any] = {}
        lines: dict[str, int] = {}
        for k, v in node.value:
            key = construct(k) if not isinstance(k, yaml.ScalarNode) else k.value
            if not isinstance(key, str):
                raise InputError(path, line_of(k), f"keys must be strings, got {key!r}")
            if key in values:
                raise InputError(path, line_of(k), f"duplicate key '{key}'")
            values[key] = _convert(v, path, f"{where}.{key}" if where else key)
            lines[key] = line_of(k)
        return Section(path, where, line_of(node), values, lines)
    if isinstance(node, yaml.SequenceNode):
        return Items([_convert(v, path, where) for v in node.value], [line_of(v) for v in node.value])
    return construct(node)


def read_yaml(text: str, path: str | Path) -> Section:
    """Parse YAML text into a Section tree; syntax errors become InputError with the line."""
    path = str(path)
    node = compose(text, path, lambda exc: f"invalid YAML: {exc}")
    if node is None:
        raise InputError(path, 1, "empty file")
    root = _convert(node, path, "")
    if not isinstance(root, Section):
        raise InputError(path, 1, "expected a mapping at the top level")
    return root


def read_yaml_file(path: str | Path) -> Section:
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise InputError(p, None, f"cannot read: {exc.strerror}") from None
    return read_yaml(text, p)


def options_from_mapping(cls, d: dict | None, path: str | Path | None, what: str):
    """Build the frozen options dataclass ``cls`` from a config mapping whose keys are
    its field names: unknown keys, and values whose type does not match the field's
    default (bool, int, float, str; None allowed where the default is None), raise
    ``InputError`` naming ``path``; so do the class's own checks (ValueError)."""
    d = dict(d or {})
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise InputError(path, None, f"unknown {what} option(s): {', '.join(unknown)}"
                         f" (known: {', '.join(sorted(known))})")
    kwargs = {}
    for key, value in d.items():
        default = getattr(cls, key)
        try:
            kwargs[key] = _option_value(default, value)
        except TypeError as exc:
            raise InputError(path, None, f"{what} option {key}: {value!r}: {exc}") from None
    try:
        return cls(**kwargs)
    except ValueError as exc:
        raise InputError(path, None, str(exc)) from None


def _option_value(default: Any, value: Any) -> Any:
    if value is None and default is None:
        return None
    if isinstance(value, str) and not isinstance(default, (bool, str)) and _is_float_text(value):
        value = float(value)  # PyYAML (YAML 1.1) reads 1e-08, without a dot, as text
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise TypeError("expected true or false")
        return value
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, int):
        if not number or int(value) != value:
            raise TypeError("expected an integer")
        return int(value)
    if isinstance(default, float) or default is None:
        if not number:
            raise TypeError("expected a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise TypeError("expected a string")
    return value


def _is_float_text(text: str) -> bool:
    try:
        float(text)
    except ValueError:
        return False
    return True
