"""Health monitor: turns what a poll saw (frames, errors, bus state, timing) into named faults.

The one place that decides what the rig and the bus report is a fault: `supervise`, called once
per loop cycle with the poll result and the cycle's raw frames, runs the monitor's own checks
(`check`) and its rules (bench/faults.py FaultRules), and marks `expected` what our own abort
makes the rig report (the run logs those as the fail-safe's confirmation, not as faults). The
run latches the first fault and sends the fail-safe command in the same cycle. Thresholds come
from the `faults:` section of the bench config.
"""
from __future__ import annotations

import dataclasses
import math

from drivers import codec
from drivers.canerr import CtrlState

from .faults import FaultRules
from .sample_counter import max_timeout_cycles
from .state import Fault, FaultCode

_NAME = {codec.ID_SENSOR_ACC: "SENSOR_ACC", codec.ID_SENSOR_FS: "SENSOR_FS",
         codec.ID_VALVE_STATUS: "VALVE_STATUS", codec.ID_RIG_STATUS: "RIG_STATUS"}
_SENSOR_IDS = (codec.ID_SENSOR_ACC, codec.ID_SENSOR_FS)
_VALVE_SILENT_PERIODS = 5  # VALVE_STATUS cycle times without one -> silent
_RIG_FAULT_STATES = (codec.RigState.FAULT, codec.RigState.ESTOP)
# drivers/frame_order.py: intact frames that are not new (each a fault at once, like a jump)
ORDER_FAULTS = {"duplicate": FaultCode.SENSOR_DUPLICATE, "replay": FaultCode.SENSOR_REPLAY,
                "order": FaultCode.SENSOR_ORDER}


