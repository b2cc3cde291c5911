"""The validated settings records the configs are made of (``pipelines/settings_base.py``):
every type form the config uses, accepted and coerced as pydantic's lax mode does, every
refusal with its location and message, and the record methods (dump, copy, equality)."""

from __future__ import annotations

import copy
import json
import pickle
import subprocess
import sys
from typing import Any, Literal

import pytest

from gnss_outliers.pipelines import config as C
from gnss_outliers.pipelines.settings_base import (Field, StrictSettings, ValidationError,
                                                   field_validator, model_validator)


class Inner(StrictSettings):
    a: int = Field(1, ge=0)
    name: str = "x"


class Record(StrictSettings):
    """Every annotation form of the config."""

    text: str = ""
    count: int = 0
    ratio: float = 0.0
    flag: bool = False
    maybe: str | None = None
    maybe_f: float | None = None
    kind: Literal["batch", "incremental"] = "batch"
    names: tuple[str, ...] = ()
    pair: tuple[float, float] | None = None
    triple: tuple[float, float, float] = (0.5, 0.25, 0.25)
    axes: tuple[Literal["receiver", "place"], ...] = ()
    files: dict[str, str | list[str]] = Field(default_factory=dict)
    options: dict[str, Any] = Field(default_factory=dict)
    windows: dict[str, tuple[float, float]] = Field(default_factory=dict)
    params: dict[str, dict] = Field(default_factory=dict)
    scalars: dict[str, float | int | bool | str | None] = Field(default_factory=dict)
    nested: dict[str, dict[str, float | int | bool | str | None]] = Field(default_factory=dict)
    inner: Inner = Inner()
    inner_f: Inner = Field(default_factory=lambda: Inner(a=2))
    entries: dict[str, Inner] = Field(default_factory=dict)


def errors_of(model, data) -> list[tuple[tuple, str]]:
    with pytest.raises(ValidationError) as ei:
        model.model_validate(data)
    return [(e["loc"], e["msg"]) for e in ei.value.errors()]


# --------------------------------------------------------------------------- accepted

@pytest.mark.parametrize("field,given,kept", [
    ("text", "abc", "abc"),
    ("count", 3, 3), ("count", 3.0, 3), ("count", "3", 3), ("count", " 4 ", 4),
    ("count", True, 1),
    ("ratio", 2, 2.0), ("ratio", 0.5, 0.5), ("ratio", "1.5", 1.5), ("ratio", True, 1.0),
    ("flag", True, True), ("flag", 1, True), ("flag", 0, False), ("flag", "yes", True),
    ("flag", "off", False),
    ("maybe", None, None), ("maybe", "s", "s"), ("maybe_f", 1, 1.0), ("maybe_f", None, None),
    ("kind", "incremental", "incremental"),
    ("names", ["a", "b"], ("a", "b")), ("names", ("a",), ("a",)), ("names", [], ()),
    ("pair", [1, 2.5], (1.0, 2.5)), ("pair", None, None),
    ("triple", [0.7, 0.15, 0.15], (0.7, 0.15, 0.15)),
    ("axes", ["place", "receiver"], ("place", "receiver")),
    ("files", {"obs": "a.obs", "nav": ["n1", "n2"]}, {"obs": "a.obs", "nav": ["n1", "n2"]}),
    ("options", {"x": [1, {"y": None}]}, {"x": [1, {"y": None}]}),
    ("windows", {"train": [0, 10]}, {"train": (0.0, 10.0)}),
    ("params", {"xgboost": {"depth": 3}}, {"xgboost": {"depth": 3}}),
    ("scalars", {"a": 1, "b": True, "c": 1.5, "d": "s", "e": None},
     {"a": 1, "b": True, "c": 1.5, "d": "s", "e": None}),
    ("nested", {"v": {"k": False, "n": 2}}, {"v": {"k": False, "n": 2}}),
])
def test_each_type_form_accepts_and_coerces(field, given, kept):
    got = Record.model_validate({field: given}).__dict__[field]
    assert got == kept and type(got) is type(kept)
    if isinstance(kept, dict):
        for k in kept:
            assert type(got[k]) is type(kept[k])


