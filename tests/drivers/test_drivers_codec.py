"""The wire format: DBC loads cleanly, the fast codec equals cantools, bad frames are classified."""
import random
import re
import subprocess
import sys
import warnings

import cantools
import pytest

from drivers import codec
from drivers.codec import (DBC_PATH, Decoder, Encoder, FrameError, LAYOUT, RigCommand, RigStatus,
                           SensorSample, ValveCommandFrame, ValveStatus)

DB = cantools.database.load_file(str(DBC_PATH), strict=True)


def test_dbc_loads_strict_without_warnings():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        db = cantools.database.load_file(str(DBC_PATH), strict=True)
    assert {m.name for m in db.messages} == set(LAYOUT)
    # the CLI the lab uses to watch candump output must accept it too
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(DBC_PATH)],
                         capture_output=True, text=True)
    assert out.returncode == 0 and "warning" not in (out.stdout + out.stderr).lower()


def test_ranges_meet_the_rig_requirements():
    sig = {(m, s.name): s for m, fl in LAYOUT.items() for s in fl.signals}
    g = 9.80665
    for ch in ("AccMq", "AccMs", "AccMns"):
        s = sig["SENSOR_ACC", ch]
        assert s.raw_min * s.scale <= -50 * g and s.raw_max * s.scale >= 50 * g
    f = sig["SENSOR_FS", "Force"]
    assert f.raw_min * f.scale <= -20000 and f.raw_max * f.scale >= 20000
    st = sig["SENSOR_FS", "Stroke"]
    assert st.raw_min * st.scale + st.offset <= 0 and st.raw_max * st.scale + st.offset >= 0.3
    # the sensors fit in two classic frames
    assert sum(fl.timing == "tick" and "RIG" in fl.senders for fl in LAYOUT.values()) == 2
    assert all(fl.length == 8 for fl in LAYOUT.values())


def test_crc_is_sae_j1850_and_mixes_the_data_id():
    assert codec.crc8_j1850(b"123456789") == 0x4B     # published check value
    payload = bytes(range(1, 8))
    ids = {fl.data_id for fl in LAYOUT.values()}
    assert len(ids) == len(LAYOUT)
    assert len({codec.e2e_crc(i, payload) for i in ids}) == len(ids)
    assert codec.e2e_crc(0x1234, payload) == codec.crc8_j1850(bytes([0x34, 0x12]) + payload)


def _random_values(fl, rng):
    """Random in-range raw values -> physical values (as a sender would hold them)."""
    raws = {s.name: rng.randint(s.raw_min, s.raw_max) for s in fl.signals[2:]}
    phys = {s.name: (raws[s.name] if s.is_integer else raws[s.name] * s.scale + s.offset)
            for s in fl.signals[2:]}
    return raws, phys


def _make(fl, phys, counter):
    kwargs = {s.field: phys[s.name] for s in fl.signals[2:]}
    for f in ("enable", "watchdog", "released", "estop", "armed", "interlock_ok"):
        if f in kwargs:
            kwargs[f] = bool(kwargs[f])
    return fl.cls(counter=counter, **kwargs)


@pytest.mark.parametrize("name", sorted(LAYOUT))
def test_fast_codec_equals_cantools(name):
    fl = LAYOUT[name]
    msg = DB.get_message_by_name(name)
    rng = random.Random(hash(name) & 0xFFFF)
    for _ in range(300):
        raws, phys = _random_values(fl, rng)
        counter = rng.randint(0, 15)
        obj = _make(fl, phys, counter)
        fid, data = codec.encode(obj)
        assert fid == msg.frame_id
        ref = msg.encode({"CRC": data[0], "Counter": counter, **phys}, strict=True)
        assert data == ref
        ct = msg.decode(data, decode_choices=False)
        back = codec.decode(fid, data)
        assert not isinstance(back, FrameError), back
        assert back.counter == ct["Counter"] == counter
        for s in fl.signals[2:]:
            assert getattr(back, s.field) == ct[s.name], (name, s.name)
            assert getattr(back, s.field) == phys[s.name]