class Monitor:
    def __init__(self, fcfg: dict, loop_rate_hz: float, sample_rate_hz: float,
                 rules: FaultRules | None = None):
        self.cfg = fcfg
        self.rules = FaultRules() if rules is None else rules
        self.aborted = False  # the run sent RIG_CMD abort: the rig's report of it is expected
        self._confirmed: set = set()  # codes whose expected report was given once
        period = 1.0 / loop_rate_hz
        # Silent: no frame for `sensor_timeout_cycles` loop periods, and never less than two
        # sample periods (a loop faster than the sensors sees empty cycles normally).
        self.sensor_timeout_s = max(fcfg["sensor_timeout_cycles"] * period, 2.0 / sample_rate_hz)
        vs = (codec.LAYOUT["VALVE_STATUS"].cycle_time_ms or 10) * 1e-3
        self.valve_timeout_s = _VALVE_SILENT_PERIODS * vs
        self.last_seen: dict[int, float] = {}
        self._period = period
        self._prev_now: float | None = None
        self.away_s = 0.0  # the loop's own absences (a stalled host), left out of the silences
        self.away_max_s = 0.0  # the longest of them
        self._unwatched: dict[int, float] = {}  # of it, since each channel was last seen
        # ... but never past what the 7-bit sample counter spans (bench/sample_counter.py): a
        # longer silence, watched or not, could hide a wrap
        self._wall_limit_s = max(self.sensor_timeout_s, max_timeout_cycles(
            loop_rate_hz, max(loop_rate_hz, sample_rate_hz)) * period)
        self.errors: dict[str, int] = {"crc": 0, "dlc": 0, "counter": 0, "unknown_id": 0,
                                       "range": 0}
        self.stale_run: dict[int, int] = {}
        self.late_in_control = 0
        self.started_at: float | None = None
        self.armed = False  # silence checks only once every channel has been seen once

    def supervise(self, now: float, t_run: float, res, frames, cycle: int, controlling: bool,
                  info=None, released: bool = True) -> list[Fault]:
        """This cycle's faults: the monitor's checks, then its rules'. After our abort, the
        rig's forced fail-safe (RIG_STATUS.FaultCode ABORTED, VALVE_STATUS.Faults exactly
        FORCED_FAILSAFE) comes back `expected`, once per code; its repeats are dropped."""
        found = self.check(now, t_run, res, frames, cycle, controlling, info, released)
        found += self.rules.check(res, t_run, cycle, released)
        if not self.aborted:
            return found
        out = []
        for f in found:
            if not self.confirms_abort(f):
                out.append(f)
            elif f.code not in self._confirmed:
                self._confirmed.add(f.code)
                out.append(dataclasses.replace(f, expected=True))
        return out

    def resync(self) -> None:
        """After a wait the loop chose (the operator's confirmation): no channel heard yet, no
        absence of the loop's own."""
        self.last_seen.clear()
        self._unwatched.clear()
        self._prev_now = None

    @staticmethod
    def confirms_abort(f: Fault) -> bool:
        """What the rig reports after an abort command: the fail-safe it was asked for."""
        return (f.code is FaultCode.RIG_FAULT and f.rig_code == codec.RigFaultCode.ABORTED) or (
            f.code is FaultCode.VALVE_FAULT and f.bits == codec.ValveFaultBits.FORCED_FAILSAFE)

    def sent(self, cmd) -> None:
        """The VALVE_CMD of this cycle (the rules compare the valve's answer with it)."""
        self.rules.sent(cmd)

    def check(self, now: float, t_run: float, res, frames, cycle: int, controlling: bool,
              info=None, released: bool = True) -> list[Fault]:
        """The monitor's own checks (overruns, bus, frames, values, silence, valve, rig)."""
        c = self.cfg
        out: list[Fault] = []
        if self.started_at is None:
            self.started_at = now

        def fault(code, channel="", detail="", **values):
            out.append(Fault(code, t_run, channel, detail, cycle, not released, **values))

        last_seen = self.last_seen
        # Silence is what the loop watched: time it did not run itself (a host stall that froze
        # it, ~12 ms here, and often the plant with it) was judged SENSOR_SILENT as it woke
        # first. Its own absence is counted as missed cycles (the overrun budget's to judge).
        prev, self._prev_now = self._prev_now, now
        away = 0.0
        if prev is not None and now - prev > 2.0 * self._period:
            away = now - prev - self._period
            self.away_s += away
            self.away_max_s = max(self.away_max_s, away)
            for fid in last_seen:
                last_seen[fid] += away
                self._unwatched[fid] = self._unwatched.get(fid, 0.0) + away
        for m in frames:
            if not m.is_error_frame:
                last_seen[m.arbitration_id] = now
                self._unwatched[m.arbitration_id] = 0.0
        # timing while controlling, first: a stalled loop is the cause of what it then finds
        # (the valve's 20 ms command watchdog). The sample-locked loop skips no deadline when
        # the rig stalls with it: its absence counts as the cycles it did not run.
        if controlling:
            missed = max(info.skipped if info is not None else 0,
                         int(away / self._period + 0.5))
            if missed:
                self.late_in_control += missed
                if self.late_in_control > c["overrun_budget"]:
                    fault(FaultCode.OVERRUN_BUDGET, "loop",
                          f"{self.late_in_control} missed cycles (budget {c['overrun_budget']})")
        # bus state
        if res.bus_state is CtrlState.BUS_OFF:
            fault(FaultCode.BUS_OFF, "bus")
        elif res.bus_state is CtrlState.PASSIVE:
            fault(FaultCode.BUS_ERROR_PASSIVE, "bus")
        self._frame_errors(res.errors, c, fault)
        _non_finite(res.samples, fault)
        self._silence(now, fault)
        _valve_and_rig(res, fault)
        _tx_refused(res, c, fault)
        return out

    def _frame_errors(self, errors: list, c: dict, fault) -> None:
        """The poll's frame errors (counted), and the runs of repeated sensor counters."""
        for e in errors:  # (usually none)
            kind = e.kind
            self.errors[kind] = self.errors.get(kind, 0) + 1
            ch = _NAME.get(e.frame_id, f"0x{e.frame_id:03X}")
            if kind == "crc" and self.errors["crc"] > c["crc_errors_max"]:
                fault(FaultCode.SENSOR_CRC, ch, f"{self.errors['crc']} CRC errors")
            elif kind == "dlc" and e.frame_id in _NAME:
                fault(FaultCode.SENSOR_DLC, ch, e.detail)
            elif kind == "range":
                fault(FaultCode.SENSOR_RANGE, ch, e.detail)
            elif kind == "unknown_id" and self.errors["unknown_id"] > c["unknown_ids_max"]:
                fault(FaultCode.UNKNOWN_IDS, ch, f"{self.errors['unknown_id']} unknown frames")
            elif kind in ORDER_FAULTS and e.frame_id in _SENSOR_IDS:
                fault(ORDER_FAULTS[kind], ch, e.detail)
            elif kind == "counter" and e.frame_id in _SENSOR_IDS:
                if e.frame is None:  # repeated counter: stale data
                    n = self.stale_run[e.frame_id] = self.stale_run.get(e.frame_id, 0) + 1
                    if n >= c["stale_cycles"]:
                        fault(FaultCode.SENSOR_STALE, ch, f"counter repeated {n} times")
                    continue
                fault(FaultCode.SENSOR_COUNTER, ch, e.detail)
        for fid in _SENSOR_IDS:
            if fid in self.last_seen and not (errors and any(
                    e.kind == "counter" and e.frame is None and e.frame_id == fid
                    for e in errors)):
                self.stale_run[fid] = 0

    def _silence(self, now: float, fault) -> None:
        """Channels silent too long (only once heard: preflight reports never-seen channels)."""
        for fid in _SENSOR_IDS:
            last = self.last_seen.get(fid)
            if last is not None and (now - last > self.sensor_timeout_s or now - last
                                     + self._unwatched.get(fid, 0.0) > self._wall_limit_s):
                fault(FaultCode.SENSOR_SILENT, _NAME[fid],
                      f"no frame for {1e3 * (now - last):.1f} ms" + self._besides(fid))
        fid = codec.ID_VALVE_STATUS
        last = self.last_seen.get(fid)
        if last is not None and now - last > self.valve_timeout_s:
            fault(FaultCode.VALVE_SILENT, "VALVE_STATUS",
                  f"no status for {1e3 * (now - last):.0f} ms" + self._besides(fid))

    def _besides(self, fid: int) -> str:
        away = self._unwatched.get(fid, 0.0)
        return (f" while the loop watched, {1e3 * away:.1f} ms more while it did not run itself "
                f"(the 7-bit sample counter spans {1e3 * self._wall_limit_s:.0f} ms)") if away else ""