def test_a_union_keeps_a_value_of_exactly_one_of_its_types():
    s = Record(scalars={"b": True, "i": 1, "f": 1.0, "s": "1"}).scalars
    assert [type(v) for v in s.values()] == [bool, int, float, str]
    # no exact member: the members in order (float first)
    assert Record(scalars={"x": 2**70}).scalars["x"] == 2**70  # an int stays an int

    class U(StrictSettings):
        v: float | int = 0

    assert type(U(v=True).v) is float  # bool: not a member, float is tried first


def test_records_nest_from_mappings_and_instances_are_taken_as_they_are():
    own = Inner(a=5)
    r = Record(inner=own, entries={"p": {"a": 3}, "q": own})
    assert r.inner is own and r.entries["q"] is own
    assert r.entries["p"] == Inner(a=3) and isinstance(r.entries["p"], Inner)


def test_defaults_are_the_declared_ones_and_factories_run_per_record():
    a, b = Record(), Record()
    assert a.inner == Inner() and a.inner_f == Inner(a=2) and a.triple == (0.5, 0.25, 0.25)
    assert a.files == {} and a.files is not b.files

    class Mutable(StrictSettings):
        items: dict[str, int] = {}  # a mutable default is copied, as pydantic does

    assert Mutable().items is not Mutable().items


# --------------------------------------------------------------------------- refused

@pytest.mark.parametrize("data,expected", [
    ({"text": 1}, [(("text",), "Input should be a valid string")]),
    ({"count": "zero"}, [(("count",), "Input should be a valid integer, unable to parse "
                                      "string as an integer")]),
    ({"count": 2.5}, [(("count",),
                       "Input should be a valid integer, got a number with a fractional part")]),
    ({"count": float("nan")}, [(("count",), "Input should be a finite number")]),
    ({"count": [1]}, [(("count",), "Input should be a valid integer")]),
    ({"ratio": "many"}, [(("ratio",),
                          "Input should be a valid number, unable to parse string as a number")]),
    ({"ratio": None}, [(("ratio",), "Input should be a valid number")]),
    ({"flag": 2}, [(("flag",), "Input should be a valid boolean, unable to interpret input")]),
    ({"flag": "maybe"}, [(("flag",),
                          "Input should be a valid boolean, unable to interpret input")]),
    ({"flag": []}, [(("flag",), "Input should be a valid boolean")]),
    ({"maybe": 3}, [(("maybe",), "Input should be a valid string")]),
    ({"kind": "online"}, [(("kind",), "Input should be 'batch' or 'incremental'")]),
    ({"kind": ["batch"]}, [(("kind",), "Input should be 'batch' or 'incremental'")]),
    ({"names": "abc"}, [(("names",), "Input should be a valid tuple")]),
    ({"names": ["a", 2, 3]}, [(("names", 1), "Input should be a valid string"),
                              (("names", 2), "Input should be a valid string")]),
    ({"pair": [1, 2, 3]}, [(("pair",),
                            "Tuple should have at most 2 items after validation, not 3")]),
    ({"pair": [1]}, [(("pair", 1), "Field required")]),
    ({"pair": "ab"}, [(("pair",), "Input should be a valid tuple")]),
    ({"axes": ["city"]}, [(("axes", 0), "Input should be 'receiver' or 'place'")]),
    ({"files": {"obs": 3}}, [(("files", "obs", "str"), "Input should be a valid string"),
                             (("files", "obs", "list[str]"), "Input should be a valid list")]),
    ({"files": ["a"]}, [(("files",), "Input should be a valid dictionary")]),
    ({"files": {1: "a"}}, [(("files", 1, "[key]"), "Input should be a valid string")]),
    ({"windows": {"w": [0]}}, [(("windows", "w", 1), "Field required")]),
    ({"params": {"m": 3}}, [(("params", "m"), "Input should be a valid dictionary")]),
    ({"scalars": {"a": [1]}}, [(("scalars", "a", "float"), "Input should be a valid number"),
                               (("scalars", "a", "int"), "Input should be a valid integer"),
                               (("scalars", "a", "bool"), "Input should be a valid boolean"),
                               (("scalars", "a", "str"), "Input should be a valid string")]),
    ({"nested": {"v": {"k": {}}}}, [(("nested", "v", "k", t), m) for t, m in (
        ("float", "Input should be a valid number"), ("int", "Input should be a valid integer"),
        ("bool", "Input should be a valid boolean"), ("str", "Input should be a valid string"))]),
    ({"inner": 3}, [(("inner",), "Input should be a valid dictionary or instance of Inner")]),
    ({"inner": {"a": -1, "b": 0}}, [(("inner", "a"), "Input should be greater than or equal to 0"),
                                    (("inner", "b"), "Extra inputs are not permitted")]),
    ({"entries": {"e": {"a": "x"}}}, [(("entries", "e", "a"), "Input should be a valid integer, "
                                       "unable to parse string as an integer")]),
    ({"typo": 1}, [(("typo",), "Extra inputs are not permitted")]),
])
def test_each_refusal_names_its_location(data, expected):
    assert errors_of(Record, data) == expected


