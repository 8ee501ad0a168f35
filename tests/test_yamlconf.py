"""The shared options reader and the YAML-with-lines reader."""

from dataclasses import dataclass

import pytest

from graphmap.errors import InputError
from graphmap.yamlconf import options_from_mapping, read_yaml


@dataclass(frozen=True)
class _Opts:
    n: int = 3
    x: float = 1.0
    flag: bool = True
    kind: str = "a"
    maybe: float | None = None

    def __post_init__(self):
        if self.x <= 0:
            raise ValueError("x must be positive")


def test_values_are_typed_like_the_defaults():
    o = options_from_mapping(_Opts, {"n": 4.0, "x": 2, "flag": False, "kind": "b", "maybe": "1e-08"}, "o.yaml", "t")
    assert o == _Opts(4, 2.0, False, "b", 1e-08) and isinstance(o.n, int) and isinstance(o.x, float)
    assert options_from_mapping(_Opts, None, "o.yaml", "t") == _Opts()


@pytest.mark.parametrize("d, words", [
    ({"m": 1}, "unknown t option(s): m"),
    ({"n": 1.5}, "expected an integer"),
    ({"x": "fast"}, "expected a number"),
    ({"x": True}, "expected a number"),
    ({"flag": "yes"}, "expected true or false"),
    ({"kind": 3}, "expected a string"),
    ({"x": -1.0}, "x must be positive"),
])
def test_bad_values_name_the_file(d, words):
    with pytest.raises(InputError) as exc:
        options_from_mapping(_Opts, d, "o.yaml", "t")
    assert words in str(exc.value) and "o.yaml" in str(exc.value)


def test_unknown_key_reports_its_line():
    root = read_yaml("a: 1\nb:\n  c: 2\n  d: 3\n", "f.yaml")
    b = root.section("b")
    assert b.take("c", kind=int) == 2
    with pytest.raises(InputError, match=r"f.yaml:4: b.d: unknown key"):
        b.finish()
