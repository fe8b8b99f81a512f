"""Fast encoders/decoders for the dropbench frames.

The layout (ids, start bits, lengths, signedness, scales, offsets, ranges, E2E data IDs, timing)
is read from `drivers/dropbench.dbc` once at import with cantools; from it we generate one small
Python function per frame (shift/mask integer arithmetic on the little-endian 64-bit payload), so
the loop never calls cantools. The only thing written here by hand is which dataclass field
carries which DBC signal (`_FIELDS`). The enumerations (rig commands and states, valve modes, the
rig's fault codes, the valve's fault bits, the clipped-channel bits) are the DBC's `VAL_` tables,
as IntEnum / IntFlag classes (`RigState.HELD`, `ValveFaultBits.WATCHDOG`, ...).

E2E protection (drivers/e2e.py, AUTOSAR E2E profile 1 style): byte 0 is a CRC8 SAE J1850 over
the frame's 16-bit data ID and data bytes 1..7; bits 8..11 are a rolling counter 0..15 per frame
ID. The typed frames are drivers/frames.py's (re-exported here).

Decoding never raises: it returns a typed frame or a `FrameError` (kind dlc, crc, counter,
unknown_id, range); `Decoder` counts them per kind and per ID. Encoding never raises either: it
clamps values to the DBC range and sends NaN as 0 (or the nearest limit), reporting which signals
were clipped (sensor frames flag them in SENSOR_FS.Clipped). `encode_raw` / `reseal` build
frames with arbitrary raw values or tampered bytes (fault injection, tests).
"""
from __future__ import annotations

import collections
import dataclasses
import enum
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any

import cantools

from .e2e import CRC8_INIT, CRC8_POLY, CRC8_XOROUT, crc8_j1850, e2e_crc  # noqa: F401
from .e2e import CRC_TABLE as _CRC_TABLE, crc_state_after_id as _crc_state_after_id
from .frames import (ERROR_KINDS, FrameError, RigCommand, RigStatus, SensorAcc,  # noqa: F401
                     SensorForceStroke, SensorSample, ValveCommandFrame, ValveStatus)

DBC_PATH = pathlib.Path(__file__).with_name("dropbench.dbc")

# DBC message -> (dataclass, {DBC signal: field}). CRC and Counter are handled generically.
_FIELDS: dict[str, tuple[type, dict[str, str]]] = {
    "SENSOR_ACC": (SensorAcc, {"Sample": "sample", "AccMq": "acc_mq", "AccMs": "acc_ms",
                               "AccMns": "acc_mns"}),
    "SENSOR_FS": (SensorForceStroke, {"Sample": "sample", "Force": "force", "Stroke": "stroke",
                                      "Clipped": "clipped"}),
    "VALVE_CMD": (ValveCommandFrame, {"Mode": "mode", "Enable": "enable", "Current": "current_mA",
                                      "ForceCmd": "force_N", "Tick": "tick"}),
    "VALVE_STATUS": (ValveStatus, {"Mode": "mode", "Enable": "enable", "Watchdog": "watchdog",
                                   "CurrentMeas": "current_mA", "Spool": "spool",
                                   "Faults": "faults", "CmdErrors": "cmd_errors"}),
    "RIG_STATUS": (RigStatus, {"State": "state", "Released": "released", "Estop": "estop",
                               "Armed": "armed", "InterlockOk": "interlock_ok",
                               "DropHeight": "drop_height",
                               "TimeSinceRelease": "time_since_release",
                               "FaultCode": "fault_code"}),
    "RIG_CMD": (RigCommand, {"Command": "command", "DropHeight": "drop_height"}),
}

# ---------------------------------------------------------------------------- layout from the DBC


@dataclass(frozen=True)
class SignalLayout:
    name: str
    field: str | None
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float
    maximum: float
    raw_min: int              # smallest raw value inside [minimum, maximum]
    raw_max: int
    choices: tuple = ()       # the DBC's VAL_ table: ((value, name), ...)

    @property
    def is_integer(self) -> bool:
        return self.scale == 1 and self.offset == 0


@dataclass(frozen=True)
class FrameLayout:
    name: str
    frame_id: int
    length: int
    data_id: int
    timing: str               # "tick" (every loop tick), "fixed" (cycle_time_ms), "event"
    cycle_time_ms: int | None
    senders: tuple[str, ...]
    signals: tuple[SignalLayout, ...]
    cls: type = field(repr=False, default=object)


