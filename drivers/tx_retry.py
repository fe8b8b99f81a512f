"""A transmit queue that refuses a frame (ENOBUFS): retry it until the cycle's deadline.

SocketCAN returns ENOBUFS when the interface's queue (`txqueuelen`, 10 by default, `deploy/`
sets 128 for can0) is full; python-can raises `CanOperationError` with `error_code` ENOBUFS. The
frame is not lost for good: the controller drains the queue within microseconds to a few frame
times, so the send is retried, `gap_s` apart, while the cycle's deadline allows (a margin before
it, so the retry never makes the next cycle late). On a lockstep clock the gap is simulated time
(deterministic); without a deadline there is no retry (the refusal is counted, as before).
`txqueuelen` reads the interface's queue length for the preflight warning.
"""
from __future__ import annotations

import errno
import time
from pathlib import Path

import can

GAP_S = 50e-6      # between two attempts (a CAN frame at 1 Mbit/s takes ~110 us on the wire)
MARGIN_S = 100e-6  # no retry closer than this to the deadline
TXQUEUELEN_MIN = 100  # below it a 1 kHz burst overflows the queue (the kernel's default is 10)


def queue_full(e: BaseException) -> bool:
    """True when `e` is the transmit queue refusing the frame (ENOBUFS), not a bus fault."""
    code = getattr(e, "error_code", None)
    if code is None and isinstance(e.__cause__, OSError):
        code = e.__cause__.errno
    return code == errno.ENOBUFS


def retry_until(send, msg, clock, deadline: float | None, gap_s: float = GAP_S,
                margin_s: float = MARGIN_S) -> tuple[bool, int]:
    """Send `msg` again (after one refusal) until it goes or the deadline is near. -> (sent,
    refusals seen here). Any error other than a full queue ends the retry."""
    refused = 0
    if clock is None or deadline is None:
        return False, refused
    while clock.now() + gap_s + margin_s <= deadline:
        if getattr(clock, "lockstep", False):
            clock.advance(gap_s)
        else:
            time.sleep(gap_s)
        try:
            send(msg)
            return True, refused
        except can.CanError as e:
            if not queue_full(e):
                return False, refused
            refused += 1
    return False, refused


def txqueuelen(interface: str, sysfs: str = "/sys/class/net") -> int | None:
    """The interface's transmit queue length, None when it cannot be read."""
    try:
        return int(Path(sysfs, interface, "tx_queue_len").read_text().strip())
    except (OSError, ValueError):
        return None


def txqueuelen_warning(interface: str, sysfs: str = "/sys/class/net",
                       minimum: int = TXQUEUELEN_MIN) -> str | None:
    """A one-line preflight warning when the SocketCAN interface's queue is short."""
    n = txqueuelen(interface, sysfs)
    if n is None or n >= minimum:
        return None
    return (f"{interface}: txqueuelen {n} < {minimum}: bursts at the loop's rate can overflow "
            f"the transmit queue (ENOBUFS); set it with `ip link set {interface} txqueuelen 128`")


def preflight_warnings(bus_cfg: dict, sysfs: str = "/sys/class/net") -> list[str]:
    """Warnings for the bus the loop opens: a SocketCAN interface with a short transmit queue."""
    if bus_cfg.get("interface") != "socketcan":
        return []
    w = txqueuelen_warning(str(bus_cfg.get("channel", "")), sysfs)
    return [w] if w else []
