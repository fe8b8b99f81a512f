"""The plant node as the loop sees it: frames only. Round trips on virtual and unixcan."""
import json
import os
import subprocess
import sys
import time

import can
import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from drivers import codec
from drivers.rig_io import RigIO
from sim_plant.metrics import drop_metrics
from bench.cli_plant import main
from sim_plant.node import FC_BAD_HEIGHT, FC_RELEASE_REFUSED, PlantNode
from sim_plant.rig import load_rig
from sim_plant.valve import FAILSAFE as FAILSAFE_CMD

RIG = load_rig()
G = RIG.g
ACC_Q = 0.03 / 2          # half the wire quantum of the accelerometers


def _lockstep(buses, **kw):
    rig_bus, loop_bus = buses
    node = PlantNode(rig_bus, RIG, **kw)
    node.lockstep = True
    return node, RigIO(loop_bus)


def _drive(node, io, n, current=0.0, enable=False, mode=0, force=0.0):
    """n lockstep ticks from the loop's side; returns the samples the loop decoded."""
    out = []
    for _ in range(n):
        io.send_valve(current, enable, mode, force)
        node.poll_bus()
        out += io.poll().samples
    return out


def _frame_metrics(samples, dt, h, t0_index):
    t = (np.array([s.index for s in samples]) - t0_index + 1) * dt
    acc = np.array([s.acc_mq for s in samples]) - G
    stroke = np.array([s.stroke for s in samples])
    return drop_metrics(t, acc, stroke, f_q=RIG.f_q, h=h)


def _release(node, io, h=0.0):
    io.arm(h)
    node.poll_bus()
    io.release(h)
    node.poll_bus()
    io.poll()
    return node.sample           # index of the first sample after release


def test_held_until_armed_and_released(buses):
    node, io = _lockstep(buses, perfect_sensors=True)
    s = _drive(node, io, 20)
    assert len(s) == 20 and not node.released
    # held at rest: accelerometers read +g (specific force), stroke at top-out, no force
    assert all(abs(x.acc_mq - G) <= ACC_Q and x.stroke == pytest.approx(0, abs=5e-6) for x in s)
    assert node.plant.truth.x[0] == pytest.approx(0.4)
    io.release()                                       # not armed: refused
    node.poll_bus()
    st = io.poll().rig_status
    assert st.state == codec.RIG_HELD and st.fault_code == FC_RELEASE_REFUSED and not st.released
    io.arm()
    node.poll_bus()
    assert io.poll().rig_status.state == codec.RIG_ARMED
    io.release()
    node.poll_bus()
    st = io.poll().rig_status
    assert st.state == codec.RIG_RELEASED and st.released and st.fault_code == 0
    s = _drive(node, io, 50)
    assert all(abs(x.acc_mq) <= ACC_Q for x in s[1:])  # free fall reads 0


def test_virtual_round_trip_frames_carry_the_physics(buses):
    node, io = _lockstep(buses, perfect_sensors=True)
    k0 = _release(node, io)
    samples = _drive(node, io, 700)
    assert io.stats["errors"] == {} and len(samples) == 700 and io.incomplete == 0
    mf = _frame_metrics(samples, node.dt, node.h, k0)
    mt = node.truth_metrics()
    assert 0.28 < mt["impact_time_s"] < 0.29                      # 0.4 m free fall
    # frames see the impact when the quantised stroke leaves 0: within two samples
    assert 0 <= mf["impact_time_s"] - mt["impact_time_s"] <= 2 * node.dt
    assert mf["first_peak_mq_mps2"] > 20.0
    assert mf["first_peak_mq_mps2"] == pytest.approx(mt["first_peak_mq_mps2"], abs=ACC_Q + 1e-9)
    assert mf["max_stroke_m"] == pytest.approx(mt["max_stroke_m"], abs=2.5e-6 + 1e-9)


def test_noisy_sensor_models_reach_the_loop_unchanged(buses):
    node, io = _lockstep(buses, seed=7, record=True)
    _release(node, io)
    samples = _drive(node, io, 400)
    sent = node.sent_samples[-400:]
    for got, want in zip(samples, sent):
        assert got.sample == want.sample % codec.SAMPLE_MODULO
        assert abs(got.acc_mq - want.acc_mq) <= ACC_Q + 1e-9
        assert abs(got.force - want.force) <= 0.3125 + 1e-9
        assert abs(got.stroke - want.stroke) <= 2.5e-6 + 1e-12
    # noise is there (the sensor model ran), and differs from the perfect truth
    tr = node.truth_log[-400:]
    assert np.std([s.acc_mq - (t.acc[0] + G) for s, t in zip(samples, tr)]) > 0.02


