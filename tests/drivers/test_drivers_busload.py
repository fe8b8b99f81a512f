"""Bus load of the frame map: worst-case frame length, load at a rate, max rate, CLI."""
import json

import cantools
import pytest

from bench.cli_busload import main
from drivers.busload import WARN_LOAD, bus_load, frame_bits
from drivers.codec import DBC_PATH


def test_worst_case_frame_lengths():
    # published worst cases (stuffing + 3-bit intermission): 8 bytes 135 bits / 160 extended
    assert frame_bits(8) == 135 and frame_bits(8, extended=True) == 160
    assert frame_bits(0) == 55
    with pytest.raises(ValueError):
        frame_bits(9)


def test_load_from_the_dbc_timing():
    db = cantools.database.load_file(str(DBC_PATH))
    r = bus_load(1000.0, 1e6)
    # independent sum from cantools: every cycle-time-1 ms frame runs at the loop rate
    per_tick = [m for m in db.messages if m.cycle_time == 1]
    fixed = [m for m in db.messages if m.cycle_time and m.cycle_time > 1]
    expect = 135 * (1000 * len(per_tick) + sum(1000.0 / m.cycle_time for m in fixed))
    assert r.bits_per_s == pytest.approx(expect)
    assert r.load == pytest.approx(expect / 1e6) and r.load < WARN_LOAD and r.warning is None
    # at the stated max rate the bus is exactly full / at the warning threshold
    assert bus_load(r.max_rate_hz, 1e6).load == pytest.approx(1.0)
    assert bus_load(r.max_rate_70_hz, 1e6).load == pytest.approx(WARN_LOAD)
    # half the bitrate: the same traffic takes twice the share
    assert bus_load(1000.0, 5e5).load == pytest.approx(2 * r.load)


def test_warning_above_70_percent():
    r = bus_load(1000.0, 500_000.0)
    assert r.load > WARN_LOAD and "above 70 %" in r.warning
    assert "overloaded" in bus_load(5000.0, 1e6).warning


def test_cli(capsys):
    assert main(["--rate", "1000", "--bitrate", "1000000", "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["load"] == pytest.approx(bus_load().load)
    assert main(["--bitrate", "250000"]) == 0
    assert "warning" in capsys.readouterr().err
    assert main(["--rate", "fast"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bench-busload: error:") and "--rate" in err and err.count("\n") == 1
    assert main(["--no-such-flag"]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_cli_reads_rate_and_bitrate_from_a_config(tmp_path, capsys):
    p = tmp_path / "c.yaml"
    p.write_text("loop:\n  rate_hz: 2000\nbus:\n  bitrate: 500000\n")
    assert main(["--config", str(p), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["load"] == pytest.approx(bus_load(2000.0, 5e5).load)
    p.write_text("bus:\n  bitrate: 5e5\n")
    assert main(["--config", str(p)]) == 2
    err = capsys.readouterr().err
    assert f"{p}: bus.bitrate: expected an integer (YAML 1.1" in err and err.count("\n") == 1
