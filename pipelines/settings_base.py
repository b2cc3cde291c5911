"""Frozen, validated settings records declared by type annotations.

A small stand-in for the part of pydantic the configs use (``pipelines/config.py``), without
its import and schema-building cost at every command's start-up::

    class Window(StrictSettings):
        length: int = Field(10, ge=1, le=200)
        kernel: Literal["gaussian", "cauchy"] = "gaussian"

        @field_validator("length")
        @classmethod
        def _even(cls, v):
            if v % 2:
                raise ValueError("length must be even")
            return v

    Window.model_validate({"length": 12})   # or Window(length=12)

A record validates on construction and is then frozen: assignment raises. Unknown keys are
errors; every field's error is collected, with its location (``("stages", "train",
"split")``), in one :class:`ValidationError`. Defaults are not validated (as in pydantic).

The types a field may have: ``str``, ``int``, ``float`` (an int is accepted), ``bool``,
``None``, ``Any``, ``Literal[...]``, unions (``X | None``, ``float | int | str``: a value whose
type is exactly a member's is kept as it is, else the members are tried in order),
``tuple[X, ...]`` and fixed ``tuple[X, Y]`` (a list or a tuple; a string is not a sequence
of strings), ``list[X]``, ``dict[K, V]`` and nested records (a mapping, or an instance taken
as is). Scalars are coerced as pydantic's lax mode does (``"5"`` for an int, ``1`` for a
bool). Annotations are resolved once, when the class is created.

The method names are pydantic's, with its semantics: ``model_validate``, ``model_dump``
(``mode="json"``: JSON types only), ``model_copy`` (no validation), ``model_fields``.
"""

from __future__ import annotations

import copy
import math
import re
import sys
import types
import typing
from collections.abc import Mapping
from typing import Any, Literal, Union

__all__ = ["Field", "FieldInfo", "StrictSettings", "ValidationError", "ValidationInfo",
           "field_validator", "model_validator"]

_NONE_TYPE = type(None)


# --------------------------------------------------------------------------- errors

class ValidationError(ValueError):
    """Every problem of one validation: :meth:`errors` lists them, each a dict with ``loc``
    (the path to the value: field names, item indexes and mapping keys) and ``msg``."""

    def __init__(self, title: str, errors: list[tuple[tuple, str, Any]]):
        self.title = title
        self._errors = [{"loc": loc, "msg": msg, "input": value} for loc, msg, value in errors]
        super().__init__(self._message())

    def errors(self) -> list[dict]:
        return [dict(e) for e in self._errors]

    def error_count(self) -> int:
        return len(self._errors)

    def _message(self) -> str:
        n = len(self._errors)
        lines = [f"{n} validation error{'' if n == 1 else 's'} for {self.title}"]
        for e in self._errors:
            if e["loc"]:
                lines.append(".".join(str(p) for p in e["loc"]))
            lines.append(f"  {e['msg']} [input_value={_short_repr(e['input'])}, "
                         f"input_type={type(e['input']).__name__}]")
        return "\n".join(lines)

    def __reduce__(self):
        return _rebuild_error, (self.title, [(e["loc"], e["msg"], e["input"])
                                             for e in self._errors])


def _rebuild_error(title, errors):
    return ValidationError(title, errors)


def _short_repr(value, limit: int = 60) -> str:
    r = repr(value)
    return r if len(r) <= limit else r[:limit - 3] + "..."


class _Invalid(Exception):
    """Raised inside validation: ``(loc, msg, input)`` triples, locations relative to the
    value being validated (containers prefix theirs on the way out)."""

    def __init__(self, errors):
        super().__init__()
        self.errors = errors


def _fail(msg: str, value) -> _Invalid:
    return _Invalid([((), msg, value)])


def _prefixed(exc: _Invalid, key) -> list:
    return [((key, *loc), msg, value) for loc, msg, value in exc.errors]


# --------------------------------------------------------------------------- fields

