"""Offline replay of a bench-run log: the logged received frames through the same decode and
control path as the loop (bench.pipeline), in the same order, at the same cycles.

Same controller and config: every command the stack computed must come out bit for bit equal,
and every VALVE_CMD frame the loop sent while the law drove the valve must carry the replayed
command. Another controller: the commands it would have sent on these sensor data
(counterfactual: the rig did not respond to them).
"""
from __future__ import annotations

import json
import math
import os
import tempfile
from dataclasses import dataclass, field
from functools import cached_property

import can
import numpy as np

from drivers import codec
from drivers.calibration import Calibration, from_mapping
from drivers.rig_io import RigIO
from sim_plant.rig import load_rig

from .mcap_read import RUN_METADATA, LogData, LogError, read_log
from .offline import rig_stack
from .pipeline import Pipeline, ListBus, tare_count
from .run import frame_metrics

_CMD_FIELDS = ("current_mA", "force_N", "enable", "mode", "target_force_N", "reachable")
_LAW_STATES = ("RELEASED", "IMPACT/CONTROL")


@dataclass
class LoggedRun:
    path: str
    data: LogData
    run: dict
    config: dict
    rig: object
    calibration: Calibration | None
    rest: dict | None
    events: list
    metrics: dict
    traces: dict = field(default_factory=dict)
    # the controller config in effect for the run (its `controller` metadata); a log from before
    # that record holds only the section as configured, over today's defaults.yaml
    controller_config: dict = field(default_factory=dict)
    controller_config_logged: bool = True

    @property
    def truncated(self) -> bool:
        return self.data.truncated

    @property
    def ended(self) -> bool:
        """The run got to its end (its `end` event): not cut short by a crash or a kill."""
        return bool(self.data.events("end"))

    @cached_property
    def faults(self) -> list[dict]:
        """The run's fault events (code, channel, message, t, cycle), first first."""
        return [{k: e.get(k) for k in ("code", "channel", "message", "t", "cycle")}
                for e in self.data.events("fault")]

    @property
    def fault_before_first_peak(self) -> dict | None:
        """The first fault before the first peak's window ended (the valve fail-safe from
        there: the first peak is not the law's; a run to compare others with is not one), or
        None."""
        from .run.metrics import fault_in_first_peak
        ti = self.metrics.get("impact_time_s")
        return next((f for f in self.faults if f.get("t") is not None
                     and fault_in_first_peak(f["t"], ti, self.rig.f_q)), None)

    @property
    def outcome(self) -> str:
        """As bench-run's: "ok" or "fault"; "not ended" for a run cut short (a crash, a kill)."""
        return "fault" if self.faults else "ok" if self.ended else "not ended"


def load_run(path: str) -> LoggedRun:
    """Read a bench-run log: metadata, events, sensor traces and the drop metrics."""
    # every record and key a replay needs is there (mcap_read.check_metadata: one line if not,
    # and a log cut before its metadata said so)
    data = read_log(path, require=RUN_METADATA)
    where = data.path
    meta = data.metadata
    run = meta["run"]
    try:
        config = json.loads(meta["config"]["json"])
        logged = "json" in meta.get("controller", {})
        controller = json.loads(meta["controller"]["json"]) if logged else \
            (config.get("controller") or {})
        if not isinstance(controller, dict):
            raise ValueError("controller config is not a mapping")
        cal_map = json.loads(meta["calibration"]["json"])
        h = float(run["drop_height_m"])
        float(run["sample_rate_hz"])
    except (TypeError, ValueError) as e:
        raise LogError(f"{where}: bad run metadata: {e}") from None
    rig_meta = meta["rig"]
    rig = _load_logged_rig(rig_meta, where)
    try:
        cal = from_mapping(cal_map, f"{where}: calibration")
    except ValueError as e:
        raise LogError(f"{where}: {str(e).splitlines()[0]}") from None
    events = data.topic("/events")
    rest = data.rest()
    sensors = data.topic("/sensors")
    ctl = data.topic("/controller")
    try:
        tr = {k: np.array([float(s[k]) for s in sensors], float)
              for k in ("t", "acc_mq", "acc_ms", "acc_mns", "force", "stroke")}
        tr["current"] = np.array([float(c["current_mA"]) for c in ctl], float)
        if len(tr["current"]) != len(tr["t"]):
            tr["current"] = np.resize(tr["current"], len(tr["t"])) if len(tr["current"]) else \
                np.zeros(len(tr["t"]))
    except (KeyError, TypeError, ValueError) as e:
        raise LogError(f"{where}: /sensors or /controller record without a number field: "
                       f"{e}") from None
    sel = tr["t"] >= 0.0
    from sim_plant.metrics import drop_metrics
    if rest is not None and sel.sum() >= 2:
        first = next((e for e in data.events("fault") if isinstance(e.get("t"), (int, float))),
                     {})
        metrics = frame_metrics(tr["t"][sel], tr["acc_mq"][sel], tr["acc_mns"][sel],
                                tr["stroke"][sel], tr["force"][sel], rest, rig.f_q, h, rig.g,
                                fault_t=first.get("t"), fault_channel=first.get("channel", ""))
    else:
        metrics = drop_metrics(np.zeros(0), np.zeros(0), np.zeros(0), f_q=rig.f_q, h=h)
    return LoggedRun(where, data, run, config, rig, None if cal.is_identity else cal, rest,
                     events, metrics, tr, controller, logged)


