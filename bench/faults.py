"""Fault injection from the bench config, and the detection rules the health monitor lacks.

Config (`faults.inject`, a list of `NAME[:ARG][@t=T]`, T in s after release):

    faults:
      inject: ["crc:fs@t=0.3", "bus-off@t=0.35"]

Names of `sim_plant.faults.CATALOGUE` are plant-side (installed on the in-process plant node, or
passed as `--fault` to the sim-plant process; they need `plant:`); names of
`drivers.faultbus.CATALOGUE` are loop-side (the loop's bus is wrapped in a `FaultBus`, which also
works on the real rig). The run's detection is `bench.monitor.Monitor.supervise`: its own checks
plus the rules here (`FaultRules`), and at the end of the preflight window `preflight_fault` and
`rest_fault` here; the reaction (latched FAULT, fail-safe, abort, message,
event) is the run's (bench/run/drop.py, bench/run/cycle.py).
"""
from __future__ import annotations

import collections
from dataclasses import dataclass, field

import numpy as np

from drivers import codec, faultbus
from drivers.canerr import CtrlState
from sim_plant import faults as plant_faults
from sim_plant.faults import parse_fault

from .state import Fault, FaultCode

# SENSOR_FS.Clipped (the DBC's VAL_ table): bit -> channel name
_CLIPPED = {int(b): b.name.lower() for b in codec.ClippedBits}


def side_of(name: str) -> str | None:
    if name in plant_faults.CATALOGUE:
        return "plant"
    if name in faultbus.CATALOGUE:
        return "bus"
    return None


def all_names() -> list[str]:
    return sorted(plant_faults.CATALOGUE) + sorted(faultbus.CATALOGUE)


def parse_spec(spec, where: str = "faults.inject") -> tuple[str, float | None, str | None]:
    """`NAME[:ARG][@t=T]` -> (name, t, arg); ValueError with one line naming `where`."""
    if not isinstance(spec, str):
        raise ValueError(f"{where}: expected a string NAME[:ARG][@t=T], got {spec!r}")
    try:
        name, t_at, arg = parse_fault(spec)
    except ValueError as e:
        raise ValueError(f"{where}: {e}") from None
    side = side_of(name)
    try:
        if side == "plant":
            plant_faults.check_arg(name, arg)
            if t_at is not None and t_at < 0:
                raise ValueError(f"@t={t_at!r}: must be >= 0")
        elif side == "bus":
            faultbus.check_fault(name, arg, t_at)
        else:
            raise ValueError(f"unknown fault {name!r} (available: {', '.join(all_names())})")
    except ValueError as e:
        raise ValueError(f"{where}: {spec}: {e}") from None
    return name, t_at, arg


@dataclass
class Injection:
    plant: list = field(default_factory=list)  # [(name, t, arg, spec text)]
    bus: list = field(default_factory=list)

    @classmethod
    def from_specs(cls, specs, where: str = "faults.inject") -> "Injection":
        inj = cls()
        for i, spec in enumerate(specs or []):
            name, t_at, arg = parse_spec(spec, f"{where}[{i}]")
            (inj.plant if side_of(name) == "plant" else inj.bus).append((name, t_at, arg, spec))
        return inj

    def __bool__(self) -> bool:
        return bool(self.plant or self.bus)

    def install_plant(self, node) -> None:
        for name, t_at, arg, _ in self.plant:
            plant_faults.install(node, name, t_at, arg)

    def plant_args(self) -> list[str]:
        """`--fault` arguments for a sim-plant process."""
        out = []
        for *_, spec in self.plant:
            out += ["--fault", spec]
        return out

    def wrap_bus(self, bus, rate_hz: float):
        if not self.bus:
            return bus
        return faultbus.FaultBus(bus, [(n, t, a) for n, t, a, _ in self.bus], rate_hz)


