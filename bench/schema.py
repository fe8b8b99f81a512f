"""The one config engine: typed fields, validation, YAML reading, one error format.

Every config-like file of the stack (bench config, rig file, calibration, controller config, the
bus section) is read by `read_yaml` and checked by `check` against a schema built from the
fields below. Every error is one line, `FILE: key.path: what, got X`, raised as the caller's own
exception class (`RigError`, `ConfigError`, ...: each a `SchemaError`).

A LEAF module: standard library and PyYAML only, it imports nothing of ours, so every package
may import it (tests/architecture/test_layout.py holds it to that). The vocabulary the files share (controller
names, actuators, models, bus interfaces, substeps) is defined here once.
"""
from __future__ import annotations

import copy
import datetime
import math
import os
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import yaml

# -- the shared vocabulary ---------------------------------------------------------------------
CONTROLLERS = ("passive", "pid-ms", "pid-mq", "smc")   # controller.registry.make_stack names
STACK_ACTUATORS = ("semi-active", "active")              # what a control stack drives
PLANT_ACTUATORS = ("semi-active", "active", "passive")   # what a simulated plant carries
PLANT_MODELS = ("linear", "nonlinear")
BUS_INTERFACES = ("unixcan", "virtual", "socketcan")
SUBSTEPS = (1, 1000)                                     # RK4 substeps per control period

REQUIRED = object()   # a field without default: missing is an error


class SchemaError(ValueError):
    """Bad input: one line `FILE: key.path: what, got X`."""


_NOGOT = object()
_NUMBERISH = re.compile(r"^([-+]?(?:\d+\.?\d*|\.\d+))[eE]([-+]?\d+)$")


def fail(err: type[SchemaError], where: str, key: str, what: str, got: Any = _NOGOT):
    """Raise `err("where: key: what, got X")` (key may be empty: the whole file)."""
    msg = f"{where}: {key}: {what}" if key else f"{where}: {what}"
    if got is not _NOGOT:
        msg += f", got {_show(got)}"
    raise err(msg) from None  # the message says it all: no chained parser/OS error


def _show(v: Any) -> str:
    if isinstance(v, (Mapping, list)):
        return f"a {type(v).__name__}"
    text = repr(v)
    return text if len(text) <= 60 else text[:57] + "..."


def number_hint(v: Any) -> str:
    """What YAML 1.1 (PyYAML) did to a number the author wrote: an exponent without a dot in the
    mantissa or a sign of its own (`1e12`, `2.0e4`) is a string there, and so is `inf`."""
    word = v.strip().lower() if isinstance(v, str) else ""
    if word.lstrip("+-") in ("inf", "infinity", "nan"):
        sign = word[0] if word[0] in "+-" else ""
        return f" (YAML spells it {sign}.{word.lstrip('+-')[:3]}, with the dot)"
    m = isinstance(v, str) and _NUMBERISH.match(v.strip())
    if not m:
        return ""
    mant, exp = m.group(1), m.group(2)
    mant = mant if "." in mant else mant + ".0"
    exp = exp if exp[:1] in "+-" else "+" + exp
    return f" (YAML 1.1 reads {v.strip()} as a string: write {mant}e{exp})"


def text_hint(v: Any) -> str:
    """... and to a word: yes/no/on/off are booleans."""
    return " (YAML 1.1 reads yes/no/on/off as true/false: quote it)" if isinstance(v, bool) else ""


@dataclass(frozen=True)
class Field:
    """One key. kind: number | int | bool | str | text | list | map | any."""
    kind: str
    default: Any = REQUIRED
    ge: float | None = None        # lower bound, included
    gt: float | None = None        # lower bound, excluded
    le: float | None = None        # upper bound, included
    choices: tuple | None = None
    nullable: bool = False
    item: "Field | None" = None    # list elements
    length: tuple[int, int] | None = None   # list length (min, max)
    finite: bool = True            # numbers: refuse inf (nan is always refused)

    def check(self, value: Any, key: str, where: str, err: type[SchemaError]) -> Any:
        if value is None:
            if self.nullable:
                return None
            fail(err, where, key, "must not be null")
        conv = _KINDS[self.kind]
        value = conv(self, value, key, where, err)
        if self.choices is not None and value not in self.choices:
            fail(err, where, key, f"expected one of {', '.join(map(str, self.choices))}", value)
        return value