def load_layout(path: str | pathlib.Path = DBC_PATH) -> dict[str, FrameLayout]:
    """Read the frame layout from the DBC (strict cantools load)."""
    db = cantools.database.load_file(str(path), strict=True)
    out: dict[str, FrameLayout] = {}
    for msg in db.messages:
        if msg.name not in _FIELDS:
            raise ValueError(f"{path}: message {msg.name} has no codec mapping in drivers.codec")
        cls, fmap = _FIELDS[msg.name]
        attrs = msg.dbc.attributes
        timing_attr = attrs.get("DB_Timing")
        if timing_attr is not None:
            timing = timing_attr.definition.choices[timing_attr.value]
        else:
            timing = db.dbc.attribute_definitions["DB_Timing"].default_value
        sigs = []
        for s in msg.signals:
            if s.byte_order != "little_endian" or s.is_float or s.is_multiplexer:
                raise ValueError(f"{path}: {msg.name}.{s.name}: only little-endian integer "
                                 "signals are supported by the fast codec")
            if s.name not in ("CRC", "Counter") and s.name not in fmap:
                raise ValueError(f"{path}: signal {msg.name}.{s.name} has no codec field")
            lo_bits = -(1 << (s.length - 1)) if s.is_signed else 0
            hi_bits = (1 << (s.length - 1)) - 1 if s.is_signed else (1 << s.length) - 1
            mn = s.minimum if s.minimum is not None else lo_bits * s.scale + s.offset
            mx = s.maximum if s.maximum is not None else hi_bits * s.scale + s.offset
            # tiny tolerance: 490.5/0.06 is 8175.000000000001 in floating point
            raw_min = max(lo_bits, math.ceil((mn - s.offset) / s.scale - 1e-9))
            raw_max = min(hi_bits, math.floor((mx - s.offset) / s.scale + 1e-9))
            choices = tuple((int(v), str(n)) for v, n in (s.choices or {}).items())
            sigs.append(SignalLayout(s.name, fmap.get(s.name), s.start, s.length, s.is_signed,
                                     s.scale, s.offset, mn, mx, raw_min, raw_max, choices))
        names = [s.name for s in sigs]
        if names[:2] != ["CRC", "Counter"] or sigs[0].start != 0 or sigs[0].length != 8 \
                or sigs[1].start != 8 or sigs[1].length != 4 or msg.length != 8:
            raise ValueError(f"{path}: {msg.name} must start with CRC 0|8 and Counter 8|4 "
                             "in an 8-byte frame")
        out[msg.name] = FrameLayout(msg.name, msg.frame_id, msg.length,
                                    int(attrs["E2E_DataID"].value), timing, msg.cycle_time,
                                    tuple(msg.senders), tuple(sigs), cls)
    return out


def _gen_decoder(fl: FrameLayout):
    """Source of `dec(u) -> (frame, None) | (None, (signal, raw))` for one frame."""
    lines = ["def dec(u):"]
    args = []
    bools = {f.name for f in dataclasses.fields(fl.cls) if f.type in ("bool", bool)}
    for s in fl.signals[2:]:
        r = f"r_{s.name}"
        mask = (1 << s.length) - 1
        lines.append(f"    {r} = (u >> {s.start}) & {mask}")
        if s.signed:
            lines.append(f"    if {r} & {1 << (s.length - 1)}: {r} -= {1 << s.length}")
        full_lo = -(1 << (s.length - 1)) if s.signed else 0
        full_hi = (1 << (s.length - 1)) - 1 if s.signed else mask
        if s.raw_min > full_lo or s.raw_max < full_hi:
            lines.append(f"    if {r} < {s.raw_min} or {r} > {s.raw_max}: "
                         f"return None, ({s.name!r}, {r})")
        if s.field in bools:
            args.append(f"{s.field}={r} == 1")
        elif s.is_integer:
            args.append(f"{s.field}={r}")
        else:   # same operation order as cantools: raw * scale + offset
            args.append(f"{s.field}={r} * {s.scale!r} + {s.offset!r}")
    args.append("counter=(u >> 8) & 15")
    lines.append(f"    return CLS({', '.join(args)}), None")
    return "\n".join(lines)