class FaultRules:
    """Detection rules the bench.monitor.Monitor lacks, run after it every cycle:
    - samples the sender flagged (`check_samples`);
    - the valve not following its commands (after release): VALVE_STATUS reports a current (or
      an enable) outside what the loop sent over the last `window` cycles, by more than
      `tol_mA` + `tol_rel`, in `frames` status frames in a row -> VALVE_FAULT."""

    def __init__(self, window: int = 10, tol_mA: float = 5.0, tol_rel: float = 0.1,
                 frames: int = 3, degraded_lvdt: bool = False, on_degraded=None):
        self.window, self.tol_mA, self.tol_rel, self.frames = window, tol_mA, tol_rel, frames
        # the LVDT alone flagged: no fault when the run may go on degraded (bench/degraded.py);
        # on_degraded(message) once, when it starts
        self.degraded_lvdt, self.on_degraded = degraded_lvdt, on_degraded
        # the last `window` commands sent (oldest first)
        self.sent_log: collections.deque = collections.deque(maxlen=window)
        self.misses = 0

    def sent(self, cmd) -> None:
        """The VALVE_CMD of this cycle (the valve's answer comes in a later VALVE_STATUS)."""
        self.sent_log.append((bool(cmd.enable), float(cmd.current_mA)))

    def check(self, res, t_run: float, cycle: int, released: bool) -> list[Fault]:
        out = check_samples(res, t_run, cycle, released, self.degraded_lvdt and released)
        if self.degraded_lvdt and self.on_degraded and released and _stroke_only(res):
            self.on_degraded(f"LVDT flagged invalid at t={t_run:+.3f} s after release: "
                             "degraded mode, the law goes on without the stroke")
            self.on_degraded = None
        vs = res.valve_status
        if vs is None or not released or len(self.sent_log) < self.window:
            return out
        if not all(en for en, _ in self.sent_log) or vs.watchdog or vs.faults:
            self.misses = 0  # not driving it, or the valve says why itself (Monitor)
            return out
        cur = [i for _, i in self.sent_log]
        lo, hi = min(cur), max(cur)
        tol = self.tol_mA + self.tol_rel * hi
        if not vs.enable or not lo - tol <= vs.current_mA <= hi + tol:
            self.misses += 1
            if self.misses >= self.frames:
                out.append(Fault(FaultCode.VALVE_FAULT, t_run, "VALVE_STATUS",
                                 f"valve not following: reports {vs.current_mA:.1f} mA "
                                 f"{'enabled' if vs.enable else 'disabled'}, commanded "
                                 f"{lo:.1f}..{hi:.1f} mA", cycle, not released))
        else:
            self.misses = 0
        return out


def _stroke_only(res) -> bool:
    return any(s.clipped == _STROKE_BIT for s in res.samples)


_STROKE_BIT = int(codec.ClippedBits.STROKE)


def check_samples(res, t_run: float, cycle: int, released: bool,
                  degraded_lvdt: bool = False) -> list[Fault]:
    """Samples the sender flagged (SENSOR_FS.Clipped: a channel out of its range, or NaN sent as
    0): the value on the wire is not the measurement, whatever it looks like. `degraded_lvdt`:
    the stroke alone flagged is not a fault (the law goes on without it)."""
    out = []
    for s in res.samples:
        if s.clipped and not (degraded_lvdt and s.clipped == _STROKE_BIT):
            chans = [c for b, c in _CLIPPED.items() if s.clipped & b]
            out.append(Fault(FaultCode.SENSOR_RANGE, t_run, ",".join(chans) or "sensors",
                             f"sample {s.index} flagged clipped or not a number by the sender",
                             cycle, not released))
            break
    return out


# the preflight's bad frames: the fault code for the most frequent kind
_ERROR_CODES = {"crc": FaultCode.SENSOR_CRC, "counter": FaultCode.SENSOR_COUNTER,
                "dlc": FaultCode.SENSOR_DLC, "range": FaultCode.SENSOR_RANGE,
                "unknown_id": FaultCode.UNKNOWN_IDS}


def preflight_fault(counts, pf: dict, fs: float, window: float, semi_active: bool, bus_state,
                    rs) -> tuple | None:
    """The preflight window's verdict on what it heard: (code, channel, detail) of the first
    check that fails, or None. `counts`: samples_pre, vs_count, errors_pre, error_kinds,
    echo_ok, echo_seen (bench.run.progress.Progress); `pf` the `preflight:` config; `rs` the
    latest RIG_STATUS."""
    need = pf["min_rate_fraction"] * window
    if bus_state is not CtrlState.ACTIVE:
        return FaultCode.BUS_ERROR_PASSIVE, "bus", f"bus {bus_state.value}"
    if counts.samples_pre < need * fs:
        return (FaultCode.SENSOR_RATE, "sensors",
                f"{counts.samples_pre} samples in {window:.2f} s, expected {fs * window:.0f}")
    vs_period = (codec.LAYOUT["VALVE_STATUS"].cycle_time_ms or 10) * 1e-3
    if counts.vs_count < need / vs_period * 0.5:
        return (FaultCode.VALVE_SILENT, "VALVE_STATUS",
                f"{counts.vs_count} status frames in {window:.2f} s")
    if counts.errors_pre:
        # any bad frame refuses the drop; the code names the most frequent kind
        kinds = counts.error_kinds
        kind = max(kinds, key=kinds.get)
        return (_ERROR_CODES.get(kind, FaultCode.SENSOR_CRC), "sensors",
                f"{counts.errors_pre} bad frames during preflight ({kinds})")
    if semi_active and not counts.echo_ok:
        seen = counts.echo_seen
        return (FaultCode.VALVE_ECHO, "VALVE_STATUS",
                f"sent {pf['valve_test_mA']:g} mA, valve reports "
                f"{seen if seen is not None else 'nothing'}")
    if rs is None or rs.state != codec.RigState.HELD or rs.estop or not rs.interlock_ok:
        return (FaultCode.RIG_NOT_READY, "RIG_STATUS", "no rig status" if rs is None else
                f"state {rs.state}, estop {rs.estop}, interlock {rs.interlock_ok}")
    return None


