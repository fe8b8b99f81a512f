"""Fault catalogue of the plant node: what the rig can do wrong, injected through the node's hooks.

    sim-plant --fault crc:fs@t=0.3          # from the CLI (`NAME[:ARG][@t=T]`: `parse_fault`)
    install(node, "crc", 0.3, "fs")         # from a test or an in-process bench run

`t` is plant time since release (s): the first faulty sample is the one at `t`; without `@t=` the
fault is active from the start (the bench's preflight must then refuse to release). The node
registers every fault of this module in `sim_plant.node.FAULTS` (`register`); the loop-side faults
(bus state of the loop's own controller, CPU hog) are in `drivers.faultbus`.

These faults work on frames, so this module is on the CAN side of sim_plant with the node: the
modules of sim_plant that import `drivers` (tests/architecture/test_layout.py). It imports no node: the
node hands each fault itself (`install(node, ...)`).
"""
from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass
from typing import Callable

import can

from drivers import codec

from .valve import FAILSAFE

_CHANNEL_IDS = {"acc": (codec.ID_SENSOR_ACC,), "fs": (codec.ID_SENSOR_FS,),
                "sensors": (codec.ID_SENSOR_ACC, codec.ID_SENSOR_FS),
                "valve-status": (codec.ID_VALVE_STATUS,), "rig-status": (codec.ID_RIG_STATUS,)}
_READING_FIELDS = ("acc_mq", "acc_ms", "acc_mns", "force", "stroke")
# raw values one past each signal's DBC range (a valid CRC, a value the decoder must refuse)
_OUT_OF_RANGE = {"acc_mq": ("SENSOR_ACC", "AccMq"), "acc_ms": ("SENSOR_ACC", "AccMs"),
                 "acc_mns": ("SENSOR_ACC", "AccMns"), "force": ("SENSOR_FS", "Force"),
                 "stroke": ("SENSOR_FS", "Stroke")}
UNKNOWN_ID_BASE = 0x3F0  # no frame of the DBC lives there
EXIT_CODE_DEATH = 70     # `plant-dies:exit`: the process vanishes with this status


@dataclass(frozen=True)
class FaultDef:
    name: str
    summary: str           # how it is injected (docs/reliability.md)
    args: tuple            # accepted ARG values (empty: free-form, checked by the factory)
    default: str | None
    install: Callable      # (node, t_at, arg) -> None


def _active(node, t_at: float | None) -> bool:
    if t_at is None:
        return True
    return node.released and node.plant.t >= t_at - 1e-9


def _ids(arg: str) -> tuple:
    return _CHANNEL_IDS[arg]


def _tx(node, fn):
    node.tx_hooks.append(fn)


# --------------------------------------------------------------------------- the faults

def _silent(node, t_at, arg):
    ids = _ids(arg)
    _tx(node, lambda m, n: None if m.arbitration_id in ids and _active(n, t_at) else m)


def _frozen(node, t_at, arg):
    """The sender's counter and data stop changing: the same frame again every sample."""
    ids = _ids(arg)
    held: dict[int, bytes] = {}

    def hook(m, n):
        fid = m.arbitration_id
        if fid not in ids:
            return m
        if not _active(n, t_at):
            held[fid] = bytes(m.data)
            return m
        data = held.setdefault(fid, bytes(m.data))
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False, check=False)
    _tx(node, hook)


def _crc(node, t_at, arg):
    """A payload bit flipped on the wire, CRC not recomputed (every frame of the channel)."""
    ids = _ids(arg)

    def hook(m, n):
        if m.arbitration_id in ids and _active(n, t_at):
            d = bytearray(m.data)
            d[7] ^= 0x10
            m.data = d
        return m
    _tx(node, hook)


def _dlc(node, t_at, arg):
    ids = _ids(arg)

    def hook(m, n):
        if m.arbitration_id in ids and _active(n, t_at):
            return can.Message(arbitration_id=m.arbitration_id, data=bytes(m.data[:6]),
                               is_extended_id=False, check=False)
        return m
    _tx(node, hook)