class FieldInfo:
    """What a field declares: its default (``...``: required), constraints and description.
    ``Model.model_fields[name]`` is one."""

    __slots__ = ("name", "annotation", "default", "default_factory", "ge", "gt", "le", "lt",
                 "pattern", "description", "_convert", "_regex")

    def __init__(self, default=..., *, default_factory=None, ge=None, gt=None, le=None,
                 lt=None, pattern=None, description=""):
        if default is not ... and default_factory is not None:
            raise TypeError("Field: give default or default_factory, not both")
        self.name = None
        self.annotation = None
        self.default = default
        self.default_factory = default_factory
        self.ge, self.gt, self.le, self.lt = ge, gt, le, lt
        self.pattern = pattern
        self.description = description
        self._convert = None
        self._regex = None

    def is_required(self) -> bool:
        return self.default is ... and self.default_factory is None

    def get_default(self):
        """The default of a field left out: the factory's value, else the default (a
        mutable one copied, so instances do not share it)."""
        if self.default_factory is not None:
            return self.default_factory()
        d = self.default
        if type(d) in (dict, list, set):
            return copy.deepcopy(d)
        return d

    def __repr__(self):
        parts = [f"annotation={self.annotation!r}"]
        if self.default_factory is not None:
            parts.append(f"default_factory={self.default_factory!r}")
        elif self.default is not ...:
            parts.append(f"default={self.default!r}")
        else:
            parts.append("required=True")
        for k in ("ge", "gt", "le", "lt", "pattern"):
            if getattr(self, k) is not None:
                parts.append(f"{k}={getattr(self, k)!r}")
        if self.description:
            parts.append(f"description={self.description!r}")
        return f"FieldInfo({', '.join(parts)})"

    def _check_constraints(self, v):
        """The constraints on a converted value (``None`` of an optional field passes)."""
        if v is None:
            return v
        if self.pattern is not None:
            if self._regex is None:
                # anchored at the very end, as pydantic's (Rust) regex: no trailing newline
                p = self.pattern
                self._regex = re.compile(p[:-1] + r"\Z" if p.endswith("$")
                                         and not p.endswith("\\$") else p)
            if isinstance(v, str) and self._regex.search(v) is None:
                raise _fail(f"String should match pattern '{self.pattern}'", v)
        if self.ge is not None and not v >= self.ge:
            raise _fail(f"Input should be greater than or equal to {self.ge}", v)
        if self.gt is not None and not v > self.gt:
            raise _fail(f"Input should be greater than {self.gt}", v)
        if self.le is not None and not v <= self.le:
            raise _fail(f"Input should be less than or equal to {self.le}", v)
        if self.lt is not None and not v < self.lt:
            raise _fail(f"Input should be less than {self.lt}", v)
        return v

    def _compile(self, tp) -> None:
        """The field's converter: its type's, then its constraints where it has any."""
        convert = _converter(tp)
        if all(c is None for c in (self.ge, self.gt, self.le, self.lt, self.pattern)):
            self._convert = convert
            return
        check = self._check_constraints

        def constrained(v):
            return check(convert(v))
        self._convert = constrained


def Field(default=..., *, default_factory=None, ge=None, gt=None, le=None, lt=None,
          pattern=None, description: str = "") -> Any:
    """A field's default (``...`` or none given: required) and constraints: bounds on a
    number, a regular expression a string must match (searched, as pydantic does)."""
    return FieldInfo(default, default_factory=default_factory, ge=ge, gt=gt, le=le, lt=lt,
                     pattern=pattern, description=description)


class ValidationInfo:
    """The second argument of a field validator that takes one: ``field_name`` and ``data``
    (the fields validated before it)."""

    __slots__ = ("field_name", "data")

    def __init__(self, field_name: str, data: dict):
        self.field_name = field_name
        self.data = data


class _FieldValidator:
    __slots__ = ("func", "fields")

    def __init__(self, func, fields):
        self.func = func
        self.fields = fields


class _ModelValidator:
    __slots__ = ("func",)

    def __init__(self, func):
        self.func = func


def field_validator(*fields: str):
    """A classmethod run on the named fields' values after their type is checked and
    coerced: ``(cls, v)`` or ``(cls, v, info)``; it returns the value to keep or raises
    ``ValueError`` (``"Value error, <message>"`` at the field)."""
    if not fields or not all(isinstance(f, str) for f in fields):
        raise TypeError("field_validator takes the names of the fields it validates")

    def mark(func):
        if not isinstance(func, classmethod):
            func = classmethod(func)
        return _FieldValidator(func, fields)
    return mark


