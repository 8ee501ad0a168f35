"""Reading a YAML document node by node, so every error names the line it is on.

``yaml.compose`` keeps each node's start mark; the accessors below turn nodes
into typed Python values and raise ``InputError(path, line, ...)`` on anything
unexpected (wrong type, unknown key, missing key). Internal to the importers.
"""

from __future__ import annotations

import math
from pathlib import Path

import yaml
from yaml.constructor import SafeConstructor

from graphmap.errors import InputError

_MISSING = object()


def compose_file(path: Path) -> yaml.Node:
    """The root node of the YAML file at ``path`` (a mapping), or InputError."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise InputError(path, None, "file not found") from None
    except UnicodeDecodeError as exc:
        raise InputError(path, None, f"not UTF-8 text ({exc.reason})") from None
    except OSError as exc:
        raise InputError(path, None, f"cannot read: {exc.strerror}") from None
    try:
        node = yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = None if mark is None else mark.line + 1
        raise InputError(path, line, f"YAML syntax error: {exc.problem}") from None
    except yaml.YAMLError as exc:
        raise InputError(path, None, f"YAML error: {exc}") from None
    if node is None:
        raise InputError(path, None, "empty file")
    if not isinstance(node, yaml.MappingNode):
        raise InputError(path, line_of(node), "the document must be a mapping of keys to values")
    return node


def line_of(node: yaml.Node) -> int:
    return node.start_mark.line + 1


def scalar_value(path: Path, node: yaml.Node):
    """The Python value of a scalar node (YAML 1.1 safe types)."""
    if not isinstance(node, yaml.ScalarNode):
        raise InputError(path, line_of(node), "expected a single value, not a list or mapping")
    try:
        return SafeConstructor().construct_object(node, deep=True)
    except yaml.YAMLError as exc:
        raise InputError(path, line_of(node), f"bad value: {exc}") from None


class MapReader:
    """Typed access to one YAML mapping; ``done()`` rejects keys nobody asked for."""

    def __init__(self, path: Path, node: yaml.Node, where: str, key_line: int | None = None):
        if not isinstance(node, yaml.MappingNode):
            raise InputError(path, line_of(node), f"{where}: expected a mapping of keys to values")
        self.path = path
        self.node = node
        self.where = where
        self._line = key_line if key_line is not None else line_of(node)
        self._items: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        for k, v in node.value:
            key = scalar_value(path, k)
            if not isinstance(key, str):
                raise InputError(path, line_of(k), f"{where}: keys must be names, got {key!r}")
            if key in self._items:
                raise InputError(path, line_of(k), f"{where}: key {key!r} appears twice")
            self._items[key] = (k, v)
        self._used: set[str] = set()

    @property
    def line(self) -> int:
        """The line of the key that opens this mapping (or of the mapping itself)."""
        return self._line

    def has(self, key: str) -> bool:
        return key in self._items

    def key_line(self, key: str) -> int:
        return line_of(self._items[key][0]) if key in self._items else self.line

    def node_of(self, key: str) -> yaml.Node | None:
        self._used.add(key)
        item = self._items.get(key)
        return None if item is None else item[1]

    def _raw(self, key: str, default):
        node = self.node_of(key)
        if node is None:
            if default is _MISSING:
                raise InputError(self.path, self.line, f"{self.where}: missing key {key!r}")
            return default, None
        return scalar_value(self.path, node), node

    def error(self, key: str, message: str) -> InputError:
        node = self._items.get(key)
        line = self.line if node is None else line_of(node[1])
        return InputError(self.path, line, f"{self.where}.{key}: {message}")

    def str(self, key: str, default=_MISSING, choices: tuple[str, ...] | None = None) -> str | None:
        value, node = self._raw(key, default)
        if node is None:
            return value
        if not isinstance(value, str):
            raise self.error(key, f"expected text, got {value!r}")
        if choices is not None and value not in choices:
            raise self.error(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def bool(self, key: str, default=_MISSING) -> bool:
        value, node = self._raw(key, default)
        if node is not None and not isinstance(value, bool):
            raise self.error(key, f"expected true or false, got {value!r}")
        return value

    def int(self, key: str, default=_MISSING, minimum: int | None = None) -> int | None:
        value, node = self._raw(key, default)
        if node is None:
            return value
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected a whole number, got {value!r}")
        if minimum is not None and value < minimum:
            raise self.error(key, f"must be at least {minimum}, got {value}")
        return value

    def float(self, key: str, default=_MISSING, positive: bool = False) -> float | None:
        value, node = self._raw(key, default)
        if node is None:
            return value
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise self.error(key, f"expected a number, got {value!r}")
        value = float(value)
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if positive and value <= 0.0:
            raise self.error(key, f"must be positive, got {value}")
        return value

    def map(self, key: str, required: bool = True) -> "MapReader | None":
        node = self.node_of(key)
        if node is None:
            if required:
                raise InputError(self.path, self.line, f"{self.where}: missing section {key!r}")
            return None
        return MapReader(self.path, node, f"{self.where}.{key}", line_of(self._items[key][0]))

    def seq(self, key: str, required: bool = True) -> list[yaml.Node] | None:
        node = self.node_of(key)
        if node is None:
            if required:
                raise InputError(self.path, self.line, f"{self.where}: missing list {key!r}")
            return None
        if not isinstance(node, yaml.SequenceNode):
            raise InputError(self.path, line_of(node), f"{self.where}.{key}: expected a list")
        return list(node.value)

    def done(self) -> None:
        for key, (knode, _) in self._items.items():
            if key not in self._used:
                raise InputError(self.path, line_of(knode), f"{self.where}: unknown key {key!r}")
