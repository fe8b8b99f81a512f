"""Calibration files: forms, tare at rest, raw kept, bad files named by file and key."""
import random

import pytest

from drivers.calibration import (CHANNELS, G, Calibration, CalibrationError, from_mapping,
                                 load_calibration)
from drivers.codec import SensorSample


def test_packaged_default_is_identity():
    cal = load_calibration()
    assert cal.is_identity and set(cal.channels) == set(CHANNELS)
    assert cal.channels["force"].unit == "N" and cal.channels["acc_mq"].serial == "SIM-ACC-MQ"


def _cal(**over):
    chans = {n: {"gain": 1.0} for n in CHANNELS}
    chans.update(over)
    return from_mapping({"channels": chans}, "test.yaml")


def test_forms_gain_two_point_poly():
    cal = _cal(acc_mq={"gain": 2.0, "offset": -1.0},
               force={"two_point": {"raw": [0.0, 1000.0], "value": [10.0, 1010.0 * 2 - 10]}},
               stroke={"poly": [0.001, 1.0, 0.5], "serial": "LVDT-9", "date": "2026-11-02"})
    s = cal.apply(SensorSample(1, 3.0, 4.0, 5.0, 500.0, 0.2))
    assert s.acc_mq == 5.0 and s.acc_ms == 4.0
    assert s.force == pytest.approx(10.0 + 500.0 * 2.0)
    assert s.stroke == pytest.approx(0.001 + 0.2 + 0.5 * 0.04)
    assert s.raw.acc_mq == 3.0 and s.raw.force == 500.0     # raw kept
    assert cal.channels["stroke"].serial == "LVDT-9"
    # calibrating a calibrated sample starts from its raw values again, not twice
    assert cal.apply(s).raw is s.raw


def test_tare_makes_rest_read_g_and_zero():
    rng = random.Random(3)
    cal = _cal(acc_mq={"gain": 1.01, "offset": 0.2})
    rest = [SensorSample(i, 9.7 + rng.gauss(0, 0.05), 9.9, 9.6, 12.0 + rng.gauss(0, 1), 0.004)
            for i in range(200)]
    tared = cal.tare(rest)
    cal_rest = [tared.apply(s) for s in rest]
    for ch, want in (("acc_mq", G), ("acc_ms", G), ("acc_mns", G), ("force", 0.0), ("stroke", 0.0)):
        assert sum(getattr(s, ch) for s in cal_rest) / len(rest) == pytest.approx(want, abs=1e-9)
    # gain is kept: a 10 m/s^2 step in raw is 10.1 calibrated
    a = tared.apply(SensorSample(0, 19.7, 0, 0, 0, 0)).acc_mq - tared.apply(
        SensorSample(0, 9.7, 0, 0, 0, 0)).acc_mq
    assert a == pytest.approx(10.1)
    only = cal.tare(rest, channels=["force"])
    assert only.channels["acc_mq"].tare == 0.0 and only.channels["force"].tare != 0.0
    with pytest.raises(CalibrationError, match="at least one sample"):
        cal.tare([])


@pytest.mark.parametrize("text,where", [
    ("channels: [1, 2]", "channels"),
    ("channels: {acc_mq: {gain: 1.0}}", "channels.acc_ms: missing"),
    ("foo: 1\nchannels: {}", "foo: unknown key (known: channels)"),
    ("channels:\n  acc_mq: {poly: [1, 2, 3, 4, 5, 6, 7]}\n", "channels.acc_mq.poly: expected a list of 1..6"),
    ("channels:\n  acc_mq: {two_point: {raw: [1], value: [0, 1]}}\n", "two_point.raw: expected a list of 2"),
    ("channels:\n  acc_mq: {gain: 1e3}\n", "channels.acc_mq.gain: expected a number (YAML 1.1"),
    ("channels:\n  acc_mq: {tare: .inf}\n", "channels.acc_mq.tare: must be finite, got inf"),
    ("channels:\n  acc_xx: {gain: 1.0}\n", "channels.acc_xx: unknown key"),
    ("channels:\n  acc_mq: {gain: x}\n", "channels.acc_mq.gain"),
    ("channels:\n  acc_mq: {gian: 1.0}\n", "channels.acc_mq.gian: unknown key"),
    ("channels:\n  acc_mq: {gain: 1.0, poly: [0, 1]}\n", "exactly one"),
    ("channels:\n  acc_mq: {two_point: {raw: [1, 1], value: [0, 1]}}\n", "must differ"),
    ("channels:\n  acc_mq: {gain: 0.0}\n", "zero gain"),
    ("channels:\n  acc_mq: {gain: 1.0, unit: g}\n", "acc_mq.unit"),
    ("channels: {acc_mq: [", "line 1: invalid YAML"),
])
def test_bad_files_one_line_error_naming_file_and_key(tmp_path, text, where):
    full = {n: "{gain: 1.0}" for n in CHANNELS}
    p = tmp_path / "cal.yaml"
    if text.startswith("channels:\n  acc_mq"):
        body = text + "".join(f"  {n}: {full[n]}\n" for n in CHANNELS if n != "acc_mq")
    else:
        body = text
    p.write_text(body)
    with pytest.raises(CalibrationError) as ei:
        load_calibration(p)
    msg = str(ei.value)
    assert str(p) in msg and where in msg and "\n" not in msg


def test_dates_and_numeric_serials_are_kept_as_text():
    cal = _cal(force={"gain": 2.0, "serial": 1234, "date": __import__("datetime").date(2026, 11, 2)})
    assert cal.channels["force"].serial == "1234" and cal.channels["force"].date == "2026-11-02"


def test_missing_file(tmp_path):
    with pytest.raises(CalibrationError, match="cannot read"):
        load_calibration(tmp_path / "nope.yaml")


def test_identity_object():
    assert Calibration.identity().is_identity