def model_validator(*, mode: str):
    """A method run on the whole record once its fields are valid (``mode="after"`` only);
    it returns the record (or None) or raises ``ValueError`` (an error at the record)."""
    if mode != "after":
        raise ValueError(f"model_validator: only mode='after' is supported, not {mode!r}")

    def mark(func):
        return _ModelValidator(func)
    return mark


# --------------------------------------------------------------------------- converters
# Each annotation becomes one function: value -> the value to store, or raises _Invalid.

def _any(v):
    return v


def _str(v):
    if isinstance(v, str):
        return v
    raise _fail("Input should be a valid string", v)


def _int(v):
    t = type(v)
    if t is int:
        return v
    if t is bool:
        return int(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            raise _fail("Input should be a finite number", v)
        if v.is_integer():
            return int(v)
        raise _fail("Input should be a valid integer, got a number with a fractional part", v)
    if isinstance(v, str):
        s = v.strip()
        try:
            return int(s)
        except ValueError:
            pass
        try:
            f = float(s)
        except ValueError:
            f = None
        if f is not None and f.is_integer():
            return int(f)
        raise _fail("Input should be a valid integer, unable to parse string as an integer", v)
    if isinstance(v, int):
        return int(v)
    if hasattr(t, "__index__") and not isinstance(v, (bytes, bytearray)):
        return t.__index__(v)
    raise _fail("Input should be a valid integer", v)


def _float(v):
    t = type(v)
    if t is float:
        return v
    if isinstance(v, (int, float)):
        return float(v)
    if isinstance(v, str):
        try:
            return float(v.strip())
        except ValueError:
            raise _fail("Input should be a valid number, unable to parse string as a number",
                        v) from None
    if hasattr(t, "__float__") and not isinstance(v, (bytes, bytearray)):
        return float(v)
    raise _fail("Input should be a valid number", v)


_TRUE = frozenset(("1", "on", "t", "true", "y", "yes"))
_FALSE = frozenset(("0", "off", "f", "false", "n", "no"))


def _bool(v):
    if type(v) is bool:
        return v
    if isinstance(v, str):
        s = v.strip().lower()
        if s in _TRUE:
            return True
        if s in _FALSE:
            return False
        raise _fail("Input should be a valid boolean, unable to interpret input", v)
    if isinstance(v, (int, float)):
        if v == 1:
            return True
        if v == 0:
            return False
        raise _fail("Input should be a valid boolean, unable to interpret input", v)
    raise _fail("Input should be a valid boolean", v)


def _none(v):
    if v is None:
        return v
    raise _fail("Input should be None", v)


_SCALARS = {str: _str, int: _int, float: _float, bool: _bool, _NONE_TYPE: _none, Any: _any}


def _or_list(items) -> str:
    items = [repr(i) for i in items]
    return items[0] if len(items) == 1 else f"{', '.join(items[:-1])} or {items[-1]}"


def _literal(values):
    allowed = {(type(x), x) for x in values}
    msg = f"Input should be {_or_list(values)}"

    def conv(v):
        try:
            if (type(v), v) in allowed:
                return v
        except TypeError:  # an unhashable input
            pass
        raise _fail(msg, v)
    return conv


def _sequence(item_convs, variadic: bool, kind: type):
    """``tuple[X, ...]`` (variadic), ``tuple[X, Y]`` (fixed) or ``list[X]``."""
    what = "a valid tuple" if kind is tuple else "a valid list"

    def conv(v):
        if not isinstance(v, (list, tuple)):
            raise _fail(f"Input should be {what}", v)
        if variadic:
            c = item_convs[0]
            if c is _any:
                return kind(v)
            pairs = ((i, c, x) for i, x in enumerate(v))
        else:
            if len(v) > len(item_convs):
                raise _fail(f"Tuple should have at most {len(item_convs)} items after "
                            f"validation, not {len(v)}", v)
            pairs = ((i, item_convs[i], x) for i, x in enumerate(v))
        out, errors = [], []
        for i, c, x in pairs:
            try:
                out.append(c(x))
            except _Invalid as exc:
                errors += _prefixed(exc, i)
        if not variadic:
            errors += [((i,), "Field required", v) for i in range(len(v), len(item_convs))]
        if errors:
            raise _Invalid(errors)
        return kind(out)
    return conv


def _mapping(key_conv, value_conv):
    def conv(v):
        if type(v) is not dict and not isinstance(v, Mapping):
            raise _fail("Input should be a valid dictionary", v)
        if key_conv is _any and value_conv is _any:
            return dict(v)
        out, errors = {}, []
        for k, x in v.items():
            try:
                k2 = key_conv(k)
            except _Invalid as exc:
                errors += [((k, "[key]", *loc), m, i) for loc, m, i in exc.errors]
                continue
            try:
                out[k2] = value_conv(x)
            except _Invalid as exc:
                errors += _prefixed(exc, k)
        if errors:
            raise _Invalid(errors)
        return out
    return conv


def _record(model):
    msg = f"Input should be a valid dictionary or instance of {model.__name__}"

    def conv(v):
        if type(v) is dict or isinstance(v, Mapping):
            return model._from_mapping(v)
        if isinstance(v, model):
            return v
        raise _fail(msg, v)
    return conv


def _natural_types(tp) -> tuple:
    """The Python types a union member is tried on first (its exact match)."""
    origin = typing.get_origin(tp) or tp
    if origin in (tuple, list, dict):
        return (origin,)
    if isinstance(origin, type) and issubclass(origin, StrictSettings):
        return (origin,)
    return ()


def _tag(tp) -> str:
    return tp.__name__ if isinstance(tp, type) and not typing.get_args(tp) else repr(tp)


def _union(members):
    members = list(dict.fromkeys(members))
    nullable = _NONE_TYPE in members
    rest = [m for m in members if m is not _NONE_TYPE]
    if len(rest) == 1:
        inner = _converter(rest[0])
    else:
        exact = frozenset(m for m in rest if m in _SCALARS and m is not Any)
        tried = [(_tag(m), _converter(m)) for m in rest]
        natural = [(_natural_types(m), c) for m, (_, c) in zip(rest, tried) if _natural_types(m)]

        def inner(v):
            if type(v) in exact:
                return v
            for kinds, c in natural:
                if isinstance(v, kinds):
                    try:
                        return c(v)
                    except _Invalid:
                        pass
            errors = []
            for tag, c in tried:
                try:
                    return c(v)
                except _Invalid as exc:
                    errors += _prefixed(exc, tag)
            raise _Invalid(errors)
    if not nullable:
        return inner

    def conv(v):
        return None if v is None else inner(v)
    return conv


def _converter(tp):
    """The converter of one resolved annotation."""
    if tp in _SCALARS:
        return _SCALARS[tp]
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is Literal:
        return _literal(args)
    if origin is Union or origin is types.UnionType:
        return _union(args)
    if tp is tuple or origin is tuple:
        if not args:
            return _sequence([_any], True, tuple)
        if len(args) == 2 and args[1] is Ellipsis:
            return _sequence([_converter(args[0])], True, tuple)
        if args == ((),):
            return _sequence([], False, tuple)
        return _sequence([_converter(a) for a in args], False, tuple)
    if tp is list or origin is list:
        return _sequence([_converter(args[0]) if args else _any], True, list)
    if tp is dict or origin is dict:
        k, v = args if args else (Any, Any)
        return _mapping(_converter(k), _converter(v))
    if isinstance(tp, type) and issubclass(tp, StrictSettings):
        return _record(tp)
    raise TypeError(f"settings field type {tp!r} is not supported")


# --------------------------------------------------------------------------- records

def _dump(v, json: bool):
    if isinstance(v, StrictSettings):
        return {k: _dump(x, json) for k, x in v.__dict__.items()}
    t = type(v)
    if t is dict:
        return {k: _dump(x, json) for k, x in v.items()}
    if t is tuple:
        return [_dump(x, json) for x in v] if json else tuple(_dump(x, json) for x in v)
    if t is list:
        return [_dump(x, json) for x in v]
    if not json or v is None or t in (str, int, float, bool):
        return v
    return _jsonable(v)


def _jsonable(v):
    """A value of an ``Any`` field in JSON types (as pydantic's JSON mode writes them)."""
    if isinstance(v, Mapping):
        return {str(k): _dump(x, True) for k, x in v.items()}
    if isinstance(v, (list, tuple, set, frozenset)):
        return [_dump(x, True) for x in v]
    if isinstance(v, (str, int, float)):  # subclasses: bool, str enums
        return v
    if hasattr(v, "isoformat"):
        return v.isoformat()
    return str(v)


def _freeze(v):
    """A hashable stand-in of a field value (mappings and lists become tuples)."""
    t = type(v)
    if t is dict:
        return (dict, tuple((k, _freeze(x)) for k, x in v.items()))
    if t in (list, tuple):
        return (t, tuple(_freeze(x) for x in v))
    return v


def _caller_namespace(depth: int) -> dict:
    try:
        return dict(sys._getframe(depth).f_locals)
    except (AttributeError, ValueError):
        return {}


_ANNOTATION_CODE: dict[str, Any] = {}


def _resolve(annotation, globalns: dict, localns: dict):
    """A class's own annotation as a type (a string, under ``from __future__ import
    annotations``, evaluated in its module's globals; compiled once per distinct text)."""
    if not isinstance(annotation, str):
        return annotation
    code = _ANNOTATION_CODE.get(annotation)
    if code is None:
        code = _ANNOTATION_CODE[annotation] = compile(annotation, "<annotation>", "eval")
    return eval(code, globalns, localns)


def _is_classvar(tp) -> bool:
    return tp is typing.ClassVar or typing.get_origin(tp) is typing.ClassVar


class StrictSettings:
    """The base of a settings record: fields from the class's annotations, validated on
    construction (``Model(**values)``, :meth:`model_validate`), then frozen; unknown keys
    are refused. Equal, and hashed, by type and values."""

    #: field name -> FieldInfo, in declaration order (a subclass's after its base's)
    model_fields = {}
    _field_list = ()
    _field_validators = {}
    _model_validators = ()
    _field_validator_names = {}
    _model_validator_names = ()

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        bases = [b for b in reversed(cls.__bases__) if issubclass(b, StrictSettings)]
        fields = {}
        validators = {}  # field name -> [(attribute name, takes info)], inherited first
        model_vals = []
        for base in bases:
            fields.update(base.model_fields)
            for fname, vals in base._field_validator_names.items():
                validators.setdefault(fname, []).extend(vals)
            model_vals += base._model_validator_names

        own = cls.__dict__.get("__annotations__", {})
        if own:
            module = sys.modules.get(cls.__module__)
            globalns = getattr(module, "__dict__", {})
            localns = {cls.__name__: cls}
            if "<locals>" in cls.__qualname__:  # defined in a function: its locals too
                localns = {**_caller_namespace(2), **localns}
        for name, annotation in own.items():
            try:
                tp = _resolve(annotation, globalns, localns)
            except Exception as exc:
                raise TypeError(f"{cls.__qualname__}.{name}: cannot resolve the annotation "
                                f"{annotation!r} ({exc})") from None
            if _is_classvar(tp):
                continue
            if name.startswith("_") or name.startswith("model_"):
                raise TypeError(f"{cls.__qualname__}.{name}: a field name may not start with "
                                f"'_' or 'model_'")
            value = cls.__dict__.get(name, ...)
            info = _copy_info(value) if isinstance(value, FieldInfo) else FieldInfo(value)
            info.name, info.annotation = name, tp
            info._compile(tp)
            fields[name] = info
            if name in cls.__dict__:
                delattr(cls, name)  # the class holds no field defaults (the instances do)

        for attr, value in list(cls.__dict__.items()):
            if isinstance(value, _FieldValidator):
                setattr(cls, attr, value.func)
                code = getattr(value.func.__func__, "__code__", None)
                takes_info = code is not None and code.co_argcount >= 3
                for fname in value.fields:
                    if fname not in fields:
                        raise TypeError(f"{cls.__qualname__}.{attr}: validates unknown field "
                                        f"'{fname}'")
                    validators.setdefault(fname, []).append((attr, takes_info))
            elif isinstance(value, _ModelValidator):
                setattr(cls, attr, value.func)
                model_vals.append(attr)
        validators = {f: list(dict.fromkeys(v)) for f, v in validators.items()}
        model_vals = list(dict.fromkeys(model_vals))

        cls.model_fields = fields
        cls._field_list = tuple(fields.values())
        cls._field_validator_names = validators
        cls._model_validator_names = tuple(model_vals)
        cls._field_validators = {f: tuple((getattr(cls, a), t) for a, t in vals)
                                 for f, vals in validators.items()}
        cls._model_validators = tuple(getattr(cls, a) for a in model_vals)

    # ------------------------------------------------------------------ validation

    def __init__(self, **data):
        try:
            values = self._validated(data)
            self.__dict__.update(values)
            self._after(data)
        except _Invalid as exc:
            raise ValidationError(type(self).__name__, exc.errors) from None

    @classmethod
    def model_validate(cls, obj):
        """A record from a mapping (validated), or ``obj`` itself if it is one already."""
        if isinstance(obj, cls):
            return obj
        try:
            if not isinstance(obj, Mapping):
                raise _fail(f"Input should be a valid dictionary or instance of "
                            f"{cls.__name__}", obj)
            return cls._from_mapping(obj)
        except _Invalid as exc:
            raise ValidationError(cls.__name__, exc.errors) from None

    @classmethod
    def _from_mapping(cls, data):
        self = object.__new__(cls)
        self.__dict__.update(cls._validated(data))
        return self._after(data)

    @classmethod
    def _validated(cls, data) -> dict:
        values, errors = {}, []
        validators = cls._field_validators
        for f in cls._field_list:
            name = f.name
            if name not in data:
                if f.default is ... and f.default_factory is None:
                    errors.append(((name,), "Field required", data))
                else:
                    values[name] = f.get_default()
                continue
            v = data[name]
            try:
                v = f._convert(v)
            except _Invalid as exc:
                errors += _prefixed(exc, name)
                continue
            try:
                for func, wants_info in validators.get(name, ()):
                    v = func(v, ValidationInfo(name, values)) if wants_info else func(v)
            except _Invalid as exc:
                errors += _prefixed(exc, name)
                continue
            except (ValueError, AssertionError) as exc:
                errors.append(((name,), _validator_message(exc), v))
                continue
            values[name] = v
        fields = cls.model_fields
        if not fields.keys() >= data.keys():
            errors += [((k,), "Extra inputs are not permitted", x) for k, x in data.items()
                       if k not in fields]
        if errors:
            raise _Invalid(errors)
        return values

    def _after(self, data):
        for func in self._model_validators:
            try:
                out = func(self)
            except (ValueError, AssertionError) as exc:
                raise _Invalid([((), _validator_message(exc), data)]) from None
            if out is not None:
                self = out
        return self

    # ------------------------------------------------------------------ use

    def model_dump(self, *, mode: str = "python", include=None, exclude=None) -> dict:
        """The fields as a dict, records nested as dicts; ``mode="json"``: JSON types only
        (tuples as lists). ``include`` / ``exclude``: top-level field names."""
        if mode not in ("python", "json"):
            raise ValueError(f"model_dump: mode must be 'python' or 'json', not {mode!r}")
        json = mode == "json"
        items = self.__dict__.items()
        if include is not None or exclude is not None:
            items = [(k, v) for k, v in items if (include is None or k in include)
                     and (exclude is None or k not in exclude)]
        return {k: _dump(v, json) for k, v in items}

    def model_copy(self, *, update: Mapping | None = None, deep: bool = False):
        """A copy with ``update`` applied, not validated (as pydantic's)."""
        new = object.__new__(type(self))
        values = dict(self.__dict__)
        if deep:
            values = copy.deepcopy(values)
        if update:
            values.update(update)
        new.__dict__.update(values)
        return new

    def __setattr__(self, name, value):
        raise ValidationError(type(self).__name__, [((name,), "Instance is frozen", value)])

    def __delattr__(self, name):
        raise ValidationError(type(self).__name__, [((name,), "Instance is frozen", None)])

    def __eq__(self, other):
        if not isinstance(other, StrictSettings):
            return NotImplemented
        return type(self) is type(other) and self.__dict__ == other.__dict__

    def __hash__(self):
        return hash((type(self), tuple(_freeze(v) for v in self.__dict__.values())))

    def __iter__(self):
        return iter(self.__dict__.items())

    def __repr__(self):
        args = ", ".join(f"{k}={v!r}" for k, v in self.__dict__.items())
        return f"{type(self).__name__}({args})"

    def __str__(self):
        return " ".join(f"{k}={v!r}" for k, v in self.__dict__.items())


def _copy_info(info: FieldInfo) -> FieldInfo:
    new = FieldInfo.__new__(FieldInfo)
    for s in FieldInfo.__slots__:
        setattr(new, s, getattr(info, s))
    return new


def _validator_message(exc: Exception) -> str:
    if isinstance(exc, AssertionError):
        return f"Assertion failed, {exc}"
    return f"Value error, {exc}"
