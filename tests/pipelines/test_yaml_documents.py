"""The parsed-YAML cache (``pipelines/yaml_documents.py``): a text parsed once is read back
from JSON, equal to what PyYAML gives; edits, other documents and bad input parse afresh."""

from __future__ import annotations

import datetime as dt

import pytest
import yaml

from gnss_outliers.pipelines import config as config_module
from gnss_outliers.pipelines import yaml_documents as yd


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    return tmp_path / "cache" / "gnss-outliers" / "yaml"


class NoYaml:
    """Stands in for PyYAML where a test proves a document came from the cache."""

    def __getattr__(self, name):
        raise AssertionError(f"PyYAML used (yaml.{name})")


def test_a_text_parsed_once_is_read_back_without_pyyaml(cache, monkeypatch):
    text = config_module.config_source(config_module.CATALOG_FILE)[0]
    first = yd.parse_yaml(text)
    assert first == yaml.safe_load(text)
    assert [p.name for p in cache.iterdir()] == [f"{yd.document_digest(text)}.json"]
    monkeypatch.setattr(yd, "yaml", NoYaml())
    again = yd.parse_yaml(text)
    assert again == first and again is not first


def test_types_and_values_survive_the_round_trip(cache, monkeypatch):
    text = ("a: 1\nb: 2.5\nc: .inf\nd: -.inf\ne: true\nf: null\ng: [x, 'y', 3]\n"
            "h: {i: 12345678901234567890, j: -0.0, k: 'ü ∑'}\nl: 1e-300\n")
    want = yaml.safe_load(text)
    yd.parse_yaml(text)
    monkeypatch.setattr(yd, "yaml", NoYaml())
    got = yd.parse_yaml(text)

    def typed(v):
        if isinstance(v, dict):
            return {k: typed(x) for k, x in v.items()}
        if isinstance(v, list):
            return [typed(x) for x in v]
        return (type(v).__name__, repr(v))
    assert typed(got) == typed(want)


def test_an_edited_text_parses_afresh(cache):
    assert yd.parse_yaml("a: 1\n") == {"a": 1}
    assert yd.parse_yaml("a: 2\n") == {"a": 2}
    assert len(list(cache.iterdir())) == 2


def test_another_pyyaml_parses_afresh(cache, monkeypatch):
    key = yd.document_digest("a: 1\n")
    monkeypatch.setattr(yd, "_pyyaml_identity", lambda: b"another install")
    assert yd.document_digest("a: 1\n") != key


@pytest.mark.parametrize("text", ["when: 2024-01-02\n", "1: one\n", "b: !!binary aGk=\n",
                                  "s: !!set {a: null}\n"])
def test_documents_json_cannot_hold_are_parsed_every_time(cache, text):
    got = yd.parse_yaml(text)
    assert got == yaml.safe_load(text)
    assert not cache.exists() or not list(cache.iterdir())
    if "2024" in text:
        assert got["when"] == dt.date(2024, 1, 2)


def test_invalid_yaml_names_its_line_and_is_never_kept(cache):
    with pytest.raises(yd.YamlSyntaxError) as err:
        yd.parse_yaml("a: 1\nb: [1, 2\nc: 3\n")
    assert err.value.line == 3 and "expected" in err.value.problem
    assert not cache.exists() or not list(cache.iterdir())


def test_a_damaged_entry_is_parsed_again_and_replaced(cache):
    yd.parse_yaml("a: 1\n")
    (entry,) = cache.iterdir()
    entry.write_text('{"a": ')
    assert yd.parse_yaml("a: 1\n") == {"a": 1}
    assert entry.read_text() == '{"a": 1}'


def test_a_cache_that_cannot_be_written_costs_only_the_parse(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    assert yd.parse_yaml("a: [1, 2]\n") == {"a": [1, 2]}


def test_the_loader_is_libyamls_where_pyyaml_has_it():
    """Every command's first read of a config: libyaml's safe loader, which gives the same
    documents as the pure-Python one."""
    if yaml.__with_libyaml__:
        assert yd.safe_loader() is yaml.CSafeLoader
    text = config_module.config_source(config_module.CATALOG_FILE)[0]
    assert yaml.load(text, Loader=yd.safe_loader()) == yaml.safe_load(text)


def test_a_config_error_names_the_file_and_line(tmp_path, cache):
    bad = tmp_path / "bad.yaml"
    bad.write_text("datasets:\n  x: [1\n")
    with pytest.raises(config_module.ConfigError, match=r"bad\.yaml line 3: not valid YAML"):
        config_module.load_yaml(bad)
