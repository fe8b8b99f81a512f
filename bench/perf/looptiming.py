"""Sections 1 and 3: the bench loop's timing against the OS floor, and end-to-end latency.

Each loop run is a real `bench.run.DropRun` (preflight, arm, release, a pid-mq semi-active drop,
MCAP log) at a given rate for `seconds` after release, with the plant node either in its own OS
process on the unixcan bus or in a thread of this process on python-can's virtual bus. The plant is
our `plant_probe` (the `sim_plant.node.PlantNode` with stamping hooks), so the run is configured as
a rig (`plant: null`) talking to it; on the loop side the bus `DropRun` opens is wrapped to stamp
the SENSOR_FS frames it receives and the VALVE_CMD frames it sends.

Floors, each run right before the loop run it is compared with, for the same duration, priority and
rate: `cyclictest` (rt-tests; clock_nanosleep on absolute deadlines) when installed, a minimal
Python sleep-until loop (time.sleep to each absolute deadline, nothing else), and the bench's own
`FixedRateLoop` + `WallClock` with an empty cycle (same sleep-then-spin wake-up as the loop: what
the loop's work, the GIL and the plant cost on top of the clock). Lateness = wake-up time minus
deadline; a miss = a deadline skipped because the previous wake came a full period late or more.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time

import numpy as np

from drivers import codec
from drivers.bus import open_bus

from ..loop import RealtimeSession, RealtimeSettings
from ..sample_counter import max_timeout_cycles
from .stats import late_per_hour, pcts, ratio

_mono = time.monotonic_ns


def _miss_summary(lat_s, period: float) -> dict:
    """Lateness as FixedRateLoop reports it, and the deadlines skipped after each wake.

    A wake a full period late or more skips to the latest deadline and is measured from it (the
    loop's convention: lateness < period, misses counted apart); `max_raw` is the raw maximum."""
    a = np.maximum(np.asarray(lat_s, float), 0.0)
    skips = np.floor(a / period)
    missed = int(np.sum(skips)) if a.size else 0
    adj = a - skips * period
    out = pcts(adj)
    out["max_raw"] = float(a.max() * 1e6) if a.size else None
    out["cycles"] = int(a.size)
    out["missed"] = missed
    out["miss_rate"] = missed / (a.size + missed) if a.size else None
    out["late_cycles"] = int(np.count_nonzero(adj >= 0.5 * period))
    out["late_per_hour"] = late_per_hour(out["late_cycles"] + missed, a.size + missed,
                                         1.0 / period)
    return out


def cyclictest_available() -> bool:
    return shutil.which("cyclictest") is not None


def floor_cyclictest(rate_hz: float, seconds: float, priority: int = 0) -> dict | None:
    """cyclictest, one thread, per-cycle latencies (-v); None when not installed or failing."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    interval = int(round(1e6 / rate_hz))
    pol = ["--policy=fifo", f"-p{priority}"] if priority > 0 else ["--policy=other"]
    cmd = [exe, "-q", "-v", "-t1", "-d0", f"-i{interval}", f"-l{int(seconds * rate_hz)}",
           "--default-system", *pol]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 3 + 10)
    except (OSError, subprocess.TimeoutExpired):
        return None
    lat = []
    for line in p.stdout.splitlines():
        parts = line.split(":")
        if len(parts) == 3 and parts[0].strip() == "0":
            try:
                lat.append(int(parts[2]) * 1e-6)
            except ValueError:
                pass
    if p.returncode != 0 or not lat:
        return None
    out = _miss_summary(lat, 1.0 / rate_hz)
    out["command"] = " ".join(cmd[1:])
    return out


def floor_python_sleep(rate_hz: float, seconds: float, priority: int = 0) -> dict:
    """Minimal Python sleep-until loop: time.sleep to each absolute deadline, skip-ahead."""
    period = 1.0 / rate_hz
    now = time.perf_counter
    n = int(seconds * rate_hz)
    lat = []
    with RealtimeSession(RealtimeSettings(priority=priority)):
        t0 = now() + period
        k = 0
        while len(lat) < n:
            d = t0 + k * period
            w = d - now()
            if w > 0:
                time.sleep(w)
            late = now() - d
            lat.append(late)
            k += 1 + int(late // period)   # woke past later deadlines: skip them
    return _miss_summary(lat, period)


def floor_bench_clock(rate_hz: float, seconds: float, spin_us: float = 200.0,
                      priority: int = 0) -> dict:
    """The bench's own FixedRateLoop + WallClock with an empty cycle, with DropRun's spin cap and
    busy budget (an uncapped spin at 5 kHz is ~100 % busy: RT-throttled, not a floor)."""
    from ..run import realtime_loop
    loop = realtime_loop(rate_hz, spin_us)
    with RealtimeSession(RealtimeSettings(priority=priority)):
        st = loop.run(lambda info: True, max_cycles=int(seconds * rate_hz))
    out = pcts(st.lateness_s)
    late = st.summary()["late_cycles"]
    out.update(cycles=st.cycles, missed=st.missed,
               miss_rate=st.missed / (st.cycles + st.missed) if st.cycles else None,
               late_cycles=late,
               late_per_hour=late_per_hour(late + st.missed, st.cycles + st.missed, rate_hz))
    return out


class _StampBus:
    """Wraps the loop's bus: stamps received SENSOR_FS and sent VALVE_CMD frames."""

    def __init__(self, bus, rx: list, tx: list):
        self._bus, self._rx, self._tx = bus, rx, tx

    def recv(self, timeout=None):
        m = self._bus.recv(timeout)
        if m is not None and m.arbitration_id == codec.ID_SENSOR_FS:
            self._rx.append((_mono(), bytes(m.data)))
        return m

    def send(self, msg, timeout=None):
        self._bus.send(msg, timeout)
        if msg.arbitration_id == codec.ID_VALVE_CMD:
            self._tx.append((_mono(), bytes(msg.data)))

    def shutdown(self):
        self._bus.shutdown()

    def __getattr__(self, name):
        return getattr(self._bus, name)


def _counter(fid: int, data: bytes) -> int | None:
    r = codec.decode(fid, data)
    r = getattr(r, "frame", r) if type(r) is codec.FrameError else r
    if r is None:
        return None
    return r.sample if fid == codec.ID_SENSOR_FS else r.tick


def e2e(plant_tx, loop_rx, loop_tx, plant_rx) -> dict:
    """Sensor sample n sent by the plant -> the first valve command the loop sent after it had
    received sample n -> that command taken in by the plant. Lists of (ns, data), in order.
    Samples the loop read before its first command are counted apart, not matched."""
    fs, cmd = codec.ID_SENSOR_FS, codec.ID_VALVE_CMD
    ltx_t = np.array([t for t, _ in loop_tx], dtype=np.int64)
    ltx_tick = [_counter(cmd, d) for _, d in loop_tx]
    prx = {}
    for t, d in plant_rx:                 # tick -> first time the plant took it in
        prx.setdefault(_counter(cmd, d), []).append(t)
    lrx = [(t, _counter(fs, d)) for t, d in loop_rx]
    # a sample counter matched further on than half its wrap is as likely another sample's (the
    # plant sends while the loop starts: seconds, with a cold compile cache)
    sent_t = np.array([t for t, _ in plant_tx], dtype=np.int64)
    horizon = (0.5 * codec.SAMPLE_MODULO * float(np.median(np.diff(sent_t)))
               if len(sent_t) > 1 else float("inf"))
    total, up, compute, down, sent = [], [], [], [], []
    j = 0
    unmatched = early = 0
    for t_p, d in plant_tx:
        c = _counter(fs, d)
        while j < len(lrx) and lrx[j][0] < t_p:
            j += 1
        hit = next((i for i in range(j, min(j + 4, len(lrx))) if lrx[i][1] == c), None)
        if hit is not None and lrx[hit][0] - t_p > horizon:
            hit = None
        if hit is None:
            unmatched += 1
            continue
        t_lr = lrx[hit][0]
        i = int(np.searchsorted(ltx_t, t_lr, side="right"))
        if i == 0:
            # read before the loop's cycle ran (its start-up looks at the bus, then builds the
            # run for ~0.4 s): no command answers it
            early += 1
            continue
        if i >= len(ltx_t):
            unmatched += 1
            continue
        t_lt, tick = int(ltx_t[i]), ltx_tick[i]
        cands = [t for t in prx.get(tick, ()) if t >= t_lt]
        if not cands:
            unmatched += 1
            continue
        t_pr = min(cands)
        total.append(t_pr - t_p)
        up.append(t_lr - t_p)
        sent.append(t_lt - t_p)
        compute.append(t_lt - t_lr)
        down.append(t_pr - t_lt)
    ns = 1e-9
    return {"samples": len(total), "unmatched": unmatched, "before_first_command": early,
            "plant_to_plant": pcts([x * ns for x in total]),
            "sensor_to_loop": pcts([x * ns for x in up]),
            "loop_rx_to_tx": pcts([x * ns for x in compute]),
            "sample_to_sent": pcts([x * ns for x in sent]),
            "command_to_plant": pcts([x * ns for x in down])}


def _cfg(bus: dict, rate_hz: float, seconds: float, priority: int, out_dir: str,
         spin_us: float | None = None, trigger: str = "sample", rig: str | None = None) -> dict:
    from ..config import load_config
    cfg = load_config(None)
    if spin_us is not None:
        cfg["loop"]["spin_us"] = float(spin_us)
    cfg["loop"]["trigger"] = trigger
    cfg["rig"] = rig
    cfg["plant"] = None                       # our probe plays the rig
    cfg["bus"] = dict(bus)
    cfg["loop"]["rate_hz"] = float(rate_hz)
    cfg["loop"]["duration_s"] = float(seconds)
    cfg["realtime"]["priority"] = int(priority)
    # We measure timing, not fault handling: a plant stall or a burst of misses must not end
    # the run early (a fault before release stops it), so the thresholds are 100 ms of silence
    # and no overrun budget. Faults are still reported in the results. The silence no longer
    # than the 7-bit sample counter can span, by bench-run's own check (bench/sample_counter.py:
    # sensors taken at the loop's rate or more; 12 ms at 5 kHz), else a stall's lost samples
    # are miscounted.
    cfg["faults"]["sensor_timeout_cycles"] = min(max_timeout_cycles(rate_hz, rate_hz),
                                                 max(10, int(0.1 * rate_hz)))
    cfg["faults"]["stale_cycles"] = min(1000, max(10, int(0.1 * rate_hz)))
    cfg["faults"]["overrun_budget"] = 1_000_000
    cfg["run"]["out_dir"] = out_dir
    return cfg


def config_priority() -> int:
    """The loop's SCHED_FIFO priority in bench/default.yaml (what bench-run uses)."""
    from ..config import load_config
    return int(load_config(None)["realtime"]["priority"])


def plant_priority(loop_priority: int) -> int:
    """The plant process's priority as bench-run sets it: the config's, with a real-time loop."""
    if loop_priority <= 0:
        return 0
    from ..config import load_config
    return int(load_config(None)["plant"]["priority"])


def _rig_at(rate_hz: float, tmp: str) -> str | None:
    """A rig file that samples at `rate_hz` (the default rig's, else None): a sample-locked
    loop runs one cycle per sample, so the plant samples at the loop's rate."""
    from sim_plant.rig import load_rig
    rig = load_rig()
    if rig.sensors.sample_rate_hz == rate_hz:
        return None
    import yaml
    with open(rig.source) as f:
        doc = yaml.safe_load(f)
    doc["sensors"]["sample_rate_hz"] = float(rate_hz)
    path = os.path.join(tmp, f"rig-{rate_hz:g}.yaml")
    with open(path, "w") as f:
        yaml.safe_dump(doc, f)
    return path


def loop_run(kind: str, rate_hz: float, seconds: float, priority: int = 0,
             controller: str = "pid-mq", spin_us: float | None = None,
             trigger: str = "sample") -> dict:
    """One DropRun at `rate_hz` with the plant on `kind` ("unixcan": other process, "virtual":
    a thread of this process), the loop on `trigger` (sample: the plant samples at the loop's
    rate; clock: at the rig's, 1 kHz). Returns loop stats, E2E latency and the plant's tick
    lateness."""
    from ..run import DropRun
    tmp = tempfile.mkdtemp(prefix="bench-perf-")
    rig = _rig_at(rate_hz, tmp) if trigger == "sample" else None
    tag = f"perf-{os.getpid()}-{int(time.monotonic() * 1e3) % 100000}"
    loop_rx, loop_tx = [], []
    probe = _ProbePlant(kind, tag, tmp)
    old_dir = os.environ.get("DROPBENCH_UNIXCAN_DIR")
    try:
        bus = probe.start(rig, seconds, priority)
        cfg = _cfg(bus, rate_hz, seconds, priority, tmp, spin_us, trigger, rig)
        t0 = time.perf_counter()
        run = DropRun(cfg, 0.4, controller, "semi-active", os.path.join(tmp, "run"))
        run.wrap_bus = lambda bus: _StampBus(bus, loop_rx, loop_tx)  # the loop's bus, stamped
        res = run.execute()
        wall = time.perf_counter() - t0
    finally:
        if old_dir is None:
            os.environ.pop("DROPBENCH_UNIXCAN_DIR", None)
        else:
            os.environ["DROPBENCH_UNIXCAN_DIR"] = old_dir
        plant = probe.stop()
        shutil.rmtree(tmp, ignore_errors=True)
    out = _loop_figures(res, kind, rate_hz, seconds, trigger, cfg["loop"]["spin_us"], wall)
    if plant is not None:
        out["e2e"] = e2e(plant["tx"], loop_rx, loop_tx, plant["rx"])
        out["plant_ticks"] = plant["summary"]
    # A loop that holds the CPU (or the GIL, for the in-process plant) can look perfect because
    # the plant no longer runs: such a run says nothing about the loop's timing with a plant.
    fs = rate_hz if trigger == "sample" else 1000.0
    got = out.get("e2e", {}).get("samples", 0)
    out["plant_starved"] = got < 0.5 * fs * seconds
    return out


class _ProbePlant:
    """The plant probe of a loop run: in its own process on the unixcan bus (started as bench-run
    starts the plant), or a thread of this process on the virtual bus."""

    def __init__(self, kind: str, tag: str, tmp: str):
        self.kind, self.tag = kind, tag
        self.env = dict(os.environ)
        self.env["DROPBENCH_UNIXCAN_DIR"] = os.path.join(tmp, "ucan")
        self.out_json = os.path.join(tmp, "plant.json")
        self.proc = self.probe = self.bus = None

    def start(self, rig: str | None, seconds: float, priority: int) -> dict:
        """-> the bus section of the loop's config. unixcan: sets DROPBENCH_UNIXCAN_DIR in this
        process too (the caller restores it)."""
        if self.kind == "unixcan":
            return self._start_process(rig, seconds, priority)
        if self.kind == "virtual":
            from .plant_probe import Probe
            self.bus = open_bus({"interface": "virtual", "channel": self.tag})
            self.probe = Probe(self.bus, rig=rig)
            self.probe.start()
            return {"interface": "virtual", "channel": self.tag}
        raise ValueError(f"bus kind: {self.kind!r} (known: unixcan, virtual)")

    def _start_process(self, rig, seconds, priority) -> dict:
        from ..run import set_fifo
        os.environ["DROPBENCH_UNIXCAN_DIR"] = self.env["DROPBENCH_UNIXCAN_DIR"]
        self.proc = proc = subprocess.Popen(
            [sys.executable, "-m", "bench.perf.plant_probe", "--bus", f"unixcan:{self.tag}",
             "--out", self.out_json, "--seconds", str(seconds + 30)]
            + (["--rig", rig] if rig else []),
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=self.env,
            start_new_session=True)
        line = proc.stdout.readline()
        if line.strip() != "ready":
            raise RuntimeError(f"plant probe did not start: {proc.stderr.read().strip()}")
        prio = plant_priority(priority)
        if prio:  # once started, as bench-run does (start-up at FIFO: numba's compile ran into
            # the RT throttle)
            set_fifo(proc.pid, prio)
        return {"interface": "unixcan", "channel": self.tag, "bitrate": 1_000_000}

    def stop(self) -> dict | None:
        """Stop the probe -> its frames and tick summary ({"tx", "rx", "summary"}), None if it
        left none."""
        plant = None
        if self.probe is not None:
            plant = self.probe.stop()
            self.bus.shutdown()
        if self.proc is not None:
            plant = self._stop_process()
        return plant

    def _stop_process(self) -> dict | None:
        proc = self.proc
        proc.terminate()
        try:
            proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.communicate()
        try:
            with open(self.out_json) as f:
                doc = json.load(f)
            return {"tx": [(t, bytes.fromhex(d)) for t, d in doc["tx"]],
                    "rx": [(t, bytes.fromhex(d)) for t, d in doc["rx"]],
                    "summary": doc["summary"]}
        except (OSError, ValueError, KeyError):
            return None


def _loop_figures(res, kind: str, rate_hz: float, seconds: float, trigger: str, spin_us: float,
                  wall: float) -> dict:
    """A DropRun's result -> the loop run's figures (lateness, compute, misses, the trigger's
    sample accounting)."""
    lp = res.loop
    cycles, missed = lp["cycles"], lp["missed"]
    return {"bus": kind, "rate_hz": rate_hz, "seconds": seconds, "trigger": trigger,
            "spin_us": spin_us, "outcome": getattr(res, "outcome", None),
            "faults": [f.get("message", str(f)) if isinstance(f, dict) else str(f)
                       for f in res.faults],
            "cycles": cycles, "missed": missed, "overruns": lp["overruns"],
            "miss_rate": missed / (cycles + missed) if cycles else None,
            "late_cycles": lp["late_cycles"],
            "late_per_hour": late_per_hour(lp["late_cycles"] + missed, cycles + missed, rate_hz),
            "lateness": {"p50": lp["lateness_p50_us"], "p99": lp["lateness_p99_us"],
                         "p999": lp["lateness_p999_us"], "p9999": lp["lateness_p9999_us"],
                         "max": lp["lateness_max_us"]},
            "compute": {"p50": lp["compute_p50_us"], "p99": lp["compute_p99_us"],
                        "max": lp["compute_max_us"],
                        "share_p99": lp["compute_p99_us"] * 1e-6 * rate_hz
                        if lp["compute_p99_us"] is not None else None},
            # the sample trigger's own accounting (bench/trigger.py)
            **{k: lp.get(k) for k in ("late_samples", "lost_samples", "rig_period_us",
                                      "rig_drift_ppm", "arrival_vs_expected_p50_us",
                                      "arrival_vs_expected_p99_us")},
            "achieved_hz": rate_hz * cycles / (cycles + missed) if cycles else None,
            "run_wall_s": wall, "log": res.log_stats}


def compare(ours: dict, floors: dict) -> dict:
    """our / floor ratios of lateness p50, p99 and the miss rate difference (percentage points)."""
    out = {}
    for name, f in floors.items():
        if f is None:
            continue
        mr = None if ours["miss_rate"] is None or f["miss_rate"] is None \
            else 100.0 * (ours["miss_rate"] - f["miss_rate"])
        out[name] = {"p50_ratio": ratio(ours["lateness"]["p50"], f["p50"]),
                     "p99_ratio": ratio(ours["lateness"]["p99"], f["p99"]),
                     "max_ratio": ratio(ours["lateness"]["max"], f["max"]),
                     "miss_rate_minus_floor_pp": mr}
    return out


# (bus, rate, spin_us, priority, trigger): spin None = bench/default.yaml's loop.spin_us, priority
# None = the run's. The judged runs are bench-run's layout and defaults (plant in its own process,
# unixcan, the config's spin and priority, the sample-locked cycle), one per rate; the others
# show the same with the clock trigger (the loop on its own deadlines, the plant at 1 kHz),
# without the spin-wait, with the plant as a thread of the loop's process on the virtual bus
# (it shares the GIL with the loop), and without SCHED_FIFO (priority 0, floors too).
PLAN = (("unixcan", 1000.0, None, None, "sample"), ("unixcan", 2000.0, None, None, "sample"),
        ("unixcan", 5000.0, None, None, "sample"),
        ("unixcan", 1000.0, None, None, "clock"), ("unixcan", 2000.0, None, None, "clock"),
        ("unixcan", 5000.0, None, None, "clock"),
        ("unixcan", 1000.0, 0.0, None, "sample"), ("virtual", 1000.0, None, None, "sample"),
        ("virtual", 5000.0, None, None, "clock"), ("unixcan", 1000.0, None, 0, "sample"))


def run(seconds: float = 5.0, priority: int = 0, plan=PLAN) -> dict:
    runs = []
    for entry in plan:
        kind, rate, spin, prio, trigger = entry
        judged = kind == "unixcan" and spin is None and prio is None and trigger == "sample"
        prio = priority if prio is None else prio
        if spin is None:
            from ..config import load_config
            spin = load_config(None)["loop"]["spin_us"]
        floors = {"cyclictest": floor_cyclictest(rate, seconds, prio),
                  "python_sleep": floor_python_sleep(rate, seconds, prio),
                  "bench_clock_empty": floor_bench_clock(rate, seconds, spin, prio)}
        ours = loop_run(kind, rate, seconds, prio, spin_us=spin, trigger=trigger)
        ours["priority"] = prio
        ours["judged"] = judged
        ours["floors"] = floors
        ours["vs_floor"] = compare(ours, floors)
        runs.append(ours)
    return {"seconds": seconds, "priority": priority,
            "cyclictest": cyclictest_available(), "runs": runs}


if __name__ == "__main__":   # quick look: python -m bench.perf.looptiming
    print(json.dumps(run(float(sys.argv[1]) if len(sys.argv) > 1 else 2.0), indent=1))