def test_every_fields_error_is_collected_in_field_order_then_the_extra_keys():
    errs = errors_of(Record, {"zz": 1, "count": "x", "kind": "k", "inner": {"a": -2}})
    assert [loc for loc, _ in errs] == [("count",), ("kind",), ("inner", "a"), ("zz",)]


class Bounded(StrictSettings):
    required: str = Field(pattern=r"^[a-z0-9_]+$", description="a name")
    ge0: float = Field(0.0, ge=0)
    gt0: float = Field(1.0, gt=0)
    le100: int = Field(1, le=100)
    lt90: float = Field(0.0, lt=90)
    maybe: str | None = Field(None, pattern=r"^[a-z]+$")


@pytest.mark.parametrize("data,expected", [
    ({}, [(("required",), "Field required")]),
    ({"required": "A b"}, [(("required",), "String should match pattern '^[a-z0-9_]+$'")]),
    ({"required": "ab\n"}, [(("required",), "String should match pattern '^[a-z0-9_]+$'")]),
    ({"required": "a", "ge0": -1}, [(("ge0",), "Input should be greater than or equal to 0")]),
    ({"required": "a", "gt0": 0}, [(("gt0",), "Input should be greater than 0")]),
    ({"required": "a", "le100": 101}, [(("le100",), "Input should be less than or equal to 100")]),
    ({"required": "a", "lt90": 90}, [(("lt90",), "Input should be less than 90")]),
    ({"required": "a", "lt90": float("nan")}, [(("lt90",), "Input should be less than 90")]),
    ({"required": "a", "maybe": "B"}, [(("maybe",), "String should match pattern '^[a-z]+$'")]),
])
def test_constraints(data, expected):
    assert errors_of(Bounded, data) == expected


def test_constraints_pass_inside_and_none_of_an_optional_field():
    b = Bounded(required="ok_1", ge0=0, gt0=1e-9, le100=100, lt90=89.9, maybe=None)
    assert (b.ge0, b.le100, b.maybe) == (0.0, 100, None)


def test_the_top_level_must_be_a_mapping():
    assert errors_of(Inner, 5) == [((), "Input should be a valid dictionary or instance of Inner")]
    own = Inner()
    assert Inner.model_validate(own) is own


def test_a_validation_error_is_a_value_error_listing_its_problems():
    with pytest.raises(ValueError) as ei:
        Record(count="x", typo=1)
    exc = ei.value
    assert isinstance(exc, ValidationError) and exc.error_count() == 2
    text = str(exc)
    assert text.startswith("2 validation errors for Record\ncount\n  Input should be a valid "
                           "integer") and "\ntypo\n  Extra inputs are not permitted" in text
    assert {"loc", "msg"} <= set(exc.errors()[0])
    again = pickle.loads(pickle.dumps(exc))  # crosses process boundaries (the executor)
    assert again.errors() == exc.errors()


# --------------------------------------------------------------------------- validators

class Validated(StrictSettings):
    name: str = "a"
    other: str = "b"
    count: int = 1
    low: float = 0.0
    high: float = 1.0
    seen: tuple = ()

    @field_validator("name", "other")
    @classmethod
    def _known(cls, v, info):
        if v not in ("a", "b", "c"):
            raise ValueError(f"unknown {info.field_name} '{v}'")
        return v

    @field_validator("count")
    @classmethod
    def _doubled(cls, v):
        if v >= 100:
            raise AssertionError("too many")
        return v * 2

    @model_validator(mode="after")
    def _ordered(self):
        if not self.high > self.low:
            raise ValueError(f"high ({self.high}) is not above low ({self.low})")
        return self