def test_valve_commands_reach_the_valve_and_status_reports_it(buses):
    node, io = _lockstep(buses, perfect_sensors=True)
    _release(node, io)
    _drive(node, io, 100, current=30.0, enable=True, mode=1)
    vs = io.latest_valve_status
    tr = node.plant.truth
    assert vs.enable and vs.mode == 1 and vs.current_mA == pytest.approx(30.0)
    assert vs.spool == pytest.approx(tr.spool, abs=2.5e-4) and tr.spool > 0.5
    assert not vs.watchdog and vs.faults == 0
    # a semi-active valve refuses active-force mode: fail-safe, flagged
    _drive(node, io, 20, force=500.0, enable=True, mode=2)
    vs = io.latest_valve_status
    assert not vs.enable and vs.faults & codec.FAULT_BAD_COMMAND


def test_active_node_applies_the_force(buses):
    node, io = _lockstep(buses, perfect_sensors=True, actuator="active")
    _release(node, io)
    _drive(node, io, 5, force=-1200.0, enable=True, mode=2)
    assert node.plant.truth.active_force == pytest.approx(-1200.0, abs=0.625)


def test_watchdog_trips_on_bad_commands_and_latches(buses):
    node, io = _lockstep(buses, perfect_sensors=True, watchdog_ms=20.0)
    rig_bus, loop_bus = buses
    _release(node, io)
    _drive(node, io, 10, current=30.0, enable=True, mode=1)
    assert node.effective_command().enable
    enc = codec.Encoder()
    for _ in range(25):                      # 25 ms of ticks with corrupted commands
        fid, data = enc.encode(codec.ValveCommandFrame(30.0, True, 1))
        loop_bus.send(can.Message(arbitration_id=fid, data=bytes([data[0] ^ 0xFF]) + data[1:],
                                  is_extended_id=False))
        node.poll_bus()
    assert node.ticks == 35 and node.cmd_errors == 25
    res = io.poll()
    assert node.watchdog_tripped and not node.effective_command().enable
    _drive(node, io, 10, current=30.0, enable=True, mode=1)   # good commands again: latched
    vs = io.latest_valve_status
    assert vs.watchdog and vs.faults & codec.FAULT_WATCHDOG and not vs.enable
    assert res.rig_status is not None
    io.reset()
    node.poll_bus()
    st = io.poll().rig_status
    assert st.state == codec.RIG_HELD and not node.watchdog_tripped and not st.released


def test_abort_forces_fail_safe(buses):
    node, io = _lockstep(buses, perfect_sensors=True)
    _release(node, io)
    _drive(node, io, 5, current=30.0, enable=True, mode=1)
    io.abort()
    node.poll_bus()
    io.latest_valve_status = None
    _drive(node, io, 15, current=30.0, enable=True, mode=1)
    assert io.latest_rig_status.state == codec.RIG_FAULT
    vs = io.latest_valve_status
    assert not vs.enable and vs.current_mA == 0.0 and vs.faults & codec.FAULT_FORCED_FAILSAFE
    assert node.effective_command().enable is False


def test_height_from_the_release_command(buses):
    node, io = _lockstep(buses, perfect_sensors=True)
    io.arm(0.9)                                   # above limits.drop_max (0.76)
    node.poll_bus()
    st = io.poll().rig_status
    assert st.fault_code == FC_BAD_HEIGHT and node.h == 0.4
    k0 = _release(node, io, 0.7)
    assert node.h == pytest.approx(0.7, abs=2.5e-4)
    samples = _drive(node, io, 420)
    mf = _frame_metrics(samples, node.dt, node.h, k0)
    assert mf["impact_time_s"] == pytest.approx(np.sqrt(2 * node.h / G), abs=2e-3)