def _number(f: Field, v, key, where, err):
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        fail(err, where, key, "expected a number" + number_hint(v), v)
    x = float(v)
    if x != x or (f.finite and math.isinf(x)):
        fail(err, where, key, "must be finite", v)
    if f.ge is not None and x < f.ge:
        fail(err, where, key, f"must be >= {f.ge:g}", v)
    if f.gt is not None and x <= f.gt:
        fail(err, where, key, f"must be > {f.gt:g}", v)
    if f.le is not None and x > f.le:
        fail(err, where, key, f"must be <= {f.le:g}", v)
    return x


def _int(f: Field, v, key, where, err):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or \
            (isinstance(v, float) and not (math.isfinite(v) and v == int(v))):
        fail(err, where, key, "expected an integer" + number_hint(v), v)
    _number(f, v, key, where, err)
    return int(v)


def _bool(f: Field, v, key, where, err):
    if not isinstance(v, bool):
        fail(err, where, key, "expected true or false", v)
    return v


def _str(f: Field, v, key, where, err):
    if not isinstance(v, str):
        fail(err, where, key, "expected a string" + text_hint(v), v)
    return v


def _text(f: Field, v, key, where, err):
    """A label (serial number, date): any scalar, kept as text."""
    if isinstance(v, (datetime.date, datetime.datetime)):
        return v.isoformat()
    if isinstance(v, (Mapping, list)):
        fail(err, where, key, "expected text", v)
    return str(v)


def _list(f: Field, v, key, where, err):
    if not isinstance(v, list):
        fail(err, where, key, "expected a list", v)
    if f.length is not None and not f.length[0] <= len(v) <= f.length[1]:
        lo, hi = f.length
        n = f"{lo}" if lo == hi else f"{lo}..{hi}"
        fail(err, where, key, f"expected a list of {n} items, got {len(v)}")
    if f.item is None:
        return list(v)
    return [f.item.check(x, f"{key}[{i}]", where, err) for i, x in enumerate(v)]


def _map(f: Field, v, key, where, err):
    if not isinstance(v, Mapping):
        fail(err, where, key, "expected a mapping", v)
    return copy.deepcopy(dict(v))


_KINDS = {"number": _number, "int": _int, "bool": _bool, "str": _str, "text": _text,
          "list": _list, "map": _map, "any": lambda f, v, *a: v}


# Field constructors: the schemas read as declarations.
def Num(default=REQUIRED, **kw) -> Field:
    return Field("number", default, **kw)


def Int(default=REQUIRED, **kw) -> Field:
    return Field("int", default, **kw)


def Bool(default=REQUIRED, **kw) -> Field:
    return Field("bool", default, **kw)


def Str(default=REQUIRED, **kw) -> Field:
    return Field("str", default, **kw)


def Text(default=REQUIRED, **kw) -> Field:
    return Field("text", default, **kw)


def Choice(choices: tuple, default=REQUIRED, **kw) -> Field:
    return Field("str", default, choices=tuple(choices), **kw)


def ListOf(item: Field | None, default=REQUIRED, **kw) -> Field:
    return Field("list", default, item=item, **kw)


@dataclass(frozen=True)
class Section:
    """A mapping of named fields and sub-sections. `nullable`: the whole section may be null
    (`plant: null`); `default`: a missing section is this mapping checked (None: None;
    REQUIRED: an error)."""
    fields: Mapping[str, "Field | Section"]
    nullable: bool = False
    default: Any = field(default_factory=dict)


