"""Campaign file: YAML -> a checked `Campaign` (configurations x heights x repeats).

    name: heights
    mode: offline          # offline | lockstep | realtime | rig
    repeats: 20            # drops per cell (configuration x height)
    heights: [0.171, 0.4, 0.474, 0.682]
    rig: null              # rig file for every configuration unless one sets its own
    bench_config: null     # bench YAML for lockstep / realtime / rig (null: bench/default.yaml)
    baseline: passive
    configurations:
      - {name: passive, controller: passive, actuator: active}
      - {name: smc, controller: smc, actuator: active, config: smc.yaml}

Every error is one line, `FILE: key.path: what, got X` (a `CampaignError`, exit 2 in the CLI).
Paths are relative to the campaign file. The schema is the table `SCHEMA` / `CONFIG_SCHEMA`:
key -> (type, default, rule); checked by `_check`, small and self-contained.
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import re
from dataclasses import dataclass

# the YAML 1.1 hints bench-run's config checker gives (`1e3` is a string, `off` a bool)
from bench.schema import SchemaError, number_hint, read_yaml, text_hint

MODES = ("offline", "lockstep", "realtime", "rig")
# 6, 9.2, 10 and 12 ft/s sink speeds (CS 25.473 / 25.723): h = v^2 / (2 g)
DEFAULT_HEIGHTS = [0.171, 0.4, 0.474, 0.682]
ORDERS = ("interleaved", "shuffled")
_CONTROLLERS = ("passive", "pid-ms", "pid-mq", "smc")
_ACTUATORS = ("passive", "semi-active", "active")
_REQ = object()  # no default: the key must be given

# key: (type, default, rule). rule: ">0", ">=0", ">=1", a tuple of choices, or None
SCHEMA = {
    "name": (str, _REQ, None),
    "mode": (str, "offline", MODES),
    "repeats": (int, 20, ">=1"),
    "heights": ("numbers", DEFAULT_HEIGHTS, ">0"),
    "rig": ("path", None, None),
    "bench_config": ("path", None, None),
    "baseline": (str, None, None),         # default: the first configuration
    "seed": (int, 0, ">=0"),               # the campaign's; every drop's seed derives from it
    "order": (str, "interleaved", ORDERS),
    "report_height": (float, None, ">0"),  # the mean-trace figure (default: nearest 0.4 m)
    "offline": (dict, None, None),         # OFFLINE_SCHEMA
    "configurations": (list, _REQ, None),  # CONFIG_SCHEMA each
}
OFFLINE_SCHEMA = {
    "model": (str, "linear", ("linear", "nonlinear")),
    "substeps": (int, 10, ">=1"),
    "duration_s": (float, 1.5, ">0"),
    "rate_hz": (float, 1000.0, ">0"),
    "ideal_state": (bool, False, None),
}
CONFIG_SCHEMA = {
    "name": (str, _REQ, None),
    "controller": (str, "passive", _CONTROLLERS),
    "actuator": (str, "semi-active", _ACTUATORS),
    "config": ("path", None, None),         # controller config (controller/defaults.yaml keys)
    "config_overrides": ("numbers-map", {}, None),  # {"pid-mq.kp": 300}
    "rig": ("path", None, None),
    "rig_overrides": ("numbers-map", {}, None),     # {"suspension.ks": 17000}
    "faults": ("strings", [], None),        # bench faults.inject specs (not offline)
}


class CampaignError(SchemaError):
    """A bad campaign file: one line naming the file and the key."""


@dataclass(frozen=True)
class Campaign:
    source: str
    name: str
    mode: str
    repeats: int
    heights: tuple
    baseline: str
    seed: int
    order: str
    report_height: float
    bench_config: str | None
    offline: dict
    configurations: tuple  # of dicts (CONFIG_SCHEMA keys, paths resolved)

    def plan_json(self) -> str:
        """What fixes the drops (not the file's comments or name), with a digest of every file
        it names (rig, controller and bench configs): resume refuses a changed one."""
        d = {k: getattr(self, k) for k in ("mode", "repeats", "heights", "seed", "order",
                                           "bench_config", "offline", "configurations")}
        files = sorted({p for p in [self.bench_config] + [c[k] for c in self.configurations
                                                          for k in ("rig", "config")] if p})
        d["file_sha256"] = {p: _digest(p) for p in files}
        return json.dumps(d, sort_keys=True, default=list)

    def config(self, name: str) -> dict:
        return next(c for c in self.configurations if c["name"] == name)


def _digest(path: str) -> str | None:
    try:
        with open(path, "rb") as f:
            return hashlib.sha256(f.read()).hexdigest()
    except OSError:
        return None


def _got(v) -> str:
    text = repr(v)
    return f"got {type(v).__name__} {text if len(text) <= 60 else text[:57] + '...'}"


def _rule(v, rule, where, fail):
    if isinstance(rule, tuple):
        if v not in rule:
            fail(where, f"expected one of {', '.join(rule)}", v)
    elif rule == ">0" and not v > 0:
        fail(where, "must be > 0", v)
    elif rule == ">=0" and not v >= 0:
        fail(where, "must be >= 0", v)
    elif rule == ">=1" and not v >= 1:
        fail(where, "must be >= 1", v)


def _number(v, where, fail):
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        fail(where, "expected a finite number" + number_hint(v), v)
    return float(v)


def _check(doc, schema: dict, prefix: str, fail, base: str) -> dict:
    """doc against schema -> a dict with defaults; fail(key, what, value) raises."""
    if not isinstance(doc, dict):
        fail(prefix.rstrip(".") or "top level", "expected a mapping", doc)
    for k in doc:
        if k not in schema:
            fail(f"{prefix}{k}", f"unknown key{text_hint(k)} (known: {', '.join(schema)})",
                 doc[k])
    out = {}
    for k, (typ, default, rule) in schema.items():
        key = f"{prefix}{k}"
        if k not in doc:
            if default is _REQ:
                fail(key, "missing key", None)
            out[k] = json.loads(json.dumps(default))  # a fresh copy
            continue
        v = doc[k]
        if typ is str:
            if not isinstance(v, str) or not v:
                fail(key, "expected a non-empty string" + text_hint(v), v)
        elif typ is int:
            if isinstance(v, bool) or not isinstance(v, int):
                fail(key, "expected an integer" + number_hint(v), v)
        elif typ is float:
            if v is not None:
                v = _number(v, key, fail)
        elif typ is bool:
            if not isinstance(v, bool):
                fail(key, "expected true or false", v)
        elif typ == "path":
            if v is not None and (not isinstance(v, str) or not v):
                fail(key, "expected a file name or null", v)
            if v is not None and not os.path.isabs(v):
                v = os.path.join(base, v)
            if v is not None and not os.path.isfile(v):
                fail(key, "no such file", doc[k])
        elif typ == "numbers":
            if not isinstance(v, list) or not v:
                fail(key, "expected a non-empty list of numbers", v)
            v = [_number(x, f"{key}[{i}]", fail) for i, x in enumerate(v)]
            for i, x in enumerate(v):
                _rule(x, rule, f"{key}[{i}]", fail)
            rule = None
        elif typ == "strings":
            if not isinstance(v, list):
                fail(key, "expected a list of strings", v)
            for i, x in enumerate(v):
                if not isinstance(x, str):
                    fail(f"{key}[{i}]", "expected a string", x)
        elif typ == "numbers-map":
            if not isinstance(v, dict):
                fail(key, "expected a mapping of key paths to numbers", v)
            v = {str(p): _number(x, f"{key}.{p}", fail) for p, x in v.items()}
        elif typ in (dict, list):
            if v is not None and not isinstance(v, typ):
                fail(key, f"expected a {'mapping' if typ is dict else 'list'}", v)
        if rule is not None and v is not None:
            _rule(v, rule, key, fail)
        out[k] = v
    return out


def parse(doc, where: str, base: str = ".") -> Campaign:
    """A parsed YAML document -> Campaign; CampaignError names `where` and the key."""
    def fail(key, what, v):
        got = "" if v is None and what == "missing key" else f", {_got(v)}"
        raise CampaignError(f"{where}: {key}: {what}{got}")

    top = _check(doc, SCHEMA, "", fail, base)
    off = _check(top["offline"] or {}, OFFLINE_SCHEMA, "offline.", fail, base)
    confs = top["configurations"]
    if not confs:
        fail("configurations", "expected a non-empty list", confs)
    out, names = [], set()
    for i, c in enumerate(confs):
        pre = f"configurations[{i}]."
        c = _check(c, CONFIG_SCHEMA, pre, fail, base)
        if c["name"] in names:
            fail(pre + "name", "duplicate configuration name", c["name"])
        _folder_name(c["name"], pre + "name", fail)
        names.add(c["name"])
        c["rig"] = c["rig"] or top["rig"]
        _semantics(c, top["mode"], pre, fail, where, top["heights"])
        out.append(c)
    baseline = top["baseline"] or out[0]["name"]
    if baseline not in names:
        fail("baseline", f"not a configuration name (known: {', '.join(sorted(names))})",
             baseline)
    heights = tuple(top["heights"])
    if len(set(heights)) != len(heights):
        fail("heights", "duplicate height", list(heights))
    rh = top["report_height"]
    if rh is None:
        rh = min(heights, key=lambda h: (abs(h - 0.4), h))
    elif rh not in heights:
        fail("report_height", "not one of the heights", rh)
    if top["mode"] == "rig" and top["bench_config"] is None:
        fail("bench_config", "mode rig needs the lab's bench config (e.g. bench/lab.yaml)", None)
    return Campaign(where, top["name"], top["mode"], top["repeats"], heights, baseline,
                    top["seed"], top["order"], rh, top["bench_config"], off, tuple(out))


# not one plain path component: a separator, a control character (NUL...), a leading '.' ('..')
_UNSAFE_NAME = re.compile(r"[/\\\x00-\x1f\x7f]|^\.")


NAME_MAX_BYTES = 100


def _folder_name(name: str, key: str, fail) -> None:
    """A configuration's name is its drops' folder (DIR/runs/<name>/), so that no name ('../x',
    'a/b') puts a drop's files outside the campaign folder. Checked in every mode: a file stays
    valid when its mode changes."""
    if _UNSAFE_NAME.search(name):
        fail(key, "not a plain folder name (no /, \\, control character or leading '.': it "
             "names the drops' folder runs/<name>/)", name)
    if len(name.encode()) > NAME_MAX_BYTES:  # (a file name is at most 255 bytes)
        fail(key, f"longer than {NAME_MAX_BYTES} bytes: it names the drops' folder "
             "runs/<name>/", name)


def _semantics(c: dict, mode: str, pre: str, fail, where: str, heights=()) -> None:
    """What the schema alone cannot say: combinations, override key paths."""
    from bench.sweep.cases import CaseError, check_case
    if c["actuator"] == "passive":
        if c["controller"] != "passive":
            fail(pre + "actuator", "passive (no valve) needs controller passive", c["actuator"])
        if mode != "offline":
            fail(pre + "actuator", "passive (the nominal damper, no valve) exists only offline; "
                 "use semi-active with controller passive", c["actuator"])
    if c["actuator"] == "active" and mode == "rig":
        fail(pre + "actuator", "the ideal active actuator exists only in simulation",
             c["actuator"])
    if c["faults"] and mode == "offline":
        fail(pre + "faults", "fault injection needs the loop (mode lockstep or realtime)",
             c["faults"])
    if c["faults"]:
        from bench.faults import parse_spec
        for j, spec in enumerate(c["faults"]):
            try:
                parse_spec(spec, f"{pre}faults[{j}]")
            except ValueError as e:
                raise CampaignError(f"{where}: {e}") from None
    try:
        check_case({"height_m": 0.1, **{k: c[k] for k in (
            "controller", "actuator", "config_overrides", "rig_overrides")}},
            pre.rstrip("."))
    except CaseError as e:  # "configurations[0]: rig_overrides.x: ..." -> one key path
        raise CampaignError(f"{where}: {str(e).replace(pre[:-1] + ': ', pre, 1)}") from None
    rig = None
    for tag, key in (("config", "config_overrides"), ("rig", "rig_overrides")):
        try:
            rig = _probe_overrides(c, key)
        except Exception as e:  # noqa: BLE001 - a bad file or value: one line
            msg = str(e).splitlines()[0]
            raise CampaignError(f"{where}: {pre}{tag}: {msg}") from None
    for i, h in enumerate(heights):
        if h > rig.drop_max:
            fail(f"heights[{i}]", f"above the limit of {c['name']}'s rig, "
                 f"{rig.drop_max:g} m (limits.drop_max)", h)


def _probe_overrides(c: dict, key: str):
    """Load the configuration's controller config / rig with its overrides (errors early);
    -> the rig."""
    from bench.sweep.cases import apply_rig_overrides, controller_config
    if key == "config_overrides":
        controller_config(c["config"], c["config_overrides"], "config_overrides")
        return None
    from sim_plant.rig import load_rig
    return apply_rig_overrides(load_rig(c["rig"]), c["rig_overrides"], "rig_overrides")


def load_campaign(path: str | os.PathLike) -> Campaign:
    where = os.fspath(path)
    doc = read_yaml(where, CampaignError, "campaign file")
    return parse(doc, where, os.path.dirname(os.path.abspath(where)))


def drop_seed(campaign_seed: int, configuration: str, height: float, repeat: int) -> int:
    """The sensor-noise seed of one drop: from the cell and the repeat, not from the order or the
    worker (a resumed or re-ordered campaign draws the same noise)."""
    key = f"{campaign_seed}|{configuration}|{height!r}|{repeat}".encode()
    return int.from_bytes(hashlib.sha256(key).digest()[:4], "big") & 0x7FFFFFFF