def test_field_validators_run_after_coercion_with_the_field_name():
    assert Validated(count="3").count == 6  # coerced, then the validator
    assert errors_of(Validated, {"name": "z", "other": "y"}) == [
        (("name",), "Value error, unknown name 'z'"),
        (("other",), "Value error, unknown other 'y'")]
    assert errors_of(Validated, {"count": 200}) == [(("count",), "Assertion failed, too many")]
    # a value of the wrong type never reaches the validator
    assert errors_of(Validated, {"name": 1}) == [(("name",), "Input should be a valid string")]
    # validators are classmethods still callable on the class
    assert Validated._known("c", type("I", (), {"field_name": "name"})) == "c"


def test_the_model_validator_runs_once_the_fields_are_valid():
    assert errors_of(Validated, {"low": 2.0}) == [
        ((), "Value error, high (1.0) is not above low (2.0)")]
    # with a field error it does not run
    assert errors_of(Validated, {"low": 2.0, "count": "x"}) == [
        (("count",), "Input should be a valid integer, unable to parse string as an integer")]

    class Holder(StrictSettings):
        v: Validated = Validated()

    assert errors_of(Holder, {"v": {"low": 5}}) == [
        (("v",), "Value error, high (1.0) is not above low (5.0)")]


def test_a_subclass_inherits_fields_and_validators():
    class More(Validated):
        extra: int = 0

    assert list(More.model_fields) == [*Validated.model_fields, "extra"]
    assert More(count=2, extra=1).count == 4
    assert errors_of(More, {"name": "q"}) == [(("name",), "Value error, unknown name 'q'")]


def test_declaration_mistakes_fail_when_the_class_is_created():
    with pytest.raises(TypeError, match="unknown field 'nope'"):
        class Bad(StrictSettings):
            x: int = 0

            @field_validator("nope")
            @classmethod
            def _v(cls, v):
                return v
    with pytest.raises(TypeError, match="not supported"):
        class Bad2(StrictSettings):
            x: set[int] = set()
    with pytest.raises(TypeError, match="cannot resolve"):
        class Bad3(StrictSettings):
            x: Undefined = 0  # noqa: F821
    with pytest.raises(ValueError, match="mode='after'"):
        model_validator(mode="before")


def test_a_record_defined_in_a_function_may_name_the_functions_records():
    class Leaf(StrictSettings):
        v: int = 0

    class Tree(StrictSettings):
        leaves: dict[str, Leaf] = Field(default_factory=dict)
        first: Leaf | None = None

    t = Tree.model_validate({"leaves": {"a": {"v": "2"}}, "first": {"v": 1}})
    assert t.leaves["a"] == Leaf(v=2) and t.first == Leaf(v=1)


# --------------------------------------------------------------------------- the record

def full_record() -> Record:
    return Record.model_validate({
        "text": "t", "count": 2, "ratio": 0.5, "flag": True, "maybe": "m", "kind": "batch",
        "names": ["a", "b"], "pair": [1, 2], "axes": ["place"],
        "files": {"obs": "o", "nav": ["n"]}, "options": {"k": [1, 2], "d": {"x": [1, 2]}},
        "windows": {"w": [0, 5]}, "params": {"m": {"p": 1}},
        "scalars": {"a": 1, "b": None}, "nested": {"v": {"s": "x"}},
        "inner": {"a": 4}, "entries": {"e": {"a": 1, "name": "n"}}})


def test_frozen():
    r = full_record()
    with pytest.raises(ValidationError, match="Instance is frozen"):
        r.count = 3
    with pytest.raises(ValidationError, match="Instance is frozen"):
        del r.count
    assert r.count == 2
    assert not hasattr(Record, "count")  # the class holds no defaults, its fields do


def test_model_dump_nests_records_and_keeps_tuples():
    d = full_record().model_dump()
    assert d["names"] == ("a", "b") and d["pair"] == (1.0, 2.0)
    assert d["inner"] == {"a": 4, "name": "x"} and d["entries"] == {"e": {"a": 1, "name": "n"}}
    assert d["windows"] == {"w": (0.0, 5.0)} and list(d) == list(Record.model_fields)
    assert Record.model_validate(d) == full_record()