def test_encoder_clamps_and_flags_clipped_channels():
    enc = Encoder()
    (ia, da), (ifs, dfs) = enc.sensor(SensorSample(3, 9.81, 800.0, -800.0, 25000.0, 0.1))
    a, fs = codec.decode(ia, da), codec.decode(ifs, dfs)
    assert a.acc_ms == pytest.approx(490.5) and a.acc_mns == pytest.approx(-490.5)
    assert fs.force == 20000.0 and fs.stroke == pytest.approx(0.1, abs=5e-6)
    assert fs.clipped == 0b01110                 # acc_ms, acc_mns, force
    (_, _), (_, dfs2) = enc.sensor(SensorSample(4, 0, 0, 0, 0, 0.5))
    assert codec.decode(ifs, dfs2).clipped == 0b10000
    # NaN (a broken sensor model or injected fault) goes out as 0, flagged, never raises
    (ia, da), (ifs, dfs) = enc.sensor(SensorSample(5, float("nan"), 0, 0, float("nan"), 0))
    assert codec.decode(ia, da).acc_mq == 0.0 and codec.decode(ifs, dfs).clipped == 0b01001
    _, dv = codec.encode(ValveCommandFrame(float("nan"), True, 1, float("nan")))
    v = codec.decode(codec.ID_VALVE_CMD, dv)
    assert v.current_mA == 0.0 and v.force_N == 0.0


def test_rolling_counter_per_id_wraps():
    enc = Encoder()
    dec = Decoder()
    for i in range(40):
        fid, data = enc.encode(ValveCommandFrame(10.0, True, 1))
        assert data[1] & 15 == i % 16
        assert not isinstance(dec.decode(fid, data), FrameError)
        fid, data = enc.encode(RigStatus(0, False))
        assert data[1] & 15 == i % 16
        assert not isinstance(dec.decode(fid, data), FrameError)
    assert dec.errors == {}


def _good(obj=None):
    return codec.encode(obj or ValveStatus(100.0, 0.5, 1, True, False), counter=0)


def test_bad_frames_classified_and_counted():
    dec = Decoder()
    fid, data = _good()
    assert isinstance(dec.decode(fid, data), ValveStatus)
    # wrong DLC
    e = dec.decode(fid, data[:7])
    assert isinstance(e, FrameError) and e.kind == "dlc"
    # bad CRC: one payload bit flipped
    bad = bytearray(data)
    bad[4] ^= 0x10
    assert dec.decode(fid, bytes(bad)).kind == "crc"
    # the same bytes under another ID fail the CRC (data ID mixed in)
    assert dec.decode(codec.ID_VALVE_CMD, data).kind == "crc"
    # unknown ID
    assert dec.decode(0x7FF, data).kind == "unknown_id"
    # counter jump: 0 then 5 -> counter error that still carries the frame
    _, d5 = codec.encode(ValveStatus(100.0, 0.5, 1, True, False), counter=5)
    e = dec.decode(fid, d5)
    assert e.kind == "counter" and isinstance(e.frame, ValveStatus) and "expected 1" in e.detail
    e = dec.decode(fid, d5)
    assert e.kind == "counter" and "repeated" in e.detail and e.frame is None
    # out-of-range raw value with a valid CRC: Spool raw 4095 (> 1.0)
    _, raw = codec.encode_raw("VALVE_STATUS", {"Spool": 4095, "Mode": 1}, counter=6)
    e = dec.decode(fid, raw)
    assert e.kind == "range" and "Spool" in e.detail
    # out-of-range mode (3) in a valve command
    fid_v, raw = codec.encode_raw("VALVE_CMD", {"Mode": 3})
    assert dec.decode(fid_v, raw).kind == "range"
    # a tampered frame resealed with a good CRC decodes to the tampered value
    t = bytearray(_good()[1])
    t[2] ^= 0x01
    assert isinstance(codec.decode(fid, codec.reseal(fid, t)), ValveStatus)
    with pytest.raises(KeyError, match="no signal"):
        codec.encode_raw("VALVE_CMD", {"Nope": 1})
    assert dict(dec.errors) == {"dlc": 1, "crc": 2, "unknown_id": 1, "counter": 2, "range": 2}
    assert dict(dec.errors_by_id[fid]) == {"dlc": 1, "crc": 1, "counter": 2, "range": 1}
    assert dict(dec.errors_by_id[codec.ID_VALVE_CMD]) == {"crc": 1, "range": 1}
    assert dec.ok[fid] == 1


