"""Fault injection as the loop sees it: each plant-side fault of sim_plant.faults and each
loop-side fault of drivers.faultbus puts the expected thing on the wire (or takes it away), from
the moment it is due, and is refused with one line when misspelt (API, sim-plant CLI, config)."""
import can
import pytest

from bench.config import ConfigError, validate
from bench.faults import Injection, check_samples
from drivers import codec
from drivers.canerr import CtrlState
from drivers.faultbus import FaultBus
from drivers.rig_io import RigIO
from sim_plant import faults
from bench.cli_plant import main
from sim_plant.node import FAULTS, PlantNode
from sim_plant.rig import load_rig

RIG = load_rig()
T_AT = 0.005   # 5 plant ticks after release


def _released(buses, fault, arg=None, t_at=T_AT, loop_bus=None):
    node = PlantNode(buses[0], RIG, perfect_sensors=True, substeps=2)
    node.lockstep = True
    faults.install(node, fault, t_at, arg)
    io = RigIO(loop_bus or buses[1])
    io.arm()
    node.poll_bus()
    io.release()
    node.poll_bus()
    io.poll()
    return node, io


def _ticks(node, io, n):
    """n lockstep ticks; per tick what the loop's RigIO got."""
    out = []
    for _ in range(n):
        io.send_valve(30.0, True, 1)
        node.poll_bus()
        out.append(io.poll())
    return out


def _split(polls):
    """Polls before / from the fault: the sample at t is the one published at tick t/dt."""
    k = round(T_AT * RIG.sensors.sample_rate_hz)
    return polls[:k - 1], polls[k - 1:]


def test_the_catalogue_is_in_the_node_registry():
    assert set(faults.CATALOGUE) <= set(FAULTS)


@pytest.mark.parametrize("channel,fid", [("acc", codec.ID_SENSOR_ACC),
                                         ("fs", codec.ID_SENSOR_FS)])
def test_sensor_silent_takes_the_channel_off_the_bus_from_t(buses, channel, fid):
    node, io = _released(buses, "sensor-silent", channel)
    before, after = _split(_ticks(node, io, 12))
    assert all(len(p.samples) == 1 for p in before)
    assert not any(p.samples for p in after)       # no complete sample once a half is gone
    assert io.decoder.ok[fid] == len(before)
    other = codec.ID_SENSOR_FS if fid == codec.ID_SENSOR_ACC else codec.ID_SENSOR_ACC
    assert io.decoder.ok[other] == 12               # the other channel keeps coming


@pytest.mark.parametrize("fault,arg,kind,fid", [
    ("crc", "fs", "crc", codec.ID_SENSOR_FS),
    ("dlc", "acc", "dlc", codec.ID_SENSOR_ACC),
    ("out-of-range", "stroke", "range", codec.ID_SENSOR_FS),
    ("out-of-range", "acc_mq", "range", codec.ID_SENSOR_ACC),
    ("frozen-counter", "acc", "counter", codec.ID_SENSOR_ACC),
])
def test_frame_faults_give_the_typed_frame_error_from_t(buses, fault, arg, kind, fid):
    node, io = _released(buses, fault, arg)
    before, after = _split(_ticks(node, io, 10))
    assert not any(p.errors for p in before)
    errs = [e for p in after for e in p.errors]
    assert errs and all(e.kind == kind and e.frame_id == fid for e in errs)
    if kind == "counter":
        assert all(e.frame is None for e in errs)   # stale: a repeat, not a lost frame
    assert not any(p.samples for p in after[1:])


def test_nan_reading_is_sent_as_zero_flagged_and_the_bench_faults_it(buses):
    node, io = _released(buses, "nan", "stroke")
    before, after = _split(_ticks(node, io, 8))
    assert all(s.clipped == 0 for p in before for s in p.samples)
    s = after[0].samples[0]
    assert s.stroke == 0.0 and s.clipped == 0b10000
    f = check_samples(after[0], 0.005, 7, True)
    assert [(x.code.name, x.channel) for x in f] == [("SENSOR_RANGE", "stroke")]
    assert check_samples(before[-1], 0.004, 6, True) == []


def test_unknown_id_burst_once(buses):
    node, io = _released(buses, "unknown-ids", "40")
    polls = _ticks(node, io, 10)
    unknown = [e for p in polls for e in p.errors if e.kind == "unknown_id"]
    assert len(unknown) == 40 and all(0x3F0 <= e.frame_id < 0x3F8 for e in unknown)
    assert sum(len(p.samples) for p in polls) == 10  # the sensor frames are untouched


def test_valve_status_fault_bits_and_silence(buses):
    node, io = _released(buses, "valve-fault", "0x12")
    polls = _ticks(node, io, 40)
    vs = [(i, p.valve_status) for i, p in enumerate(polls) if p.valve_status is not None]
    assert vs and all(v.faults & 0x12 == 0x12 for i, v in vs if i >= 4)
    assert not any(p.errors for p in polls)            # re-encoded with a valid CRC/counter