def _gen_checked(fl: FrameLayout):
    """Source of `chk(data) -> frame | None`: DLC, CRC and range checks and the decoding in one
    function, the loop's hot path (a frame, data bytes -> one call). None: the frame fails a
    check; `_decode_checked` then says which (the rare path, with the message)."""
    lines = ["def chk(data):",
             "    if len(data) != 8: return None",
             "    b0, b1, b2, b3, b4, b5, b6, b7 = data",
             "    if T[T[T[T[T[T[T[CRC0 ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6] ^ b7] ^ 0xFF != b0: "
             "return None",
             "    u = int.from_bytes(data, 'little')"]
    vals = {"counter": "(u >> 8) & 15"}
    bools = {f.name for f in dataclasses.fields(fl.cls) if f.type in ("bool", bool)}
    for s in fl.signals[2:]:
        r = f"r_{s.name}"
        mask = (1 << s.length) - 1
        lines.append(f"    {r} = (u >> {s.start}) & {mask}")
        if s.signed:
            lines.append(f"    if {r} & {1 << (s.length - 1)}: {r} -= {1 << s.length}")
        full_lo = -(1 << (s.length - 1)) if s.signed else 0
        full_hi = (1 << (s.length - 1)) - 1 if s.signed else mask
        if s.raw_min > full_lo or s.raw_max < full_hi:
            lines.append(f"    if {r} < {s.raw_min} or {r} > {s.raw_max}: return None")
        if s.field in bools:
            vals[s.field] = f"{r} == 1"
        elif s.is_integer:
            vals[s.field] = r
        else:   # same operation order as cantools (and `dec`): raw * scale + offset
            vals[s.field] = f"{r} * {s.scale!r} + {s.offset!r}"
    # positional arguments in field order (cheaper than keywords); fields no signal sets (none
    # today but `counter`'s neighbours could be) keep their defaults as keywords after the gap
    args, gap = [], False
    for f in dataclasses.fields(fl.cls):
        if f.name not in vals:
            gap = True
        elif gap:
            args.append(f"{f.name}={vals[f.name]}")
        else:
            args.append(vals[f.name])
    lines.append(f"    return CLS({', '.join(args)})")
    return "\n".join(lines)


def _gen_encoder(fl: FrameLayout, positional: bool = False):
    """Source of `enc(o, counter) -> (bytes, clipmask)`; clipmask bit i = i-th payload signal
    clamped or NaN. `positional`: `encv(<the dataclass's fields but counter, in order>, counter)`,
    the same body on values instead of an object's attributes (the loop's valve command: no frame
    object)."""
    params = [f.name for f in dataclasses.fields(fl.cls) if f.name != "counter"]
    head = f"def encv({', '.join(params)}, counter):" if positional else "def enc(o, counter):"
    lines = [head, "    clip = 0", "    u = (counter & 15) << 8"]
    for i, s in enumerate(fl.signals[2:]):
        lo_p = s.raw_min * s.scale + s.offset
        hi_p = s.raw_max * s.scale + s.offset
        nan_p = min(max(0.0, lo_p), hi_p)      # NaN goes out as 0 (or the nearest limit)
        lines.append(f"    v = {s.field}" if positional else f"    v = o.{s.field}")
        lines.append(f"    if v > {hi_p!r}: v = {hi_p!r}; clip |= {1 << i}")
        lines.append(f"    elif v < {lo_p!r}: v = {lo_p!r}; clip |= {1 << i}")
        lines.append(f"    elif v != v: v = {nan_p!r}; clip |= {1 << i}")
        if s.is_integer:
            lines.append("    r = int(v)")
        else:
            lines.append(f"    r = round((v - {s.offset!r}) / {s.scale!r})")
            # rounding at the edges must not leave the range
            lines.append(f"    if r > {s.raw_max}: r = {s.raw_max}")
            lines.append(f"    elif r < {s.raw_min}: r = {s.raw_min}")
        lines.append(f"    u |= (r & {(1 << s.length) - 1}) << {s.start}")
    lines.append("    b1, b2, b3, b4, b5, b6, b7 = (u >> 8).to_bytes(7, 'little')")
    lines.append("    c = T[T[T[T[T[T[T[CRC0 ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6] ^ b7]")
    lines.append("    return (u | c ^ 0xFF).to_bytes(8, 'little'), clip")   # byte 0 is still 0
    return "\n".join(lines)


@dataclass(frozen=True)
class _Spec:
    layout: FrameLayout
    dec: Any
    enc: Any
    crc0: int
    chk: Any = None
    encv: Any = None