@pytest.mark.realtime
def test_realtime_thread_on_virtual(buses):
    rig_bus, loop_bus = buses
    node = PlantNode(rig_bus, RIG, perfect_sensors=True, watchdog_ms=200.0)
    io = RigIO(loop_bus)
    node.start()
    try:
        deadline = time.monotonic() + 5
        while io.latest_rig_status is None and time.monotonic() < deadline:
            io.poll()
            time.sleep(0.005)
        io.arm()
        io.release()
        samples = []
        while time.monotonic() < deadline and node.plant.t < 0.45:
            io.send_valve(0.0, False, 0)
            samples += io.poll().samples
            time.sleep(0.002)
        node.stop()
        samples += io.poll().samples
    finally:
        node.stop()
    assert io.latest_rig_status.released and node.plant.t >= 0.45
    after = [s for s in samples if s.index >= samples[-1].index - int(node.plant.t / node.dt) + 1]
    mf = _frame_metrics(after, node.dt, node.h, after[0].index)
    mt = node.truth_metrics()
    assert mf["first_peak_mq_mps2"] == pytest.approx(mt["first_peak_mq_mps2"], abs=ACC_Q + 1e-9)
    assert io.stats["errors"] == {}


@pytest.mark.realtime
def test_unixcan_round_trip_with_the_node_in_another_process(ucan_dir, monkeypatch):
    monkeypatch.setenv("DROPBENCH_UNIXCAN_DIR", ucan_dir)
    n_ticks = 600
    proc = subprocess.Popen(
        [sys.executable, "-m", "bench.cli_plant", "--bus", "unixcan:rt", "--lockstep",
         "--perfect-sensors", "--duration", str(n_ticks / 1000.0)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=dict(os.environ))
    from drivers.bus import open_bus
    io = RigIO(open_bus("unixcan:rt", role="loop", node="loop"))
    try:
        deadline = time.monotonic() + 30
        while io.latest_rig_status is None and time.monotonic() < deadline:
            io.poll()
            time.sleep(0.01)
        assert io.latest_rig_status is not None, "no heartbeat from sim-plant"
        io.arm()
        io.release()
        while not (io.latest_rig_status.released) and time.monotonic() < deadline:
            io.poll()
            time.sleep(0.005)
        samples = []
        for _ in range(n_ticks):
            io.send_valve(0.0, False, 0)
            got = []
            while not got and time.monotonic() < deadline:
                got = io.poll().samples
            samples += got
        out, err = proc.communicate(timeout=30)
    finally:
        io.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    summary = json.loads(out.strip().splitlines()[-1])
    mt = summary["truth_metrics"]
    mf = _frame_metrics(samples, 1e-3, 0.4, samples[0].index)
    assert len(samples) == n_ticks and io.stats["errors"] == {}
    assert mf["first_peak_mq_mps2"] == pytest.approx(mt["first_peak_mq_mps2"], abs=ACC_Q + 1e-9)
    assert 0 <= mf["impact_time_s"] - mt["impact_time_s"] <= 2e-3


@pytest.mark.parametrize("args,err", [
    (["--bus", "vcan0"], "--bus"),
    (["--bus", "udp_multicast:x"], "--bus"),
    (["--drop", "0.9", "--bus", "virtual:cli"], "drop height"),
    (["--rate", "0", "--bus", "virtual:cli"], "--rate"),
    (["--fault", "gremlins", "--bus", "virtual:cli"], "unknown fault 'gremlins'"),
    (["--rig", "/nonexistent/rig.yaml", "--bus", "virtual:cli"], "rig.yaml"),
    (["--bus", "socketcan:nosuchcan0"], "cannot open"),
    (["--substeps", "0", "--bus", "virtual:cli"], "--substeps: must be >= 1, got '0'"),
    (["--seed", "1.5", "--bus", "virtual:cli"], "--seed: expected an integer"),
    (["--actuator", "hydraulic", "--bus", "virtual:cli"], "--actuator"),
    (["--no-such-flag"], "unrecognized arguments: --no-such-flag"),
])
def test_cli_bad_input_exit_2_one_line(args, err, capsys):
    assert main(args) == 2
    e = capsys.readouterr().err
    assert err in e and e.count("\n") == 1 and "Traceback" not in e


def test_fault_hooks_reach_the_wire(buses):
    node, io = _lockstep(buses, perfect_sensors=True)
    _release(node, io)

    def drop_fs_of_sample_5(msg, node):
        if msg.arbitration_id == codec.ID_SENSOR_FS and node.sample == 5:
            return None
        return msg

    def nan_stroke(reading, node):
        return reading.__class__(**{**reading.__dict__, "stroke": float("nan")}) \
            if node.sample == 8 else reading

    node.tx_hooks.append(drop_fs_of_sample_5)
    node.sensor_hooks.append(nan_stroke)
    samples = _drive(node, io, 12)
    assert [s.sample for s in samples] == [k for k in range(12) if k != 5]
    assert io.incomplete == 1 and io.stats["errors"] == {"counter": 1}
    s8 = next(s for s in samples if s.sample == 8)
    assert s8.clipped == 0b10000 and s8.stroke == 0.0

    def corrupt(msg, node):                     # rx side: every valve command mangled
        if msg.arbitration_id == codec.ID_VALVE_CMD:
            msg.data[3] ^= 0xFF
        return msg

    node.rx_hooks.append(corrupt)
    _drive(node, io, 5, current=30.0, enable=True, mode=1)
    assert node.cmd_errors == 5 and node.ticks == 17      # still a clock tick each


@pytest.mark.realtime
def test_cli_fault_registry(monkeypatch, capsys):
    from sim_plant import node as node_mod
    seen = []
    monkeypatch.setitem(node_mod.FAULTS, "probe",
                        lambda node, t, arg: seen.append((type(node).__name__, t, arg)))
    assert main(["--bus", "virtual:cli-fault", "--duration", "0.02",
                 "--fault", "probe:fs@t=0.25"]) == 0
    assert seen == [("PlantNode", 0.25, "fs")]
    out = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert out["ticks"] > 0 and not out["released"]
    assert main(["--bus", "virtual:cli-fault", "--fault", "probe@x=1"]) == 2


class _SinkBus:
    def __init__(self):
        self.sent = []

    def send(self, msg, timeout=None):
        self.sent.append(msg)

    def recv(self, timeout=None):
        return None


_ops = st.one_of(
    st.tuples(st.sampled_from(["arm", "release", "reset", "abort", "disarm"]),
              st.sampled_from([0.0, 0.3, 0.5, 0.76, 0.9])),
    st.tuples(st.just("valve"), st.tuples(st.floats(-10, 100), st.booleans(), st.integers(0, 2))),
    st.tuples(st.just("garbage"), st.binary(min_size=0, max_size=9)),
    st.tuples(st.just("ticks"), st.integers(1, 30)),
)


@settings(max_examples=60, deadline=None)
@given(ops=st.lists(_ops, max_size=25))
# an abort mid-fall, then release: the rig stays released, not released again
@example(ops=[("arm", 0.0), ("release", 0.0), ("abort", 0.0), ("release", 0.0)])
def test_property_rig_state_machine_is_safe(ops):
    bus = _SinkBus()
    node = PlantNode(bus, RIG, perfect_sensors=True, substeps=2)
    node.lockstep = True
    enc = codec.Encoder()
    cmds = {"arm": codec.CMD_ARM, "release": codec.CMD_RELEASE, "reset": codec.CMD_RESET,
            "abort": codec.CMD_ABORT, "disarm": codec.CMD_DISARM}
    armed = False
    for op, arg in ops:
        was_released = node.released  # (a rig aborted in its fall stays released)
        if op in cmds:
            fid, data = enc.encode(codec.RigCommand(cmds[op], arg))
            node.handle(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
            if node.released and not was_released and not (op == "release" and armed):
                pytest.fail(f"released by {op} without being armed")
        elif op == "valve":
            fid, data = enc.encode(codec.ValveCommandFrame(*arg))
            node.handle(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        elif op == "garbage":
            node.handle(can.Message(arbitration_id=codec.ID_VALVE_CMD, data=arg,
                                    is_extended_id=False, check=False))
        else:
            for _ in range(arg):
                node.tick()
        armed = node.state == codec.RIG_ARMED
        assert 0.0 < node.h <= RIG.drop_max
        if node.state in (codec.RIG_FAULT, codec.RIG_ESTOP) or node.watchdog_tripped:
            assert node.effective_command() == FAILSAFE_CMD
        if node.state in (codec.RIG_HELD, codec.RIG_ARMED):
            assert not node.released
    # everything the node sent is a valid frame of the map
    dec = codec.Decoder()
    assert all(not isinstance(dec.decode(m.arbitration_id, m.data), codec.FrameError)
               for m in bus.sent)



# --- a valve command acts from the substep it arrives in ---------------------------------

def _released_plant(n=10):
    from sim_plant.stepper import Plant
    p = Plant(RIG, 0.4, actuator="semi-active", substeps=n)
    p.step(0.27, FAILSAFE_CMD)  # just before the impact: the valve's force matters
    return p


def test_plant_step_splits_a_tick_at_the_arrival_substep():
    from sim_plant.valve import ActuatorCommand
    old, new = ActuatorCommand(5.0, 0.0, True), ActuatorCommand(80.0, 0.0, True)
    dt = 1e-3
    split = _released_plant()
    split.step(dt, old, then=[(3, new)])
    # the same substeps one by one (a plant of one substep per dt/10): 3 old, 7 new
    ref = _released_plant()
    ref.substeps = 1
    for j in range(10):
        ref.step(dt / 10, old if j < 3 else new)
    assert split.x == ref.x and split.t == ref.t
    # and not what a tick-start command would have given: the spool started later
    early = _released_plant()
    early.step(dt, new)
    assert split.x[6] < early.x[6] and split.x != early.x
    # no switch (or one at substep 0) is the plain tick, bit for bit
    a, b = _released_plant(), _released_plant()
    a.step(dt, old, then=[(0, new)])
    b.step(dt, new)
    assert a.x == b.x


def test_lockstep_node_applies_a_command_after_its_delay(buses):
    # 0.35 ms after the sample, 10 substeps of 0.1 ms: from substep 3 of the next tick
    from sim_plant.stepper import Plant
    from sim_plant.valve import ActuatorCommand
    node, io = _lockstep(buses, perfect_sensors=True, command_delay_s=0.35e-3)
    node.state = codec.RIG_ARMED
    node.plant.release()
    node.state = codec.RIG_RELEASED
    ref = Plant(RIG, 0.4, actuator="semi-active", substeps=1)
    ref.release()
    cur = [0.0, 0.0, 60.0, 60.0, 120.0, 0.0]
    prev = FAILSAFE_CMD
    for i, c in enumerate(cur):
        cmd = ActuatorCommand(c, 0.0, True) if c else FAILSAFE_CMD
        io.send_valve(c, bool(c), 1 if c else 0)
        node.poll_bus()
        for j in range(10):
            ref.step(1e-4, prev if j < 3 else cmd)
        prev = cmd
        assert node.plant.x == pytest.approx(ref.x, rel=1e-12, abs=1e-15), i


def test_realtime_node_applies_a_command_at_its_arrival(buses):
    # a known arrival time inside the tick's wall-clock span: 0.62 ms in -> substep 6
    from sim_plant.stepper import Plant
    from sim_plant.valve import ActuatorCommand
    rig_bus, _ = buses
    node = PlantNode(rig_bus, RIG, perfect_sensors=True)
    node.plant.release()
    node.state = codec.RIG_RELEASED
    node.plant.step(0.27, FAILSAFE_CMD)
    ref = Plant(RIG, 0.4, actuator="semi-active", substeps=1)
    ref.release()
    ref.x, ref.t = node.plant.x, node.plant.t
    enc = codec.Encoder()

    def frame(current):
        fid, data = enc.encode(codec.ValveCommandFrame(current, bool(current), 1 if current
                                                       else 0, 0.0, 0))
        return can.Message(arbitration_id=fid, data=data, is_extended_id=False)
    start = time.perf_counter()
    node.handle(frame(90.0), t=start + 0.62e-3)
    node.handle(frame(0.0), t=start + 1.25e-3)  # the next tick's: it waits
    node.tick(start)
    for j in range(10):
        ref.step(1e-4, FAILSAFE_CMD if j < 6 else ActuatorCommand(90.0, 0.0, True))
    assert node.plant.x == pytest.approx(ref.x, rel=1e-12, abs=1e-15)
    assert node.effective_command().current_mA == 90.0
    node.tick(start + 1e-3)  # 0.25 ms into the next: substep 2
    for j in range(10):
        ref.step(1e-4, ActuatorCommand(90.0, 0.0, True) if j < 2 else FAILSAFE_CMD)
    assert node.plant.x == pytest.approx(ref.x, rel=1e-12, abs=1e-15)
