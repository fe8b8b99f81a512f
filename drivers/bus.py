"""Open a CAN bus from a config mapping (YAML section `bus:`) or a `--bus` string.

    open_bus({"interface": "socketcan", "channel": "vcan0", "fd": False}, role="loop")
    open_bus({"interface": "virtual", "channel": "bench"})
    open_bus({"interface": "unixcan", "channel": "bench", "node": "plant"})
    open_bus(parse_bus_spec("unixcan:bench"))

`role` selects the kernel receive filters: "loop" receives the rig -> loop frames, "rig" the
loop -> rig frames, None every bench frame. Filters are applied in the kernel on socketcan and
inside the interface on unixcan; on `virtual` none are set (python-can filters virtual frames in
`recv`, and a filtered frame would end a `recv(timeout=0)` drain early; the in-process bus only
carries bench frames anyway). Error frames are always received (python-can enables
CAN_RAW_ERR_FILTER on socketcan).
"""
from __future__ import annotations

from collections.abc import Mapping

import can

from bench.schema import BUS_FIELDS, BUS_INTERFACES, SchemaError, Section, check, fail
from drivers import codec

INTERFACES = BUS_INTERFACES
FIELDS = BUS_FIELDS   # bitrate is accepted everywhere for bus-load figures, never applied (a
# SocketCAN device's bitrate is set with `ip link`, virtual and unixcan have none)
_KEYS = {
    "socketcan": ("interface", "channel", "fd", "filters", "receive_own_messages", "bitrate"),
    "virtual": ("interface", "channel", "receive_own_messages", "bitrate"),
    "unixcan": ("interface", "channel", "node", "filters", "receive_own_messages", "bitrate"),
}
_SCHEMAS = {iface: Section({k: FIELDS[k] for k in keys}) for iface, keys in _KEYS.items()}
ROLES = (None, "loop", "rig")


class BusConfigError(SchemaError):
    """Bad bus configuration; the message is one line naming the key and where it came from."""


def parse_bus_spec(spec: str, where: str = "--bus") -> dict:
    """"interface:channel" (e.g. "unixcan:bench", "socketcan:vcan0", "virtual:x") -> config."""
    if not isinstance(spec, str) or ":" not in spec:
        raise BusConfigError(f"{where}: expected INTERFACE:CHANNEL (one of "
                             f"{', '.join(INTERFACES)}), got {spec!r}")
    iface, channel = spec.split(":", 1)
    if iface not in INTERFACES:
        raise BusConfigError(f"{where}: interface {iface!r} is not one of {', '.join(INTERFACES)}")
    if not channel:
        raise BusConfigError(f"{where}: empty channel in {spec!r}")
    return {"interface": iface, "channel": channel}


def filters_for(role: str | None) -> list[dict]:
    if role not in ROLES:
        raise BusConfigError(f"bus role {role!r} is not one of loop, rig, None")
    ids = {None: codec.BENCH_IDS, "loop": codec.RIG_TO_LOOP_IDS,
           "rig": codec.LOOP_TO_RIG_IDS}[role]
    return [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in sorted(ids)]


def validate_bus_config(cfg: Mapping, where: str = "bus config") -> dict:
    """The bus section checked (bench.schema) for its interface's keys; defaults filled."""
    if not isinstance(cfg, Mapping):
        fail(BusConfigError, where, "", "expected a mapping with interface and channel", cfg)
    if "interface" not in cfg:
        fail(BusConfigError, where, "interface", "missing key")
    iface = FIELDS["interface"].check(cfg["interface"], "interface", where, BusConfigError)
    out = check(_SCHEMAS[iface], cfg, where, BusConfigError)
    if not out["channel"]:
        fail(BusConfigError, where, "channel", "expected a non-empty string", out["channel"])
    return out


def open_bus(cfg: Mapping | str, role: str | None = None, where: str = "bus config",
             node: str | None = None) -> can.BusABC:
    """Open the configured bus. Raises BusConfigError for a bad config, can.CanError (python-can)
    when the interface cannot be opened (e.g. no such SocketCAN device)."""
    if isinstance(cfg, str):
        cfg = parse_bus_spec(cfg, where)
    cfg = validate_bus_config(cfg, where)
    iface, channel = cfg["interface"], cfg["channel"]
    own = cfg["receive_own_messages"]
    filters = filters_for(role) if cfg.get("filters", True) else None
    if iface == "socketcan":
        return can.Bus(interface="socketcan", channel=channel, fd=cfg.get("fd", False),
                       can_filters=filters, receive_own_messages=own)
    if iface == "virtual":
        return can.Bus(interface="virtual", channel=channel, receive_own_messages=own)
    from drivers.unixbus import UnixCanBus    # direct: works without the entry point installed
    try:
        return UnixCanBus(channel=channel, can_filters=filters, receive_own_messages=own,
                          node=cfg.get("node") or node or role or "node")
    except ValueError as e:
        raise BusConfigError(f"{where}: {e}") from None