def _compile(fl: FrameLayout) -> _Spec:
    crc0 = _crc_state_after_id(fl.data_id)
    ns: dict[str, Any] = {"CLS": fl.cls, "T": _CRC_TABLE, "CRC0": crc0, "round": round,
                          "int": int}
    exec(compile(_gen_decoder(fl), f"<codec dec {fl.name}>", "exec"), ns)
    dec = ns.pop("dec")
    exec(compile(_gen_encoder(fl), f"<codec enc {fl.name}>", "exec"), ns)
    enc = ns.pop("enc")
    exec(compile(_gen_encoder(fl, True), f"<codec encv {fl.name}>", "exec"), ns)
    encv = ns.pop("encv")
    exec(compile(_gen_checked(fl), f"<codec chk {fl.name}>", "exec"), ns)
    return _Spec(fl, dec, enc, crc0, ns["chk"], encv)


LAYOUT: dict[str, FrameLayout] = load_layout()
_SPECS_BY_NAME: dict[str, _Spec] = {n: _compile(fl) for n, fl in LAYOUT.items()}
_SPECS: dict[int, _Spec] = {s.layout.frame_id: s for s in _SPECS_BY_NAME.values()}
_SPEC_BY_CLS: dict[type, _Spec] = {s.layout.cls: s for s in _SPECS_BY_NAME.values()}
_CHECKED: dict[int, Any] = {fid: s.chk for fid, s in _SPECS.items()}

ID = {n: fl.frame_id for n, fl in LAYOUT.items()}
ID_SENSOR_ACC = ID["SENSOR_ACC"]
ID_SENSOR_FS = ID["SENSOR_FS"]
ID_VALVE_CMD = ID["VALVE_CMD"]
ID_VALVE_STATUS = ID["VALVE_STATUS"]
ID_RIG_STATUS = ID["RIG_STATUS"]
ID_RIG_CMD = ID["RIG_CMD"]
BENCH_IDS: tuple[int, ...] = tuple(sorted(ID.values()))
SAMPLE_MODULO = 1 << next(s.length for s in LAYOUT["SENSOR_ACC"].signals if s.name == "Sample")
RIG_TO_LOOP_IDS = tuple(fl.frame_id for fl in LAYOUT.values() if "RIG" in fl.senders)
LOOP_TO_RIG_IDS = tuple(fl.frame_id for fl in LAYOUT.values() if "LOOP" in fl.senders)


# ---------------------------------------------------------------------------- enumerations

def value_table(frame: str, signal: str) -> dict[str, int]:
    """The DBC's VAL_ table of `frame`.`signal`: name -> value."""
    sl = next(x for x in LAYOUT[frame].signals if x.name == signal)
    if not sl.choices:
        raise ValueError(f"{DBC_PATH}: {frame}.{signal} has no VAL_ table")
    return {name: value for value, name in sl.choices}


def _enum(cls_name: str, frame: str, signal: str, base=enum.IntEnum):
    return base(cls_name, value_table(frame, signal), module=__name__)


RigCommandCode = _enum("RigCommandCode", "RIG_CMD", "Command")
RigState = _enum("RigState", "RIG_STATUS", "State")
RigFaultCode = _enum("RigFaultCode", "RIG_STATUS", "FaultCode")
ValveMode = _enum("ValveMode", "VALVE_CMD", "Mode")  # VALVE_STATUS.Mode: the same table
ValveFaultBits = _enum("ValveFaultBits", "VALVE_STATUS", "Faults", enum.IntFlag)
ClippedBits = _enum("ClippedBits", "SENSOR_FS", "Clipped", enum.IntFlag)

# short names for the values the stack uses most
RIG_HELD, RIG_ARMED, RIG_RELEASED, RIG_DONE, RIG_FAULT, RIG_ESTOP = (
    RigState.HELD, RigState.ARMED, RigState.RELEASED, RigState.DONE, RigState.FAULT,
    RigState.ESTOP)
CMD_NONE, CMD_ARM, CMD_RELEASE, CMD_RESET, CMD_ABORT, CMD_DISARM = (
    RigCommandCode.NONE, RigCommandCode.ARM, RigCommandCode.RELEASE, RigCommandCode.RESET,
    RigCommandCode.ABORT, RigCommandCode.DISARM)
