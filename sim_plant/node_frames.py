"""What the plant node puts on the bus: its sensor samples, VALVE_STATUS and RIG_STATUS, encoded
with the `drivers` codecs and passed through the node's `tx_hooks` and `sensor_hooks`.

`NodeFrames` is a part of `sim_plant.node.PlantNode` (a mixin: the node's state is set up in its
`__init__`); on sim_plant's CAN side with the node.
"""
from __future__ import annotations

import dataclasses

import can

from drivers import codec
from drivers.codec import (FAULT_BAD_COMMAND, FAULT_FORCED_FAILSAFE, FAULT_WATCHDOG, RigStatus,
                           SensorSample, ValveStatus)


def cycle_ticks(name: str, rate_hz: float) -> int:
    """Ticks between two frames `name` at its DBC cycle time (10 ms if it has none)."""
    ms = codec.LAYOUT[name].cycle_time_ms or 10
    return max(1, round(ms * 1e-3 * rate_hz))


class NodeFrames:
    """PlantNode's sending side."""

    def _send(self, fid: int, data: bytes) -> None:
        msgs = [can.Message(arbitration_id=fid, data=data, is_extended_id=False, check=False)]
        for hook in self.tx_hooks:
            out = []
            for m in msgs:
                r = hook(m, self)
                if r is None:
                    continue
                out.extend(r if isinstance(r, list) else [r])
            msgs = out
        for m in msgs:
            try:
                self.bus.send(m)
            except can.CanError:
                self.tx_errors += 1      # bus-off / full queue: the rig keeps going

    def publish_sensors(self) -> SensorSample:
        tr = self.plant.truth
        r = self.sensors.sample(tr)
        for hook in self.sensor_hooks:
            r = hook(r, self)
        s = SensorSample(self.sample, r.acc_mq, r.acc_ms, r.acc_mns, r.force, r.stroke)
        for fid, data in self.encoder.sensor(s):
            self._send(fid, data)
        if self.record:
            self.sent_samples.append(dataclasses.replace(s, index=self.sample, timestamp=tr.t))
        self.sample += 1
        return s

    def valve_status(self) -> ValveStatus:
        tr = self.plant.truth
        eff = self.effective_command()
        faults = 0
        if self.watchdog_tripped:
            faults |= FAULT_WATCHDOG
        if self.cmd_errors != self._cmd_errors_reported or self._mode_error:
            faults |= FAULT_BAD_COMMAND
        if self.forced_failsafe or self.estop_active:
            faults |= FAULT_FORCED_FAILSAFE
        i_meas = min(max(eff.current_mA, 0.0), self.rig.valve.i_max_mA) if eff.enable else 0.0
        if self.actuator != "semi-active":
            i_meas = 0.0
        mode = 0 if not eff.enable else (self.cmd_frame.mode if self.cmd_frame else 0)
        return ValveStatus(i_meas, tr.spool, mode, eff.enable, self.watchdog_tripped, faults,
                           self.cmd_errors & 0xFF)

    def publish_valve_status(self) -> None:
        st = self.valve_status()
        self._cmd_errors_reported = self.cmd_errors
        self._send(*self.encoder.encode(st))

    def rig_status(self) -> RigStatus:
        return RigStatus(self.state, self.released, self.estop_active,
                         self.state == codec.RIG_ARMED, not self.estop_active, self.h,
                         min(self.plant.t, 65.535) if self.released else 0.0, self.fault_code)

    def publish_rig_status(self) -> None:
        self._send(*self.encoder.encode(self.rig_status()))