def check(schema: Section, data: Any, where: str, err: type[SchemaError],
          defaults: Mapping | None = None, prefix: str = "") -> dict:
    """`data` checked against `schema`: unknown keys refused, every value typed and bounded,
    missing keys from `defaults` (a document of the same shape: the packaged file) or the
    field's own default. Returns a new dict."""
    if not isinstance(data, Mapping):
        fail(err, where, prefix[:-1] or "top level", "expected a mapping", data)
    for key in data:
        if not isinstance(key, str) or key not in schema.fields:
            hint = text_hint(key)
            fail(err, where, f"{prefix}{key}",
                 f"unknown key{hint} (known: {', '.join(schema.fields)})")
    out = {}
    for key, spec in schema.fields.items():
        full = prefix + key
        dflt = defaults.get(key, REQUIRED) if defaults is not None else REQUIRED
        if isinstance(spec, Section):
            if key in data:
                if data[key] is None and spec.nullable:
                    out[key] = None
                    continue
                sub_d = dflt if isinstance(dflt, Mapping) else None
                out[key] = check(spec, data[key], where, err, sub_d, full + ".")
            elif isinstance(dflt, Mapping) or (dflt is None and spec.nullable):
                out[key] = None if dflt is None else check(spec, dflt, where, err, None,
                                                           full + ".")
            elif spec.default is None:
                out[key] = None
            elif spec.default is REQUIRED:
                fail(err, where, full, "missing section")
            else:
                out[key] = check(spec, spec.default, where, err, None, full + ".")
        elif key in data:
            out[key] = spec.check(data[key], full, where, err)
        elif dflt is not REQUIRED:
            out[key] = spec.check(copy.deepcopy(dflt), full, where, err)
        elif spec.default is not REQUIRED:
            out[key] = copy.deepcopy(spec.default)
        else:
            fail(err, where, full, "missing key")
    return out


class _Loader(yaml.SafeLoader):
    """yaml's safe loader, for the files a user writes: a key given twice is an error (the
    safe loader keeps the last one silently: `rate_hz` twice ran at the second), and a date
    stays the text it is (the safe loader makes one, and 2026-13-45 raised a ValueError)."""

    yaml_implicit_resolvers = {
        k: [r for r in v if r[0] != "tag:yaml.org,2002:timestamp"]
        for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()}

    def construct_mapping(self, node, deep=False):
        if isinstance(node, yaml.MappingNode):
            seen = set()
            for key_node, _ in node.value:  # its own keys: a merged one (`<<:`) may be overridden
                if key_node.tag == "tag:yaml.org,2002:merge":
                    continue
                key = self.construct_object(key_node, deep=True)
                try:
                    dup = key in seen
                except TypeError:  # an unhashable key: the constructor's own error below
                    continue
                if dup:
                    raise yaml.constructor.ConstructorError(
                        None, None, f"key {key!r} given twice", key_node.start_mark)
                seen.add(key)
        return super().construct_mapping(node, deep)


def read_yaml(path: str | os.PathLike, err: type[SchemaError], what: str = "file") -> Any:
    """Parse a YAML file; a missing/unreadable file, non-UTF-8 bytes or a YAML error is one line
    naming the file (`what`: "config", "rig file", ... in the message)."""
    where = os.fspath(path)
    try:
        with open(path, "rb") as f:
            raw = f.read()
    except OSError as e:
        fail(err, where, "", f"cannot read {what}: {e.strerror or e}")
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        fail(err, where, "", f"not UTF-8 text (byte 0x{raw[e.start]:02x} at offset {e.start}): "
                             f"is it a {what}?")
    try:
        return yaml.load(text, Loader=_Loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        at = f"line {mark.line + 1}" if mark is not None else ""
        problem = getattr(e, "problem", None) or str(e).splitlines()[0]
        fail(err, where, at, f"invalid YAML: {problem}")


# The keys of a CAN bus section (drivers.bus.open_bus; bench.config's `bus:` takes its own here).
BUS_FIELDS = {
    "interface": Choice(BUS_INTERFACES),
    "channel": Str(),
    "bitrate": Int(None, ge=10_000, le=8_000_000),   # bit/s, classic CAN up to CAN FD data rates
    "receive_own_messages": Bool(False),
    "fd": Bool(False),
    "filters": Bool(True),
    "node": Str(None),
}