def test_decoding_random_garbage_never_raises():
    dec = Decoder()
    rng = random.Random(1)
    kinds = set()
    for _ in range(3000):
        fid = rng.choice(codec.BENCH_IDS + (0x7FF, 0))
        data = bytes(rng.randrange(256) for _ in range(rng.choice((0, 3, 8, 8, 8, 12))))
        r = dec.decode(fid, data)
        if isinstance(r, FrameError):
            kinds.add(r.kind)
    assert {"dlc", "crc", "unknown_id"} <= kinds


def test_rig_command_roundtrip():
    fid, data = codec.encode(RigCommand(codec.CMD_RELEASE, 0.4), counter=3)
    r = codec.decode(fid, data)
    assert r.command == codec.CMD_RELEASE and r.drop_height == pytest.approx(0.4, abs=1.25e-4)


from hypothesis import given, settings, strategies as st  # noqa: E402


@settings(max_examples=300, deadline=None)
@given(fid=st.integers(0, 0x7FF), data=st.binary(min_size=0, max_size=16))
def test_property_decode_never_raises(fid, data):
    r = Decoder().decode(fid, data)
    assert isinstance(r, FrameError) or type(r) in {fl.cls for fl in LAYOUT.values()}


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(vals=st.tuples(*[finite_or_not] * 5))
def test_property_sensor_encode_clamps_within_a_quantum(vals):
    (ia, da), (ifs, dfs) = Encoder().sensor(SensorSample(0, *vals))
    a, fs = codec.decode(ia, da), codec.decode(ifs, dfs)
    got = (a.acc_mq, a.acc_ms, a.acc_mns, fs.force, fs.stroke)
    quanta = (0.03, 0.03, 0.03, 0.625, 5e-6)
    lims = ((-490.5, 490.5),) * 3 + ((-20000, 20000), (-0.01, 0.315))
    for i, (v, g, q, (lo, hi)) in enumerate(zip(vals, got, quanta, lims)):
        inside = lo <= v <= hi
        assert bool(fs.clipped >> i & 1) == (not inside)
        want = min(max(v, lo), hi) if v == v else min(max(0.0, lo), hi)
        assert abs(g - want) <= q / 2 + 1e-9


def test_candump_lines_decode_with_the_cantools_cli():
    # what `candump -L vcan0 | cantools decode dropbench.dbc` shows the lab (the SocketCAN tier
    # runs the real candump; here the log lines are written by hand)
    enc = Encoder()
    frames = list(enc.sensor(SensorSample(9, 0.0, 9.81, -12.3, 1500.0, 0.123)))
    frames.append(enc.encode(ValveCommandFrame(22.5, True, 1)))
    log = "".join(f"(1.000000) vcan0 {fid:03X}#{data.hex().upper()}\n" for fid, data in frames)
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", "--single-line",
                          str(DBC_PATH)], input=log, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.splitlines()

    def val(line, sig):
        return float(re.search(rf"\b{sig}: ([-0-9.e]+)", line).group(1))

    assert "SENSOR_ACC(" in lines[0] and val(lines[0], "Sample") == 9
    assert val(lines[0], "AccMns") == pytest.approx(-12.3, abs=0.015)
    assert "SENSOR_FS(" in lines[1] and val(lines[1], "Stroke") == pytest.approx(0.123, abs=2.5e-6)
    assert val(lines[1], "Force") == pytest.approx(1500.0, abs=0.32)
    assert "VALVE_CMD(" in lines[2] and val(lines[2], "Current") == pytest.approx(22.5)
    assert "SEMI_ACTIVE" in lines[2]