def _out_of_range(node, t_at, arg):
    """One raw value past its DBC range with a valid CRC and counter (a sensor electronics
    fault the E2E check cannot see)."""
    frame, signal = _OUT_OF_RANGE[arg]
    fid = codec.ID[frame]
    sl = next(s for s in codec.LAYOUT[frame].signals if s.name == signal)
    bad = sl.raw_max + 1

    def hook(m, n):
        if m.arbitration_id != fid or not _active(n, t_at):
            return m
        u = int.from_bytes(bytes(m.data), "little")
        mask = ((1 << sl.length) - 1) << sl.start
        u = (u & ~mask) | ((bad & ((1 << sl.length) - 1)) << sl.start)
        m.data = bytearray(codec.reseal(fid, u.to_bytes(8, "little")))
        return m
    _tx(node, hook)


def _nan(node, t_at, arg):
    """The sensor model produces NaN (a broken ADC / division in the transmitter): the encoder
    sends 0 and raises the channel's Clipped flag."""
    def hook(r, n):
        if _active(n, t_at):
            return dataclasses.replace(r, **{arg: math.nan})
        return r
    node.sensor_hooks.append(hook)


def _count(arg: str) -> int:
    try:
        count = int(arg)
    except ValueError:
        raise ValueError(f"expected a frame count, got {arg!r}") from None
    if not 1 <= count <= 10_000:
        raise ValueError(f"frame count {count} outside 1..10000")
    return count


def _bits(arg: str) -> int:
    try:
        bits = int(arg, 0)
    except ValueError:
        raise ValueError(f"expected fault bits (e.g. 0x02), got {arg!r}") from None
    if not 1 <= bits <= 0xFF:
        raise ValueError(f"fault bits {arg} outside 0x01..0xFF")
    return bits


def _unknown_ids(node, t_at, arg):
    count = _count(arg)
    done = [False]

    def hook(m, n):
        if done[0] or m.arbitration_id != codec.ID_SENSOR_FS or not _active(n, t_at):
            return m
        done[0] = True  # one burst, right behind this sample
        return [m] + [can.Message(arbitration_id=UNKNOWN_ID_BASE + (i % 8), data=bytes(8),
                                  is_extended_id=False, check=False) for i in range(count)]
    _tx(node, hook)


def _valve_fault(node, t_at, arg):
    bits = _bits(arg)

    def hook(m, n):
        if m.arbitration_id == codec.ID_VALVE_STATUS and _active(n, t_at):
            st = codec.decode(m.arbitration_id, bytes(m.data))
            if type(st) is codec.ValveStatus:   # same counter, the fault bits added
                _, data = codec.encode(dataclasses.replace(st, faults=st.faults | bits))
                m.data = bytearray(data)
        return m
    _tx(node, hook)


def _cmd_lost(node, t_at, arg):
    """Valve commands do not reach the valve intact (a broken rx path on the rig): each VALVE_CMD
    arrives with a bad CRC, the valve keeps the last good one until its watchdog fails safe."""
    def hook(m, n):
        if m.arbitration_id == codec.ID_VALVE_CMD and _active(n, t_at):
            d = bytearray(m.data)
            d[0] ^= 0xFF
            return can.Message(arbitration_id=m.arbitration_id, data=bytes(d),
                               is_extended_id=False, check=False)
        return m
    node.rx_hooks.append(hook)


def _valve_stuck(node, t_at, arg):
    """The valve stops following its commands without flagging it (a coil open or a spool stuck
    the driver does not see): the plant gets the passive damper, VALVE_STATUS reports the current
    that really flows (0 mA) and no fault bit."""
    applied = node.effective_command

    def stuck():
        return FAILSAFE if _active(node, t_at) else applied()
    node.effective_command = stuck


def _plant_dies(node, t_at, arg):
    """`silent`: the node stops sending and hears nothing (in-process: a dead node);
    `exit`: the process ends at once, no cleanup (as after a crash)."""
    dead = [False]

    def tick(n):
        if not dead[0] and _active(n, t_at):
            if arg == "exit":
                os._exit(EXIT_CODE_DEATH)
            dead[0] = True
    node.tick_hooks.append(tick)
    node.tx_hooks.append(lambda m, n: None if dead[0] else m)
    node.rx_hooks.insert(0, lambda m, n: None if dead[0] else m)   # lockstep: no more ticks


def _estop(node, t_at, arg):
    def tick(n):
        if not n.estop_active and _active(n, t_at):
            n.estop()
    node.tick_hooks.append(tick)


