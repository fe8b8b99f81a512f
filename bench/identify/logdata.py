"""A bench-run log as identification data: the sensor samples after release and the valve command
in force over each sample period, from the log alone.

Only what a real rig's log holds is read: `/sensors` (calibrated samples, t = 0 at release), the
tare event's readings of the hanging rig (`rest`), the VALVE_CMD frames sent (`/can/tx`, decoded
as the valve decoded them; without raw frames the `/controller` commands while the valve was
enabled), `/state` and `/events` (faults), and the run metadata (drop height, rate, actuator).
The plant's truth is never read, so a log of the real rig is read the same way.

Channels are returned tared, in the model's terms: accelerometers as kinematic accelerations
(reading minus its rest reading, which is g + bias), force and stroke minus their rest readings
(0 on the hanging rig at top-out).
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field

import numpy as np

from bench.mcap_read import read_log
from drivers import codec
from sim_plant.valve import FAILSAFE, ActuatorCommand

CHANNELS = ("acc_mq", "acc_ms", "acc_mns", "force", "stroke")
_TOPICS = {"/sensors", "/controller", "/can/tx", "/state", "/events"}
_METADATA = {"run": ("drop_height_m", "sample_rate_hz")}  # (mcap_read.check_metadata)
_LAW_STATES = ("RELEASED", "IMPACT/CONTROL")  # the loop sends the law's command only then


class IdentifyError(ValueError):
    """Data that cannot be identified from: one line naming the file and what is missing."""


@dataclass
class DropLog:
    path: str
    drop_height: float
    rate_hz: float          # sample rate: sample k is at t = k / rate_hz after release
    actuator: str           # "semi-active" | "active" (what the valve commands drove)
    controller: str
    t: np.ndarray           # (n,) sample times, 0 .. (n-1)/rate
    channels: dict          # name -> (n,) tared values, NaN where a sample is missing
    commands: list          # n ActuatorCommand: in force from sample k to sample k + 1
    rest: dict              # readings of the hanging rig (tare)
    faults: list = field(default_factory=list)  # "CODE (channel) at t=..." of the run
    truncated: bool = False
    plant_model: str = ""   # the simulated plant's model, when the log says (information only)
    # sample -> the valve command acting, when the log knows it (lockstep: its plant's
    # command_delay_s); None: a real-time drop, where it is the loop's and the bus's own time
    command_delay_s: float | None = None

    @property
    def n(self) -> int:
        return int(self.t.size)

    @property
    def duration(self) -> float:
        return (self.n - 1) / self.rate_hz

    @property
    def commanded(self) -> bool:
        """Any valve command enabled (else the drop was passive throughout: none to replay)."""
        return any(c.enable for c in self.commands)

    def valve_open(self, deadband_mA: float) -> np.ndarray:
        """Per sample: the command leaves the passive damper alone (fail-safe, a current within
        the valve's dead band, or no active force)."""
        if self.actuator == "active":
            return np.array([not c.enable or c.force_N == 0.0 for c in self.commands], bool)
        return np.array([not c.enable or c.current_mA <= deadband_mA for c in self.commands],
                        bool)


def _num(d: dict, key: str, where: str) -> float:
    try:
        v = float(d[key])
    except (KeyError, TypeError, ValueError):
        raise IdentifyError(f"{where}: missing or bad {key!r}") from None
    if not math.isfinite(v):
        raise IdentifyError(f"{where}: {key} is not finite")
    return v


def load_drop_log(path: str, frames: bool = True, allow_faults: bool = False) -> DropLog:
    """Read one bench-run log for identification; IdentifyError / LogError (one line) if it
    cannot serve (a run that faulted, unless allow_faults). frames=False: the commands from
    `/controller` even when frames were logged."""
    data = read_log(path, topics=_TOPICS, require=_METADATA)
    where = data.path
    faults = _faults(data)
    if faults and not allow_faults:
        raise IdentifyError(f"{where}: the run faulted ({faults[0]}"
                            f"{' and more' if len(faults) > 1 else ''}): a drop with faults is "
                            "not identification data")
    run = data.metadata["run"]
    h = _num(run, "drop_height_m", f"{where}: run metadata")
    fs = _num(run, "sample_rate_hz", f"{where}: run metadata")
    actuator = run.get("actuator", "")
    if actuator not in ("semi-active", "active"):
        raise IdentifyError(f"{where}: run metadata: unknown actuator {actuator!r}")
    rest = _rest(data, where)
    t, ch, cyc = _samples(data, where, fs, rest)
    cmds = _commands(data, cyc, where, actuator, frames)
    plant_model, delay = "", None
    cfg = data.metadata.get("config", {}).get("json")
    if cfg:
        try:
            plant = json.loads(cfg).get("plant") or {}
            plant_model = str(plant.get("model", ""))
            if run.get("lockstep") == "true":
                delay = float(plant.get("command_delay_s") or 0.0)
        except (ValueError, AttributeError, TypeError):
            plant_model = ""
    if delay is not None and not 0.0 <= delay < 1.0 / fs:
        raise IdentifyError(f"{where}: its plant's command_delay_s ({delay:g} s) is not under "
                            f"one sample period ({1e3 / fs:g} ms): the replay does not model it")
    return DropLog(where, h, fs, actuator, str(run.get("controller", "")), t, ch, cmds, rest,
                   faults, data.truncated, plant_model, delay)


def _rest(data, where: str) -> dict:
    rest = data.rest()
    if rest is None:
        raise IdentifyError(f"{where}: no tare event (the rig's readings at rest): the run "
                            "never reached release")
    return {k: _num(rest, k, f"{where}: tare event") for k in CHANNELS}


def _samples(data, where: str, fs: float, rest: dict):
    recs = [s for s in data.topic("/sensors") if isinstance(s.get("t"), (int, float))
            and s["t"] >= 0.0]
    if len(recs) < 2:
        raise IdentifyError(f"{where}: no sensor samples after release")
    idx = np.array([round(float(s["t"]) * fs) for s in recs], int)
    if np.any(np.abs(idx / fs - np.array([s["t"] for s in recs], float)) > 0.25 / fs):
        raise IdentifyError(f"{where}: /sensors times are not on the {fs:g} Hz sample grid")
    n = int(idx.max()) + 1
    ch = {k: np.full(n, np.nan) for k in CHANNELS}
    cyc = np.full(n, -1, int)
    for i, s in zip(idx, recs):
        if s.get("valid") is False:
            continue
        try:
            vals = [float(s[k]) for k in CHANNELS]
        except (KeyError, TypeError, ValueError):
            raise IdentifyError(f"{where}: /sensors sample at t={s['t']:g} s without a number "
                                "field") from None
        if not all(map(math.isfinite, vals)):
            continue
        for k, v in zip(CHANNELS, vals):
            ch[k][i] = v - rest[k]
        c = s.get("cycle")
        cyc[i] = int(c) if isinstance(c, (int, float)) and not isinstance(c, bool) else -1
    missing = int(np.isnan(ch["acc_mq"]).sum())
    if missing > 0.05 * n:
        raise IdentifyError(f"{where}: {missing} of {n} samples after release missing or "
                            "invalid")
    return np.arange(n) / fs, ch, cyc


def _frame_command(data_hex: str, actuator: str) -> ActuatorCommand | None:
    """A VALVE_CMD frame as the valve (sim_plant.node) applies it; None if it does not decode."""
    try:
        f = codec.decode(codec.ID_VALVE_CMD, bytes.fromhex(data_hex))
    except (ValueError, TypeError):
        return None
    if not isinstance(f, codec.ValveCommandFrame):
        f = getattr(f, "frame", None)  # a counter gap: the frame itself is still good
        if not isinstance(f, codec.ValveCommandFrame):
            return None
    if f.mode == 0 or not f.enable:
        return FAILSAFE
    if f.mode == 1:
        return ActuatorCommand(current_mA=f.current_mA, enable=True)
    if actuator == "active":
        return ActuatorCommand(force_N=f.force_N, enable=True)
    return FAILSAFE  # (the valve refuses an active force: fail-safe)


def _commands(data, cyc: np.ndarray, where: str, actuator: str, frames: bool = True) -> list:
    """The command in force after each sample: the last VALVE_CMD sent in the cycle that
    received the sample (the loop answers each sample in its cycle)."""
    tx = data.topic("/can/tx") if frames else []
    by_cycle: dict[int, ActuatorCommand] = {}
    for rec in tx:
        c = rec.get("cycle")
        for fr in rec.get("frames") or []:
            if isinstance(fr, dict) and fr.get("id") == codec.ID_VALVE_CMD:
                cmd = _frame_command(str(fr.get("data", "")), actuator)
                if cmd is not None and isinstance(c, int):
                    by_cycle[c] = cmd
    if not by_cycle:  # no raw frames logged: the law's commands while it drove the valve
        for rec in data.topic("/controller"):
            c = rec.get("cycle")
            if not isinstance(c, int):
                continue
            on = bool(rec.get("enable")) and rec.get("state") in _LAW_STATES
            try:
                cur, force = float(rec.get("current_mA", 0.0)), float(rec.get("force_N", 0.0))
            except (TypeError, ValueError):
                raise IdentifyError(f"{where}: /controller record at cycle {c} without a "
                                    "number field") from None
            if not on or not (math.isfinite(cur) and math.isfinite(force)):
                by_cycle[c] = FAILSAFE
            elif actuator == "active":
                by_cycle[c] = ActuatorCommand(force_N=force, enable=True)
            else:
                by_cycle[c] = ActuatorCommand(current_mA=cur, enable=True)
    if not by_cycle:
        raise IdentifyError(f"{where}: no valve commands logged (neither VALVE_CMD frames nor "
                            "/controller records)")
    out, last = [], FAILSAFE
    cl = cyc.tolist()
    for i, c in enumerate(cl):
        # several samples in one cycle (real time): the cycle's command reached the valve
        # after the last of them; the earlier ones ran under the previous command
        if i + 1 == len(cl) or cl[i + 1] != c:
            last = by_cycle.get(c, last)
        out.append(last)
    return out


def _faults(data) -> list:
    out = []
    for e in data.events("fault"):
        t = e.get("t")
        at = f" at t={t:.3f} s" if isinstance(t, (int, float)) else ""
        ch = f" ({e['channel']})" if e.get("channel") else ""
        out.append(f"{e.get('code') or 'fault'}{ch}{at}")
    if not out and any(s.get("to") == "FAULT" for s in data.topic("/state")):
        out.append("FAULT state")
    return out
