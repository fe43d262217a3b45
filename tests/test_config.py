from dataclasses import dataclass, field

import pytest

from metacal import MetacalError
from metacal.config import from_mapping, to_mapping


@dataclass(frozen=True)
class Inner:
    a: float = 1.0

    def __post_init__(self):
        if self.a < 0:
            raise MetacalError(f"a must be >= 0, got {self.a}")


@dataclass(frozen=True)
class Outer:
    x: tuple = (1.0, 2.0)
    inner: Inner = field(default_factory=Inner)


def test_round_trip_and_nested():
    cfg = from_mapping(Outer, {"x": (3.0, 4.0), "inner": {"a": 2.0}})
    assert cfg == Outer(x=(3.0, 4.0), inner=Inner(a=2.0))
    assert to_mapping(cfg) == {"x": [3.0, 4.0], "inner": {"a": 2.0}}
    assert from_mapping(Outer, {"x": tuple(to_mapping(cfg)["x"]), "inner": {"a": 2.0}}) == cfg


@pytest.mark.parametrize("data, fragment", [
    ({"y": 1}, "unknown key(s) y"),
    ({"inner": {"b": 1}}, "unknown key(s) b"),
    ({"inner": {"a": -1.0}}, "a must be >= 0"),
    ([1, 2], "must be a table"),
])
def test_rejects_with_one_line(data, fragment):
    with pytest.raises(MetacalError) as exc:
        from_mapping(Outer, data, "test config")
    msg = str(exc.value)
    assert fragment in msg and len(msg.splitlines()) == 1


def test_names_from_list_refuses_unknown_and_empty_lists():
    from metacal.config import names_from_list

    assert names_from_list(" a, b ,", ["a", "b", "c"], "method") == ["a", "b"]
    for text in ("a,zz", ",,"):
        with pytest.raises(MetacalError, match=r"unknown method\(s\) .*choose from a, b, c"):
            names_from_list(text, ["a", "b", "c"], "method")