def _load_logged_rig(rig_meta: dict, where: str):
    text = rig_meta.get("yaml", "")
    src = rig_meta.get("source", "")
    try:
        if src and os.path.exists(src) and open(src).read() == text:
            return load_rig(src)
        if not text:
            return load_rig(None)
        # the logged rig text, loaded from next to its original file when possible (tables)
        d = os.path.dirname(src) if src and os.path.isdir(os.path.dirname(src)) else None
        with tempfile.NamedTemporaryFile("w", suffix=".yaml", dir=d, delete=False) as f:
            f.write(text)
            tmp = f.name
        try:
            return load_rig(tmp)
        finally:
            os.unlink(tmp)
    except ValueError as e:
        raise LogError(f"{where}: logged rig: {str(e).splitlines()[0]}") from None
    except OSError as e:
        raise LogError(f"{where}: logged rig: {e}") from None


def _frames(rec: dict, where: str) -> list:
    out = []
    try:
        for f in rec["frames"]:
            data = bytes.fromhex(f["data"])
            if len(data) > 64:
                raise ValueError("frame longer than 64 bytes")
            out.append(can.Message(timestamp=float(f["ts"]), arbitration_id=int(f["id"]),
                                   data=data, is_extended_id=False, check=False))
    except (KeyError, TypeError, ValueError) as e:
        raise LogError(f"{where}: /can/rx cycle {rec.get('cycle')}: bad frame record: "
                       f"{e}") from None
    return out


@dataclass
class ReplayResult:
    controller: str
    same: bool
    steps: list  # (cycle, Measurement, replayed Command, logged dict or None)
    compared: int = 0
    mismatches: int = 0
    first_mismatch: dict | None = None
    frames_compared: int = 0
    frame_mismatches: int = 0
    first_frame_mismatch: dict | None = None
    cycles: int = 0
    truncated: bool = False

    @property
    def bit_exact(self) -> bool:
        return self.same and self.mismatches == 0 and self.frame_mismatches == 0 \
            and self.compared > 0


def replay(lr: LoggedRun, controller: str | None = None) -> ReplayResult:
    run = lr.run
    logged_ctl = run["controller"]
    name = controller or logged_ctl
    same = name == logged_ctl
    fs = float(run["sample_rate_hz"])
    h = float(run["drop_height_m"])
    where = lr.path
    stack = _stack(lr, name)
    tare_n = tare_count(lr.config["preflight"]["window_s"], fs)
    bus = ListBus()
    io = RigIO(bus, calibration=lr.calibration)
    pipe = Pipeline(stack, fs, (h,) * 3, tare_n=tare_n)
    ix = _index(lr)
    resync = ix.resync
    res = ReplayResult(name, same, [], truncated=lr.truncated)
    enc = codec.Encoder()
    for k in ix.cycles:
        if any(r < k for r in resync):
            io.decoder.reset_counters()
            resync = {r for r in resync if r >= k}
        steps = _steps_of_cycle(pipe, io, bus, ix, k, where)
        logged = ix.ctl.get(k, [])
        for i, s in enumerate(steps):
            lg = logged[i] if i < len(logged) else None
            res.steps.append((k, s.m, s.cmd, lg))
            if same and lg is not None:
                _compare_command(res, k, s, lg)
        if same and len(logged) > len(steps):
            _mismatch(res, {"cycle": k, "field": "steps", "replayed": len(steps),
                            "logged": len(logged)})
        if same and k in ix.tx and ix.law_drives_valve(k):
            _compare_valve_frame(res, k, _frames(ix.tx[k], where), pipe.last_cmd, enc)
        res.cycles += 1
    return res


def _stack(lr: LoggedRun, name: str):
    """The control stack `name` on the logged rig, actuator and controller config."""
    try:
        return rig_stack(name, lr.run["actuator"], lr.rig, lr.controller_config)
    except ValueError as e:
        raise LogError(f"{lr.path}: cannot build controller {name!r}: "
                       f"{str(e).splitlines()[0]}") from None


