"""Reading YAML node by node, so every error names the line it is on.

``yaml.compose`` keeps each node's start mark; the helpers here turn nodes into
typed Python values and raise ``InputError(path, line, ...)`` on anything
unexpected. Every reader of YAML with line numbers is built on this module:

* ``compose``, ``line_of``, ``construct``: the document's nodes, a node's 1-based
  line, a node's Python value (YAML 1.1 safe types);
* ``NodeReader``: typed access to single nodes (run.yaml, sim_truth.yaml in
  ``graphmap.io``);
* ``MapReader``: typed access to one mapping at a time, rejecting keys nobody
  asked for (the import spec, ``graphmap.importers.spec``);
* ``graphmap.yamlconf.read_yaml`` builds its value tree from ``compose``.

Each file format words its own messages; the readers keep theirs unchanged.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import yaml
from yaml.constructor import SafeConstructor

from graphmap.errors import InputError

_MISSING = object()


def line_of(node: yaml.Node | None) -> int | None:
    """The 1-based line where ``node`` starts (None for no node)."""
    return None if node is None else node.start_mark.line + 1


def compose(text: str, path: str | Path, message: Callable[[yaml.YAMLError], str]) -> yaml.Node | None:
    """The root node of the YAML ``text`` (None when it holds no document); a syntax
    error is an InputError on the line PyYAML marks, worded by ``message(exc)``."""
    try:
        return yaml.compose(text, Loader=yaml.SafeLoader)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
        raise InputError(path, None if mark is None else mark.line + 1, message(exc)) from None


def construct(node: yaml.Node):
    """The Python value of ``node`` (YAML 1.1 safe types); PyYAML's errors pass through."""
    return SafeConstructor().construct_object(node, deep=True)


def show(node: yaml.Node) -> str:
    """A node as a message shows it: a scalar's text, or what kind of collection it is."""
    if isinstance(node, yaml.ScalarNode):
        return repr(node.value)
    return "a list" if isinstance(node, yaml.SequenceNode) else "a mapping"


# --- one node at a time -----------------------------------------------------------
class NodeReader:
    """Typed access to composed YAML nodes, raising InputError with the node's line."""

    def __init__(self, path: str | Path):
        self.path = path

    def error(self, node: yaml.Node | None, message: str) -> InputError:
        return InputError(self.path, line_of(node), message)

    def value(self, node: yaml.Node):
        try:
            return construct(node)
        except yaml.YAMLError as exc:
            raise self.error(node, f"invalid value: {exc}") from None

    def mapping(self, node: yaml.Node | None, what: str, allowed: Sequence[str],
                required: Sequence[str] = (), owner: yaml.Node | None = None
                ) -> dict[str, tuple[yaml.Node, yaml.Node]]:
        """{key: (key_node, value_node)}; unknown, duplicate and missing keys are errors.
        A missing key is reported on the line of ``owner`` (the key naming this mapping)."""
        if not isinstance(node, yaml.MappingNode):
            raise self.error(node, f"{what} must be a mapping of keys to values")
        out: dict[str, tuple[yaml.Node, yaml.Node]] = {}
        for key_node, value_node in node.value:
            key = self.value(key_node) if isinstance(key_node, yaml.ScalarNode) else None
            if not isinstance(key, str):
                raise self.error(key_node, f"{what}: keys must be strings")
            if key in out:
                raise self.error(key_node, f"{what}: duplicate key {key!r}")
            if key not in allowed:
                raise self.error(key_node, f"{what}: unknown key {key!r} (allowed: {', '.join(allowed)})")
            out[key] = (key_node, value_node)
        for key in required:
            if key not in out:
                raise self.error(owner or node, f"{what}: missing required key {key!r}")
        return out

    def is_null(self, node: yaml.Node) -> bool:
        return isinstance(node, yaml.ScalarNode) and node.tag == "tag:yaml.org,2002:null"

    def string(self, node: yaml.Node, name: str) -> str:
        v = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if not isinstance(v, str) or not v.strip():
            raise self.error(node, f"{name} must be a non-empty string")
        return v

    def number(self, node: yaml.Node, name: str, *, minimum: float | None = None,
               positive: bool = False, maximum: float | None = None) -> float:
        v = self.value(node) if isinstance(node, yaml.ScalarNode) else None
        if isinstance(v, str) and node.style is None:  # YAML 1.1 reads 1e-3 as a string
            try:
                v = float(v)
            except ValueError:
                pass
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise self.error(node, f"{name} must be a number, got {show(node)}")
        v = float(v)
        if not math.isfinite(v):
            raise self.error(node, f"{name} must be finite, got {v}")
        if positive and not v > 0:
            raise self.error(node, f"{name} must be positive, got {v!r}")
        if minimum is not None and v < minimum:
            raise self.error(node, f"{name} must be >= {minimum!r}, got {v!r}")
        if maximum is not None and v > maximum:
            raise self.error(node, f"{name} must be <= {maximum!r}, got {v!r}")
        return v

    def sequence(self, node: yaml.Node, name: str, length: int | None = None) -> list[yaml.Node]:
        if not isinstance(node, yaml.SequenceNode):
            raise self.error(node, f"{name} must be a list, got {show(node)}")
        if length is not None and len(node.value) != length:
            raise self.error(node, f"{name} must have {length} elements, got {len(node.value)}")
        return list(node.value)

    def vector3(self, node: yaml.Node, name: str) -> np.ndarray:
        items = self.sequence(node, name, 3)
        return np.array([self.number(n, f"{name}[{i}]") for i, n in enumerate(items)])

    def windows(self, node: yaml.Node, name: str) -> tuple[tuple[float, float], ...]:
        out = []
        for i, item in enumerate(self.sequence(node, name)):
            pair = self.sequence(item, f"{name}[{i}]", 2)
            t0 = self.number(pair[0], f"{name}[{i}][0]")
            t1 = self.number(pair[1], f"{name}[{i}][1]")
            if not t1 > t0:
                raise self.error(item, f"{name}[{i}]: window end {t1!r} must be after its start {t0!r}")
            out.append((t0, t1))
        return tuple(out)


# --- one mapping at a time --------------------------------------------------------
def scalar_value(path: Path, node: yaml.Node):
    """The Python value of a scalar node (YAML 1.1 safe types)."""
    if not isinstance(node, yaml.ScalarNode):
        raise InputError(path, line_of(node), "expected a single value, not a list or mapping")
    try:
        return construct(node)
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