def test_fused_hot_path_decoder_agrees_with_the_checked_path():
    # Decoder.decode first tries the generated one-call `chk` (DLC, CRC, range, decoding);
    # only when it refuses a frame does `_decode_checked` say why. On random resealed payloads
    # (valid CRC, raws often out of range), flipped bits and short frames the two must agree:
    # the same frame where the checked path decodes, a refusal exactly where it errs.
    rng = random.Random(8)
    for name, fl in sorted(LAYOUT.items()):
        spec = codec._SPECS[fl.frame_id]
        seen = {"ok": 0, "range": 0, "crc": 0, "dlc": 0}
        for _ in range(2000):
            data = codec.reseal(fl.frame_id, bytes(rng.randrange(256) for _ in range(8)))
            pick = rng.random()
            if pick < 0.1:
                data = data[:rng.choice((0, 7))] + (b"\0" * 2 if rng.random() < 0.5 else b"")
            elif pick < 0.2:
                b = bytearray(data)
                b[rng.randrange(8)] ^= 1 << rng.randrange(8)
                data = bytes(b)
            ref = codec._decode_checked(spec, fl.frame_id, data)
            got = spec.chk(data)
            if isinstance(ref, FrameError):
                assert got is None, (name, data.hex(), ref)
                seen[ref.kind] += 1
            else:
                assert got == ref and type(got) is type(ref), (name, data.hex())
                seen["ok"] += 1
        assert seen["ok"] and seen["crc"] and seen["dlc"], (name, seen)


def test_valve_command_from_values_is_the_frame_encoding():
    # Encoder.valve_command (RigIO.send_valve, every cycle) skips the frame object: the bytes
    # and the rolling counter must be those of encode(ValveCommandFrame(...)), also for values
    # to clamp, NaN, and ticks to wrap
    rng = random.Random(5)
    fast, ref = Encoder(), Encoder()
    specials = [float("nan"), float("inf"), -float("inf"), -1.0, 3000.049, 4000.0, 1e9]
    for i in range(400):
        cur = rng.choice(specials) if i % 7 == 0 else rng.uniform(-100.0, 3200.0)
        force = rng.choice(specials) if i % 11 == 0 else rng.uniform(-25000.0, 25000.0)
        enable, mode = rng.random() < 0.5, rng.choice((0, 1, 2, 3, -1))
        tick = rng.choice((0, 1, 65535, 65536, 70000, rng.randrange(1 << 20)))
        got = fast.valve_command(cur, enable, mode, force, tick)
        want = ref.encode(ValveCommandFrame(float(cur), bool(enable), int(mode), float(force),
                                            tick & 0xFFFF))
        assert got == want, (cur, enable, mode, force, tick)
        if i % 5 == 0:   # both share the encoder's per-ID counter with encode()
            assert fast.encode(ValveCommandFrame(1.0, True, 1)) == \
                ref.encode(ValveCommandFrame(1.0, True, 1))


def test_enumerations_are_the_dbc_value_tables():
    from controller import types
    from sim_plant import node
    tables = {(m.name, s.name): {str(n): int(v) for v, n in s.choices.items()}
              for m in DB.messages for s in m.signals if s.choices}
    for cls, key in ((codec.RigCommandCode, ("RIG_CMD", "Command")),
                     (codec.RigState, ("RIG_STATUS", "State")),
                     (codec.RigFaultCode, ("RIG_STATUS", "FaultCode")),
                     (codec.ValveMode, ("VALVE_CMD", "Mode")),
                     (codec.ValveFaultBits, ("VALVE_STATUS", "Faults")),
                     (codec.ClippedBits, ("SENSOR_FS", "Clipped"))):
        assert {e.name: int(e) for e in cls} == tables[key], key
    assert tables[("VALVE_CMD", "Mode")] == tables[("VALVE_STATUS", "Mode")]
    # the controller (which imports nothing of ours) writes the same mode values
    assert (types.MODE_PASSIVE, types.MODE_SEMI, types.MODE_ACTIVE) == tuple(codec.ValveMode)
    # the plant node's fault codes are the DBC's
    assert node.FC_ABORTED is codec.RigFaultCode.ABORTED
    with pytest.raises(ValueError, match="no VAL_ table"):
        codec.value_table("VALVE_CMD", "Current")