def _plant_bus_off(node, t_at, arg):
    """The rig's own CAN controller goes bus-off: it stops transmitting (unixcan: through the
    simulated bus state, where the bus refuses its frames; elsewhere by dropping them)."""
    state = {"off": False}

    def tick(n):
        if not state["off"] and _active(n, t_at):
            state["off"] = True
            set_state = getattr(n.bus, "set_state", None)
            if set_state is not None:
                try:
                    set_state("bus-off")
                except ValueError:
                    pass
    node.tick_hooks.append(tick)
    _tx(node, lambda m, n: None if state["off"] else m)


CATALOGUE: dict[str, FaultDef] = {d.name: d for d in (
    FaultDef("sensor-silent", "node drops every frame of the channel", ("acc", "fs", "sensors"),
             "fs", _silent),
    FaultDef("frozen-counter", "node repeats the channel's last frame (counter and data frozen)",
             ("acc", "fs"), "acc", _frozen),
    FaultDef("crc", "node flips a payload bit after the CRC (every frame of the channel)",
             ("acc", "fs", "valve-status", "rig-status"), "fs", _crc),
    FaultDef("dlc", "node sends the channel's frames with 6 data bytes", ("acc", "fs"), "acc",
             _dlc),
    FaultDef("out-of-range", "node sends a raw value one past the DBC range, CRC valid",
             _READING_FIELDS, "stroke", _out_of_range),
    FaultDef("nan", "sensor model yields NaN: wire 0 + Clipped flag", _READING_FIELDS, "acc_mq",
             _nan),
    FaultDef("unknown-ids", "node sends a burst of frames with IDs not in the DBC", (), "50",
             _unknown_ids),
    FaultDef("valve-status-silent", "node stops sending VALVE_STATUS", (), None,
             lambda n, t, a: _silent(n, t, "valve-status")),
    FaultDef("valve-fault", "VALVE_STATUS reports fault bits (default 0x02 open coil)", (), "0x02",
             _valve_fault),
    FaultDef("cmd-lost", "VALVE_CMD frames reach the valve corrupted (not applied): the rig's "
             "command watchdog", (), None, _cmd_lost),
    FaultDef("valve-stuck", "the valve stops following its commands, no fault bit (open coil "
             "unseen by the driver)", (), None, _valve_stuck),
    FaultDef("plant-dies", "the plant node dies (silent and deaf, or `exit`: process gone)",
             ("silent", "exit"), "silent", _plant_dies),
    FaultDef("estop", "the rig's E-stop is pressed", (), None, _estop),
    FaultDef("plant-bus-off", "the rig's CAN controller goes bus-off (its frames stop)", (), None,
             _plant_bus_off),
)}


def parse_fault(spec: str) -> tuple[str, float | None, str | None]:
    """NAME[:ARG][@t=T] -> (name, t, arg)."""
    t = None
    if "@" in spec:
        spec, at = spec.split("@", 1)
        if not at.startswith("t="):
            raise ValueError(f"--fault: expected NAME[@t=SECONDS], got {spec}@{at}")
        try:
            t = float(at[2:])
        except ValueError:
            raise ValueError(f"--fault: bad time {at[2:]!r}") from None
    name, _, arg = spec.partition(":")
    return name, t, arg or None


def install(node, name: str, t_at: float | None = None, arg: str | None = None) -> None:
    """Install fault `name` on `node`; ValueError (one line) for an unknown name or argument."""
    check_arg(name, arg)
    d = CATALOGUE[name]
    if t_at is not None and not (math.isfinite(t_at) and t_at >= 0):
        raise ValueError(f"@t={t_at!r}: must be a time >= 0 s after release")
    d.install(node, t_at, arg if arg is not None else d.default)


def check_arg(name: str, arg: str | None) -> None:
    """ValueError (one line) unless `arg` suits fault `name` (config validation uses this)."""
    d = CATALOGUE.get(name)
    if d is None:
        raise ValueError(f"unknown fault {name!r} (available: {', '.join(sorted(CATALOGUE))})")
    if arg is None:
        return
    if d.args:
        if arg not in d.args:
            raise ValueError(f"{name}: argument {arg!r} is not one of {', '.join(d.args)}")
    elif d.default is None:
        raise ValueError(f"{name}: takes no argument, got {arg!r}")
    elif name == "unknown-ids":
        _count(arg)
    elif name == "valve-fault":
        _bits(arg)


def register(registry: dict) -> None:
    """Put every fault of the catalogue into a `FAULTS`-style registry (name -> factory)."""
    for name in CATALOGUE:
        registry.setdefault(name, (lambda nm: lambda node, t, arg: install(node, nm, t, arg))(name))

