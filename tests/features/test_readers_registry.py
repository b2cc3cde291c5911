"""The registry of catalog readers: every reader loads and declares what it needs, the
registry imports nothing heavy, and its messages name the role or option."""

import inspect
import subprocess
import sys

import pytest

from gnss_outliers.features.readers import (OPTION_KINDS, READERS, FileRole, ReaderOption,
                                            ReaderSpec, reader_spec)


@pytest.mark.parametrize("name", sorted(READERS))
def test_every_reader_loads_and_declares_what_it_needs(name):
    spec = READERS[name]
    assert spec.name == name and spec.description
    read = spec.load()
    assert list(inspect.signature(read).parameters) == ["files", "options", "settings"]
    for role in spec.files:
        assert role.name and role.doc
    for opt in spec.options:
        assert opt.doc and opt.kind in OPTION_KINDS
        # an optional option without a default value says what happens then
        assert opt.required or opt.default is not None or "default:" in opt.doc, \
            f"{name}.{opt.name} has no default"
        if opt.default is not None:
            assert OPTION_KINDS[opt.kind](opt.default)
            assert not opt.choices or opt.default in opt.choices
    # the defaults alone must satisfy the reader (only required options are missing)
    required = {o.name for o in spec.options if o.required}
    missing = spec.problems({r.name: "x" for r in spec.files if r.required}, {})
    assert all(any(f"'{o}'" in m for o in required) for m in missing)


def test_registry_import_is_light():
    code = ("import sys; import gnss_outliers.features.readers as r; "
            "heavy = [m for m in ('numpy', 'pandas', 'pyarrow', 'scipy') if m in sys.modules]; "
            "assert not heavy, heavy; assert r.READERS")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_problems_name_the_role_or_option():
    spec = ReaderSpec("toy", "a toy reader", "rinex",
                      files=(FileRole("obs", "observations"),
                             FileRole("nav", "navigation", many=True),
                             FileRole("truth", "truth", required=False)),
                      options=(ReaderOption("week", "integer", "GPS week", required=True),
                               ReaderOption("mode", "string", "how", default="a",
                                            choices=("a", "b"))))
    assert spec.problems({"obs": "o", "nav": ["n"]}, {"week": 2158}) == []
    msgs = spec.problems({"nav": "n", "truth": ["t1", "t2"], "extra": "e"},
                         {"mode": "c", "speed": 1.0})
    text = "\n".join(msgs)
    assert "needs file role 'obs' (observations)" in text
    assert "takes no file role 'extra'" in text and "takes one path, not a list" in text
    assert "needs option 'week'" in text and "takes no option 'speed'" in text
    assert "option 'mode' of reader 'toy' must be one of ['a', 'b'], got 'c'" in text
    assert "must be a integer" in "\n".join(spec.problems({"obs": "o", "nav": "n"},
                                                         {"week": 2158.5}))
    assert spec.resolve_options({"week": 1}) == {"week": 1, "mode": "a"}
    with pytest.raises(KeyError, match="unknown reader 'nope'; known readers"):
        reader_spec("nope")