def test_model_dump_json_mode_is_json_types_only():
    d = full_record().model_dump(mode="json")
    assert d["names"] == ["a", "b"] and d["pair"] == [1.0, 2.0] and d["triple"] == [0.5, 0.25, 0.25]
    assert d["windows"] == {"w": [0.0, 5.0]} and d["options"]["d"] == {"x": [1, 2]}
    assert json.loads(json.dumps(d)) == d
    assert Record.model_validate(d) == full_record()
    # a tuple inside an Any field is a list in JSON too
    assert Record(options={"t": (1, (2,))}).model_dump(mode="json")["options"] == {"t": [1, [2]]}
    assert Record.model_validate(json.loads(json.dumps(d))) == full_record()


def test_model_dump_include_and_exclude():
    r = full_record()
    assert list(r.model_dump(include={"text", "count"})) == ["text", "count"]
    assert "names" not in r.model_dump(mode="json", exclude={"names"})
    with pytest.raises(ValueError):
        r.model_dump(mode="yaml")


def test_model_copy_updates_without_validating():
    r = full_record()
    c = r.model_copy(update={"count": "not checked", "inner": Inner(a=9)})
    assert c.count == "not checked" and c.inner.a == 9 and r.count == 2 and type(c) is Record
    assert r.model_copy() == r and r.model_copy() is not r
    deep = r.model_copy(deep=True)
    assert deep == r and deep.files is not r.files


def test_equality_and_hash_by_values():
    a, b = full_record(), full_record()
    assert a == b and hash(a) == hash(b) and len({a, b}) == 1
    assert a != a.model_copy(update={"count": 3})
    assert Inner() != Bounded(required="a") and Inner() != {"a": 1, "name": "x"}
    assert hash(Record()) == hash(Record())


def test_repr_and_fields():
    assert repr(Inner(a=2)) == "Inner(a=2, name='x')"
    assert str(Inner()) == "a=1 name='x'"
    assert dict(Inner()) == {"a": 1, "name": "x"}
    f = Bounded.model_fields
    assert f["required"].default is ... and f["required"].is_required()
    assert f["required"].description == "a name" and f["ge0"].default == 0.0
    assert Record.model_fields["inner_f"].default_factory() == Inner(a=2)
    assert Record.model_fields["pair"].annotation == (tuple[float, float] | None)


def test_pickle_and_copy():
    r = full_record()
    for protocol in range(pickle.HIGHEST_PROTOCOL + 1):
        assert pickle.loads(pickle.dumps(r, protocol=protocol)) == r
    assert copy.copy(r) == r and copy.deepcopy(r) == r


# --------------------------------------------------------------------------- the config

def test_config_errors_carry_nested_locations():
    with pytest.raises(ValidationError) as ei:
        C.ExperimentConfig.model_validate({
            "experiment": "x", "datasets": ["d"],
            "stages": {"train": {"split": [0.5, 0.2, 0.2]}, "ingest": {"rss_window": 0}}})
    errs = [(e["loc"], e["msg"]) for e in ei.value.errors()]
    assert errs == [
        (("stages", "ingest", "rss_window"), "Input should be greater than or equal to 1"),
        (("stages", "train", "split"),
         "Value error, split fractions [0.5, 0.2, 0.2] must be >= 0 and sum to 1")]
    assert C._format_errors("exp.yaml", ei.value).splitlines() == [
        "exp.yaml: field 'stages.ingest.rss_window': Input should be greater than or equal to 1",
        "exp.yaml: field 'stages.train.split': Value error, split fractions [0.5, 0.2, 0.2] "
        "must be >= 0 and sum to 1"]


def test_every_builtin_config_round_trips_through_its_dumps():
    cat = C.load_catalog(env=False)
    for entry in cat.datasets.values():
        assert C.DatasetEntry.model_validate(entry.model_dump(mode="json")) == entry
    for name in C.builtin_config_names():
        cfg = C.load_experiment(name, cat)
        assert C.ExperimentConfig.model_validate(cfg.model_dump()) == cfg
        assert C.ExperimentConfig.model_validate(cfg.model_dump(mode="json")) == cfg
        assert C.config_hash(cfg) == C.config_hash(cfg.model_dump(mode="json"))
        assert pickle.loads(pickle.dumps(cfg)) == cfg


def test_the_config_loads_no_pydantic():
    code = ("import sys, gnss_outliers.pipelines.config as c; c.load_experiment('default'); "
            "print([m for m in sys.modules if m.split('.')[0] in ('pydantic', 'pydantic_core')])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"
