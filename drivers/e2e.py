"""E2E protection of the dropbench frames (AUTOSAR E2E profile 1 style): byte 0 is a CRC8 SAE
J1850 (poly 0x1D, init 0xFF, xorout 0xFF, not reflected) over the frame's 16-bit data ID (low
byte, then high byte) followed by data bytes 1..7; bits 8..11 are a rolling counter 0..15 per
frame ID (drivers.codec checks both)."""
from __future__ import annotations

CRC8_POLY = 0x1D
CRC8_INIT = 0xFF
CRC8_XOROUT = 0xFF


def make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        c = byte
        for _ in range(8):
            c = ((c << 1) ^ poly) & 0xFF if c & 0x80 else (c << 1) & 0xFF
        table.append(c)
    return tuple(table)


CRC_TABLE = make_table(CRC8_POLY)


def crc8_j1850(data: bytes, init: int = CRC8_INIT) -> int:
    """CRC8 SAE J1850 of `data` (check value of b"123456789" is 0x4B)."""
    c = init
    t = CRC_TABLE
    for b in data:
        c = t[c ^ b]
    return c ^ CRC8_XOROUT


def crc_state_after_id(data_id: int) -> int:
    # The data ID is never sent; it only seeds the CRC so a frame cannot be mistaken for another.
    t = CRC_TABLE
    c = t[CRC8_INIT ^ (data_id & 0xFF)]
    return t[c ^ (data_id >> 8)]


def e2e_crc(data_id: int, payload7: bytes) -> int:
    """The CRC byte of a frame: J1850 over data ID (lo, hi) + data bytes 1..7."""
    c = crc_state_after_id(data_id)
    t = CRC_TABLE
    for b in payload7:
        c = t[c ^ b]
    return c ^ CRC8_XOROUT