def test_valve_status_silent(buses):
    node, io = _released(buses, "valve-status-silent", t_at=0.012)
    polls = _ticks(node, io, 60)
    seen = [i for i, p in enumerate(polls) if p.valve_status is not None]
    assert seen and max(seen) < 12


def test_cmd_lost_trips_the_rig_watchdog(buses):
    node, io = _released(buses, "cmd-lost")
    polls = _ticks(node, io, 40)
    assert node.watchdog_tripped and not node.effective_command().enable
    assert node.cmd_errors == 40 - 5   # from the command that arrives at plant time t on
    bits = [p.valve_status.faults for p in polls if p.valve_status is not None]
    assert any(b & codec.FAULT_BAD_COMMAND for b in bits)
    assert any(b & codec.FAULT_WATCHDOG for b in bits)


def test_plant_dies_silent_and_deaf(buses):
    node, io = _released(buses, "plant-dies")
    polls = _ticks(node, io, 12)
    last = max(i for i, p in enumerate(polls) if p.samples)
    assert last <= 4 and not any(p.frames for p in polls[last + 1:])
    assert node.ticks <= 6  # lockstep: a dead node does not advance any more


def test_estop_at_t(buses):
    node, io = _released(buses, "estop")
    polls = _ticks(node, io, 8)
    rs = [p.rig_status for p in polls if p.rig_status is not None]
    assert rs and rs[-1].estop and rs[-1].state == codec.RIG_ESTOP
    assert not node.effective_command().enable


@pytest.mark.parametrize("name,arg,msg", [
    ("nope", None, "unknown fault 'nope'"),
    ("crc", "xyz", "not one of acc, fs"),
    ("unknown-ids", "many", "frame count"),
    ("valve-fault", "0x100", "outside 0x01..0xFF"),
    ("estop", "now", "takes no argument"),
])
def test_bad_fault_arguments_are_one_line(buses, name, arg, msg):
    node = PlantNode(buses[0], RIG)
    with pytest.raises(ValueError, match=msg) as e:
        faults.install(node, name, None, arg)
    assert "\n" not in str(e.value)


# --- the loop side: FaultBus -----------------------------------------------------------------

def test_bus_off_refuses_sends_reports_the_state_and_loses_rx(buses):
    fb = FaultBus(buses[1], [("bus-off", T_AT, None)], rate_hz=1000.0)
    node, io = _released(buses, "estop", t_at=10.0, loop_bus=fb)  # a fault that never fires
    polls = []
    sent = []
    for _ in range(10):
        sent.append(io.send_valve(30.0, True, 1))
        node.poll_bus()
        polls.append(io.poll())
    k = round(T_AT * 1000)
    assert all(p.bus_state is CtrlState.ACTIVE for p in polls[:k - 1])
    assert polls[k - 1].bus_state is CtrlState.BUS_OFF and polls[k - 1].error_frames
    assert all(sent[:k]) and not any(sent[k:])        # send_valve returns False when refused
    assert io.stats["tx_errors"] == 10 - k and fb.tx_refused == 10 - k
    assert not any(p.samples for p in polls[k:])


def test_error_passive_is_a_state_not_a_stop(buses):
    fb = FaultBus(buses[1], [("error-passive", None, None)], rate_hz=1000.0)
    node, io = _released(buses, "estop", t_at=10.0, loop_bus=fb)
    polls = _ticks(node, io, 3)
    assert io.bus_state is CtrlState.PASSIVE
    assert all(p.samples for p in polls)


def test_cpu_hog_stalls_once_per_cycle_after_t(buses):
    stalls = []
    fb = FaultBus(buses[1], [("cpu-hog", 0.004, "2.5")], rate_hz=1000.0, spin=stalls.append)
    node, io = _released(buses, "estop", t_at=10.0, loop_bus=fb)
    per_tick = []
    for _ in range(8):
        n0 = len(stalls)
        io.send_valve(0.0, False, 0)
        node.poll_bus()
        io.poll()
        per_tick.append(len(stalls) - n0)
    assert per_tick == [0, 0, 0, 1, 1, 1, 1, 1] and set(stalls) == {2.5e-3}


def test_cpu_hog_on_a_lockstep_clock_takes_simulated_time(buses):
    from bench.clock import LockstepClock
    clock = LockstepClock()
    fb = FaultBus(buses[1], [("cpu-hog", None, "3")], rate_hz=1000.0)
    fb.attach_clock(clock)
    fb.send(can.Message(arbitration_id=codec.ID_VALVE_CMD, data=bytes(8), is_extended_id=False))
    fb.recv(0.0)
    fb.recv(0.0)
    assert clock.now() == pytest.approx(3e-3)  # once per cycle, not per receive


# --- config and CLI ------------------------------------------------------------------------