FAULT_WATCHDOG = ValveFaultBits.WATCHDOG
FAULT_OPEN_COIL = ValveFaultBits.OPEN_COIL
FAULT_OVERCURRENT = ValveFaultBits.OVERCURRENT
FAULT_BAD_COMMAND = ValveFaultBits.BAD_COMMAND
FAULT_SUPPLY = ValveFaultBits.SUPPLY
FAULT_FORCED_FAILSAFE = ValveFaultBits.FORCED_FAILSAFE


# ---------------------------------------------------------------------------- stateless API

def encode(obj, counter: int | None = None) -> tuple[int, bytes]:
    """Encode one typed frame -> (frame_id, 8 data bytes). Values are clamped to the DBC range."""
    spec = _SPEC_BY_CLS[type(obj)]
    data, _ = spec.enc(obj, obj.counter if counter is None else counter)
    return spec.layout.frame_id, data


def decode(frame_id: int, data: bytes):
    """Decode one frame without counter tracking -> typed frame or FrameError."""
    chk = _CHECKED.get(frame_id)
    if chk is not None:
        res = chk(data)
        if res is not None:
            return res
    spec = _SPECS.get(frame_id)
    if spec is None:
        return FrameError("unknown_id", frame_id, f"id 0x{frame_id:X} is not in the DBC")
    return _decode_checked(spec, frame_id, data)


def _decode_checked(spec: _Spec, frame_id: int, data):
    if len(data) != 8:
        return FrameError("dlc", frame_id, f"{spec.layout.name}: {len(data)} bytes, expected 8")
    t = _CRC_TABLE
    b0, b1, b2, b3, b4, b5, b6, b7 = data          # unrolled CRC: the loop's hot path
    c = t[t[t[t[t[t[t[spec.crc0 ^ b1] ^ b2] ^ b3] ^ b4] ^ b5] ^ b6] ^ b7]
    if (c ^ 0xFF) != b0:
        return FrameError("crc", frame_id,
                          f"{spec.layout.name}: CRC 0x{data[0]:02X}, computed 0x{c ^ 0xFF:02X}")
    obj, bad = spec.dec(int.from_bytes(data, "little"))
    if obj is None:
        return FrameError("range", frame_id,
                          f"{spec.layout.name}.{bad[0]}: raw value {bad[1]} outside the DBC range")
    return obj


def reseal(frame_id: int, data: bytes) -> bytes:
    """`data` with a correct CRC byte for `frame_id` (after tampering with bytes 1..7)."""
    fl = _SPECS[frame_id].layout
    return bytes((e2e_crc(fl.data_id, bytes(data[1:8])),)) + bytes(data[1:8])


def encode_raw(name: str, raws: dict[str, int], counter: int = 0) -> tuple[int, bytes]:
    """Frame `name` with the given raw (integer, unscaled) signal values, no range check, valid
    CRC: for out-of-range values on purpose (fault injection, tests). Missing signals are 0."""
    fl = LAYOUT[name]
    u = (counter & 15) << 8
    known = {s.name: s for s in fl.signals[2:]}
    for k, r in raws.items():
        s = known.get(k)
        if s is None:
            raise KeyError(f"{name} has no signal {k!r} (signals: {', '.join(known)})")
        u |= (int(r) & ((1 << s.length) - 1)) << s.start
    return fl.frame_id, reseal(fl.frame_id, u.to_bytes(8, "little"))


# ---------------------------------------------------------------------------- stateful API