def rest_fault(pre: list, pf: dict, g: float) -> tuple | None:
    """The samples of the hanging rig: present, tare within limits, stroke at top-out;
    (code, channel, detail) of the first check that fails, or None."""
    if not pre:
        return FaultCode.SENSOR_SILENT, "sensors", "no sample at rest"
    for name in ("acc_mq", "acc_ms", "acc_mns"):
        mean = float(np.mean([getattr(s, name) for s in pre]))
        if abs(mean - g) > pf["tare_tol_mps2"]:
            return (FaultCode.TARE, name, f"reads {mean:.3f} m/s^2 at rest, expected "
                    f"{g:.3f} +/- {pf['tare_tol_mps2']:g}")
    fmean = float(np.mean([s.force for s in pre]))
    if abs(fmean) > pf["tare_force_tol_N"]:
        return FaultCode.TARE, "force", f"reads {fmean:.1f} N at rest"
    smean = float(np.mean([s.stroke for s in pre]))
    if abs(smean) > pf["top_out_max_m"]:
        return (FaultCode.NOT_TOP_OUT, "stroke", f"reads {smean * 1e3:.2f} mm, top-out within "
                f"{pf['top_out_max_m'] * 1e3:g} mm")
    return None


def check_dbc(path: str, where: str) -> None:
    """The DBC the config names (the rig's, e.g. from its firmware) must describe the same frames
    as drivers/dropbench.dbc, from which the codec is generated; ValueError naming the first
    difference otherwise."""
    try:
        theirs = codec.load_layout(path)
    except FileNotFoundError:
        raise ValueError(f"{where}: {path}: no such DBC file") from None
    except OSError as e:
        raise ValueError(f"{where}: {path}: cannot read: {e.strerror or e}") from None
    except Exception as e:  # cantools raises its own parse errors
        raise ValueError(f"{where}: {path}: not a usable DBC: {str(e).splitlines()[0]}") \
            from None
    ours = codec.LAYOUT
    ref = "drivers/dropbench.dbc"
    for name in sorted(set(ours) | set(theirs)):
        if name not in theirs or name not in ours:
            raise ValueError(f"{where}: {path}: frame {name} "
                             f"{'missing' if name not in theirs else 'unknown'} "
                             f"(the codec uses {ref})")
        a, b = ours[name], theirs[name]
        for attr in ("frame_id", "length", "data_id", "cycle_time_ms"):
            if getattr(a, attr) != getattr(b, attr):
                raise ValueError(f"{where}: {path}: {name}.{attr} is {getattr(b, attr)!r}, the "
                                 f"codec's {ref} has {getattr(a, attr)!r}")
        sa = {s.name: s for s in a.signals}
        sb = {s.name: s for s in b.signals}
        for sig in sorted(set(sa) | set(sb)):
            if sig not in sa or sig not in sb:
                raise ValueError(f"{where}: {path}: signal {name}.{sig} "
                                 f"{'missing' if sig not in sb else 'unknown'} "
                                 f"(the codec uses {ref})")
            for attr in ("start", "length", "signed", "scale", "offset", "minimum", "maximum"):
                if getattr(sa[sig], attr) != getattr(sb[sig], attr):
                    raise ValueError(f"{where}: {path}: {name}.{sig} {attr} is "
                                     f"{getattr(sb[sig], attr)!r}, the codec's {ref} has "
                                     f"{getattr(sa[sig], attr)!r}")


# What a rig file for this bench can plausibly say (SI): catches unit slips (mm for m, g for kg)
# that the rig loader's positivity checks let through. key -> (attribute, lo, hi, unit)
RIG_PLAUSIBLE = {
    "masses.mq": ("mq", 0.5, 500.0, "kg"), "masses.ms": ("ms", 1.0, 2000.0, "kg"),
    "masses.mns": ("mns", 0.5, 500.0, "kg"), "upper.f_q": ("f_q", 0.5, 100.0, "Hz"),
    "upper.xi": ("xi_q", 0.0, 1.0, ""), "suspension.stroke_max": ("stroke_max", 0.01, 1.0, "m"),
    "suspension.xi_compression": ("xi_compression", 0.0, 5.0, ""),
    "suspension.xi_extension": ("xi_extension", 0.0, 5.0, ""),
    "limits.drop_max": ("drop_max", 0.01, 0.76, "m"), "gravity": ("g", 9.7, 9.9, "m/s^2"),
    "sensors.sample_rate_hz": (None, 50.0, 20_000.0, "Hz"),
}


def check_rig(rig) -> None:
    """ValueError naming file and key when a rig value is outside what this bench can be
    (0.76 m is the rig's mechanical drop limit)."""
    for key, (attr, lo, hi, unit) in RIG_PLAUSIBLE.items():
        v = rig.sensors.sample_rate_hz if attr is None else getattr(rig, attr)
        if not lo <= v <= hi:
            raise ValueError(f"{rig.source or rig.name}: {key}: {v:g} {unit} outside the "
                             f"plausible {lo:g}..{hi:g} {unit} (a unit slip?)".replace(" ''", ""))