def test_config_injection_splits_plant_and_bus_sides():
    cfg = validate({"faults": {"inject": ["crc:fs@t=0.3", "bus-off@t=0.31", "estop"]}})
    inj = Injection.from_specs(cfg["faults"]["inject"])
    assert [n for n, *_ in inj.plant] == ["crc", "estop"] and [n for n, *_ in inj.bus] == \
        ["bus-off"]
    assert inj.plant_args() == ["--fault", "crc:fs@t=0.3", "--fault", "estop"]


@pytest.mark.parametrize("inject,msg", [
    (["bogus"], "faults.inject[0]: bogus: unknown fault 'bogus'"),
    (["crc:fs@t=abc"], "faults.inject[0]: --fault: bad time 'abc'"),
    (["crc:fs", "cpu-hog:0"], "faults.inject[1]: cpu-hog:0: cpu-hog: 0 ms outside"),
    ([3], "faults.inject[0]: expected a string"),
    (["bus-off:x"], "takes no argument"),
])
def test_config_injection_errors_name_the_entry(inject, msg):
    with pytest.raises(ConfigError) as e:
        validate({"faults": {"inject": inject}}, "cfg.yaml")
    assert msg in str(e.value) and str(e.value).startswith("cfg.yaml: ") \
        and "\n" not in str(e.value)


def test_plant_faults_need_a_plant():
    with pytest.raises(ConfigError, match="fault of the simulated plant"):
        validate({"plant": None, "bus": {"interface": "socketcan", "channel": "can0"},
                  "faults": {"inject": ["crc:fs"]}})
    validate({"plant": None, "bus": {"interface": "socketcan", "channel": "can0"},
              "faults": {"inject": ["bus-off@t=0.3"]}})  # loop-side: fine on the real rig


@pytest.mark.realtime
def test_sim_plant_cli_injects_from_the_command_line(capsys):
    """`sim-plant --fault crc:fs` (no @t: from the start, rig still held) on a virtual bus:
    the loop side sees every SENSOR_FS with a bad CRC and every SENSOR_ACC intact."""
    import signal
    loop = can.Bus(interface="virtual", channel="faults-cli")
    io = RigIO(loop)
    old = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = [main(["--bus", "virtual:faults-cli", "--duration", "0.1", "--fault", "crc:fs"])]
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
    res = io.poll()  # the frames wait in the virtual bus's queue
    loop.shutdown()
    assert rc == [0]
    assert io.decoder.errors_by_id[codec.ID_SENSOR_FS]["crc"] > 10
    assert io.decoder.ok[codec.ID_SENSOR_ACC] > 10 and not res.samples


@pytest.mark.parametrize("spec,msg", [("crc:bogus", "--fault crc: crc: argument 'bogus'"),
                                      ("nope", "unknown fault 'nope'"),
                                      ("crc@t=-1", "must be a time >= 0")])
def test_sim_plant_cli_bad_fault_exit_2(capsys, spec, msg):
    assert main(["--bus", "virtual:faults-cli-bad", "--fault", spec]) == 2
    err = capsys.readouterr().err
    assert msg in err and err.count("\n") == 1 and "Traceback" not in err


def test_valve_stuck_reports_zero_without_a_fault_bit(buses):
    node, io = _released(buses, "valve-stuck")
    polls = _ticks(node, io, 30)
    vs = [p.valve_status for p in polls if p.valve_status is not None]
    assert vs and all(v.faults == 0 and v.current_mA == 0.0 for v in vs)
    assert not node.effective_command().enable and node.cmd.enable  # asked, not applied


def _status(current, enable=True, faults=0):
    from bench.faults import FaultRules  # noqa: F401
    from drivers.rig_io import PollResult
    return PollResult(valve_status=codec.ValveStatus(current, 0.5, 1 if enable else 0, enable,
                                                     False, faults, 0))


def test_valve_follow_rule_needs_two_frames_off_the_commands_and_ignores_a_ramp():
    from bench.faults import FaultRules
    from controller.types import Command
    r = FaultRules()
    sent = [Command(20.0 + 2.0 * k, 0.0, True, 1) for k in range(10)]  # a ramp 20..38 mA
    for c in sent:
        r.sent(c)
    assert r.check(_status(25.0), 0.3, 100, True) == []          # lagging inside the ramp
    assert r.check(_status(0.0), 0.31, 110, True) == []          # one frame off: not yet
    assert r.check(_status(0.0), 0.32, 120, True) == []          # two: not yet
    f = r.check(_status(0.0), 0.33, 130, True)                   # three in a row: a fault
    assert [x.code.name for x in f] == ["VALVE_FAULT"] and "not following" in f[0].detail
    assert r.check(_status(0.0, faults=0x02), 0.33, 130, True) == []  # the valve said why
    assert FaultRules().check(_status(0.0), 0.3, 1, True) == []  # nothing sent yet
    r2 = FaultRules()
    for c in sent:
        r2.sent(c)
    for k in range(3):
        assert r2.check(_status(0.0), 0.0, k, False) == []      # preflight: the echo check