class Encoder:
    """Keeps one rolling counter per frame ID (the sender side of E2E)."""

    def __init__(self) -> None:
        self._counters: dict[int, int] = {}

    def _next(self, frame_id: int) -> int:
        c = self._counters.get(frame_id, -1) + 1 & 15
        self._counters[frame_id] = c
        return c

    def encode(self, obj) -> tuple[int, bytes]:
        spec = _SPEC_BY_CLS[type(obj)]
        fid = spec.layout.frame_id
        data, _ = spec.enc(obj, self._next(fid))
        return fid, data

    def valve_command(self, current_mA: float, enable: bool, mode: int, force_N: float,
                      tick: int) -> tuple[int, bytes]:
        """VALVE_CMD from values: `encode(ValveCommandFrame(...))` without building the frame
        (the loop sends one every cycle). Same conversions, same bytes."""
        c = self._counters.get(ID_VALVE_CMD, -1) + 1 & 15
        self._counters[ID_VALVE_CMD] = c
        data, _ = _VALVE_ENCV(float(current_mA), bool(enable), int(mode), float(force_N),
                              tick & 0xFFFF, c)
        return ID_VALVE_CMD, data

    def sensor(self, s: SensorSample) -> tuple[tuple[int, bytes], tuple[int, bytes]]:
        """Both sensor frames of one sample; channels clipped to range are flagged in Clipped."""
        sample = s.sample % SAMPLE_MODULO
        acc = SensorAcc(sample, s.acc_mq, s.acc_ms, s.acc_mns)
        d_acc, clip_a = _ACC.enc(acc, self._next(ID_SENSOR_ACC))
        clip = s.clipped | (clip_a >> 1) & 7       # enc clipmask bit 0 is Sample
        if not _FORCE_LIM[0] <= s.force <= _FORCE_LIM[1]:     # also true for NaN
            clip |= 8
        if not _STROKE_LIM[0] <= s.stroke <= _STROKE_LIM[1]:
            clip |= 16
        fs = SensorForceStroke(sample, s.force, s.stroke, clip & 31)
        d_fs, _ = _FS.enc(fs, self._next(ID_SENSOR_FS))
        return (ID_SENSOR_ACC, d_acc), (ID_SENSOR_FS, d_fs)


_ACC = _SPECS_BY_NAME["SENSOR_ACC"]
_VALVE_ENCV = _SPECS_BY_NAME["VALVE_CMD"].encv
_FS = _SPECS_BY_NAME["SENSOR_FS"]


def _phys_limits(frame: str, signal: str) -> tuple[float, float]:
    sl = next(x for x in LAYOUT[frame].signals if x.name == signal)
    return sl.raw_min * sl.scale + sl.offset, sl.raw_max * sl.scale + sl.offset


_FORCE_LIM = _phys_limits("SENSOR_FS", "Force")
_STROKE_LIM = _phys_limits("SENSOR_FS", "Stroke")


class Decoder:
    """Decodes frames, checks DLC, CRC, range and counter continuity per ID; counts errors.

    Never raises. Counter: the first frame of an ID is accepted as is; afterwards a counter that
    is not previous+1 (mod 16) gives a FrameError kind 'counter': after a jump (frames lost) it
    carries the decoded, CRC-valid frame in `.frame`; a repeated counter (stale frame) has none."""

    def __init__(self) -> None:
        self._last: dict[int, int] = {}
        self.ok: collections.Counter[int] = collections.Counter()
        self.errors: collections.Counter[str] = collections.Counter()
        self.errors_by_id: dict[int, collections.Counter[str]] = collections.defaultdict(
            collections.Counter)

    def reset_counters(self) -> None:
        self._last.clear()

    def count(self, e: FrameError) -> FrameError:
        """Count an error found outside `decode` (e.g. an extended or remote frame)."""
        return self._err(e)

    def _err(self, e: FrameError) -> FrameError:
        self.errors[e.kind] += 1
        self.errors_by_id[e.frame_id][e.kind] += 1
        return e

    def decode(self, frame_id: int, data: bytes):
        chk = _CHECKED.get(frame_id)
        res = chk(data) if chk is not None else None
        if res is None:   # failed a check (or unknown id): find out which, with its message
            spec = _SPECS.get(frame_id)
            if spec is None:
                return self._err(FrameError("unknown_id", frame_id,
                                            f"id 0x{frame_id:X} is not in the DBC"))
            res = _decode_checked(spec, frame_id, data)
            if type(res) is FrameError:
                if res.kind == "range":   # intact frame: its counter still counts
                    self._last[frame_id] = data[1] & 15
                return self._err(res)
        c = res.counter
        last = self._last.get(frame_id)
        self._last[frame_id] = c
        if last is not None and c != (last + 1) & 15:
            name = _SPECS[frame_id].layout.name
            if c == last:     # stale / duplicated frame: not to be used
                return self._err(FrameError("counter", frame_id, f"{name}: counter {c} repeated"))
            return self._err(FrameError("counter", frame_id, f"{name}: counter {c}, "
                                        f"expected {(last + 1) & 15} (frames lost)", res))
        self.ok[frame_id] += 1
        return res

    def summary(self) -> dict:
        return {"ok": dict(self.ok), "errors": dict(self.errors),
                "errors_by_id": {f"0x{k:03X}": dict(v) for k, v in self.errors_by_id.items()}}