def _non_finite(samples, fault) -> None:
    """A calibrated sensor value that is not finite (one fault per poll)."""
    isfinite = math.isfinite
    for s in samples:
        # the sum is finite when every value is (the per-value test only for the rare
        # other case: a sum of huge finite values may overflow)
        if not isfinite(s.acc_mq + s.acc_ms + s.acc_mns + s.force + s.stroke) and not all(
                isfinite(v) for v in (s.acc_mq, s.acc_ms, s.acc_mns, s.force, s.stroke)):
            fault(FaultCode.SENSOR_RANGE, "sensors", "non-finite calibrated value")
            break


def _valve_and_rig(res, fault) -> None:
    """The faults the valve's and the rig's latest status report themselves."""
    vs = res.valve_status
    if vs is not None and (vs.faults or vs.watchdog):
        names = [b.name.lower().replace("_", " ") for b in codec.ValveFaultBits if b & vs.faults]
        fault(FaultCode.VALVE_FAULT, "VALVE_STATUS",
              f"fault bits 0x{vs.faults:02X}" + (f" ({', '.join(names)})" if names else "")
              + (", watchdog tripped" if vs.watchdog else ""),
              bits=int(vs.faults | (codec.ValveFaultBits.WATCHDOG if vs.watchdog else 0)))
    rs = res.rig_status
    if rs is not None and (rs.state in _RIG_FAULT_STATES or rs.estop):
        fault(FaultCode.RIG_FAULT, "RIG_STATUS",
              f"rig state {rs.state}, fault code {rs.fault_code}", rig_code=rs.fault_code)


def _tx_refused(res, c: dict, fault) -> None:
    """VALVE_CMD refused by a full transmit queue (ENOBUFS, after retrying to each cycle's
    deadline: drivers/tx_retry.py) in more consecutive cycles than `tx_refusals_max`."""
    if res.tx_refused_run > c["tx_refusals_max"]:
        fault(FaultCode.TX_REFUSED, "VALVE_CMD",
              f"{res.tx_refused_run} in a row (max {c['tx_refusals_max']})")