@dataclass
class _Index:
    """The log's records by loop cycle, and the cycles of its tare, release, resyncs and state
    transitions."""
    rx: dict
    tx: dict
    ctl: dict  # cycle -> the /controller records of that cycle, in order
    tare_cycle: int | None
    release_cycle: int | None
    resync: set
    state_at: list  # (cycle, state) transitions
    faulted_from: int | None

    @property
    def cycles(self) -> list:
        return sorted(set(self.rx) | set(self.tx) | set(self.ctl))

    def law_drives_valve(self, k: int) -> bool:
        """The law drove the valve in cycle k (released or controlling, no fault yet)."""
        return _state_at(self.state_at, k) in _LAW_STATES and (self.faulted_from is None
                                                               or k < self.faulted_from)


def _index(lr: LoggedRun) -> _Index:
    """The log's records by cycle (topics read in a fixed order: the same record without a
    cycle is always the one refused)."""
    d, where = lr.data, lr.path
    rx = {_cycle(rec, where): rec for rec in d.topic("/can/rx")}
    tx = {_cycle(rec, where): rec for rec in d.topic("/can/tx")}
    ctl: dict[int, list] = {}
    for rec in d.topic("/controller"):
        ctl.setdefault(_cycle(rec, where), []).append(rec)
    tare_cycle = release_cycle = None
    resync = set()
    for e in lr.events:
        if e.get("kind") == "tare":
            tare_cycle = _cycle(e, where)
        elif e.get("kind") == "resync":
            resync.add(_cycle(e, where))
    state_at = []
    for s in d.topic("/state"):
        state_at.append((_cycle(s, where), s.get("to")))
        if s.get("to") == "RELEASED":
            release_cycle = _cycle(s, where)
    faulted_from = min((c for c, st in state_at if st == "FAULT"), default=None)
    return _Index(rx, tx, ctl, tare_cycle, release_cycle, resync, state_at, faulted_from)


def _steps_of_cycle(pipe: Pipeline, io: RigIO, bus: ListBus, ix: _Index, k: int,
                    where: str) -> list:
    """Cycle k's received frames through decode and the pipeline, with the tare and the release
    where the loop did them -> the steps of the law."""
    frames = _frames(ix.rx[k], where) if k in ix.rx else []
    bus.frames.extend(frames)
    pr = io.poll()
    steps = pipe.observe(pr.samples, frames)
    if k == ix.tare_cycle:
        pipe.tare()
    if k == ix.release_cycle:
        st = pipe.release()
        if st is not None:
            steps.append(st)
    return steps


def _same_value(a, b) -> bool:
    """A replayed command field against its logged value (JSON: NaN was logged as null)."""
    if isinstance(a, bool) or isinstance(b, bool):
        return a is b or a == b and isinstance(b, bool)
    return isinstance(b, (int, float)) and float(a) == float(b) or \
        (isinstance(a, float) and math.isnan(a) and b is None)


def _compare_command(res: ReplayResult, k: int, s, lg: dict) -> None:
    """One replayed step against its logged /controller record: the first differing field."""
    res.compared += 1
    for f in _CMD_FIELDS:
        a, b = getattr(s.cmd, f), lg.get(f)
        if not _same_value(a, b):
            _mismatch(res, {"cycle": k, "t": s.m.t, "field": f, "replayed": a, "logged": b})
            break


def _mismatch(res: ReplayResult, what: dict) -> None:
    res.mismatches += 1
    if res.first_mismatch is None:
        res.first_mismatch = what


def _compare_valve_frame(res: ReplayResult, k: int, tx_frames: list, want, enc) -> None:
    """The last VALVE_CMD the loop sent in cycle k against the replayed command `want`, both
    through the codec (the frame's resolution)."""
    sent = [m for m in tx_frames if m.arbitration_id == codec.ID_VALVE_CMD]
    if not sent:
        return
    got = codec.decode(codec.ID_VALVE_CMD, bytes(sent[-1].data))
    _, data = enc.encode(codec.ValveCommandFrame(want.current_mA, want.enable, want.mode,
                                                 want.force_N, 0))
    exp = codec.decode(codec.ID_VALVE_CMD, data)
    res.frames_compared += 1
    if type(got) is codec.FrameError or type(exp) is codec.FrameError or \
            (got.current_mA, got.enable, got.mode, got.force_N) != \
            (exp.current_mA, exp.enable, exp.mode, exp.force_N):
        res.frame_mismatches += 1
        if res.first_frame_mismatch is None:
            res.first_frame_mismatch = {"cycle": k, "logged_frame": bytes(sent[-1].data).hex(),
                                        "replayed_current_mA": want.current_mA}


def _cycle(rec: dict, where: str) -> int:
    """A record's loop cycle; a log whose records have none is refused (one line), not a crash."""
    c = rec.get("cycle") if isinstance(rec, dict) else None
    if isinstance(c, bool) or not isinstance(c, (int, float)) or c != c or abs(c) > 1e15:
        raise LogError(f"{where}: record without an integer cycle: {str(rec)[:80]}")
    return int(c)


def _state_at(transitions, k) -> str:
    st = "IDLE"
    for c, s in transitions:
        if c <= k:
            st = s
        else:
            break
    return st
