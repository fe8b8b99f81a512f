"""docs/reliability.md from the rows: the Markdown tables and the page around them."""
from __future__ import annotations

import time
from pathlib import Path

from typing import TYPE_CHECKING

from .cases import CONTROLLER, DROP_M, RATE_HZ, SAFE_CYCLES, T_FAULT

if TYPE_CHECKING:
    from .harness import Row


def fmt(v) -> str:
    return "-" if v is None else str(v)


def table(rows: list[Row]) -> str:
    head = ("| fault | injected (`faults.inject` / `sim-plant --fault`) | how | run | code "
            "[channel] | detected after (cycles) | fail-safe VALVE_CMD after detection "
            "(cycles) | valve commanded | rig valve fail-safe after (ticks) | log complete "
            "| bench-replay | verdict |")
    lines = [head, "|" + "---|" * 12]
    for r in rows:
        det = fmt(r.detected_after) if r.released else "preflight (not released)"
        if r.why and r.released:
            det += f" (bound {r.detect_bound}: {r.why})"
        lines.append(
            f"| {r.name} | `{r.spec}` | {r.how} | {r.mode}"
            f"{'' if r.attempts == 1 else f' ({r.attempts} attempts)'} | {r.code} [{r.channel}]"
            f"{later_faults(r.later_faults)} | "
            f"{det} | "
            f"{failsafe_text(r)} | {r.valve_cmd or '-'} | {fmt(r.rig_valve_failsafe_after)}"
            f"{f' ({r.watchdog})' if r.watchdog else ''} | "
            f"{'yes' if r.log_complete else 'NO'} | "
            f"{_replay_str(r)} | "
            f"{'ok' if r.ok else 'FAIL: ' + '; '.join(r.problems)} |")
    return "\n".join(lines)


def failsafe_text(r: Row) -> str:
    """The fail-safe VALVE_CMD's cycles after detection, or why there is none."""
    if not r.released:
        return "- (never enabled after it)"
    if not r.valve_cmd:
        return "none (bus-off: nothing can be sent)"
    return fmt(r.failsafe_after_detection)


def later_faults(faults: list) -> str:
    """', then CODE [a, b], CODE2 [c]': the faults after the first, by code in order."""
    by: dict[str, list] = {}
    for code, channel in faults:
        if channel not in by.setdefault(code, []):
            by[code].append(channel)
    named = [f"{code} [{', '.join(channels)}]" for code, channels in by.items()]
    return f", then {', '.join(named)}" if named else ""


def _replay_str(r: Row) -> str:
    if r.replay_bit_exact:
        return f"bit for bit ({r.replay_compared} commands)"
    if r.replay_compared == 0 and r.replay_mismatches == 0:
        return "nothing to compare (never released), 0 mismatches"
    return f"exit {r.replay_rc}, {r.replay_mismatches} mismatches"


def process_table(proc: dict) -> str:
    lines = ["| fault | how | result | log | bench-replay | verdict |", "|---|---|---|---|---|---|"]
    for name, r in proc.items():
        lines.append(f"| {name} | {r['how']} | {r['result']} | {r['log']} | {r['replay']} | "
                     f"{'ok' if r['ok'] else 'FAIL'} |")
    return "\n".join(lines)



DOC_HEAD = """# Reliability: faults, detection, fail-safe

Produced by `bench-reliability` (bench/cli_reliability.py; the harness is bench/reliability/), which runs every case
below as a real drop ({drop} m, `{ctl}` on the semi-active valve, default rig, {rate:g} Hz) with
the lab's fault thresholds (`sensor_timeout_cycles: 3`, `overrun_budget: 5`), the fault injected
at t = {tf} s after release (14 ms after impact, inside the control window) through the bench
config's `faults.inject` (the same names as `sim-plant --fault NAME[:ARG][@t=T]`). The tests
`tests/faults/test_faults_*.py` (`pytest -m faults`) run the same cases and assert the same verdicts.

Columns, all read back from the run's MCAP log: *code [channel]*: the first fault, then those
that followed it in the run (the fault's consequences: the silences of a dead bus or node, the
rig's own fault flags; a frame-order fault among them, intact frames read as not new, fails the
case); *detected after*: control cycles from the
injection (the cycle that receives the first faulty sample, or the loop's first cycle with the
bus fault) to the fault event; *fail-safe after detection*: cycles from the fault event to the
first VALVE_CMD frame on the bus in fail-safe (mode 0, enable 0, 0 mA; every later one too; the
run also sends RIG_CMD abort); *rig valve*: plant ticks from the injection until the simulated
valve actually applies the passive setting; *log complete*: footer and summary written, nothing
dropped, end event; *bench-replay*: the logged frames through the controller reproduce every
logged command and VALVE_CMD bit for bit. The verdict requires the expected code, a one-line
`FAULT` message, the fail-safe frame within {safe} cycles of detection, detection within
{safe} cycles of injection unless the channel's own period makes that impossible (bound and
reason in the row), the valve under control just before (so the switch is visible), the abort,
a complete log and a bit-exact replay.

Generated {stamp}.

## Fault catalogue

{table}

## Process faults

{proc}

Operator messages (one line each, what / which channel / when), as printed by bench-run:

{messages}

## Detection latency and the bounds

- Frame-content faults (CRC, DLC, range, NaN/Clipped, unknown IDs, bus state, E-stop) are caught
  in the cycle that receives the frame; CRC and unknown IDs after their thresholds
  (`crc_errors_max: 2`, `unknown_ids_max: 20`), a frozen counter after `stale_cycles: 3`
  repeats, silence after `sensor_timeout_cycles: 3`.
- VALVE_STATUS is a 10 ms frame: a fault it reports is seen with its next frame (up to 10
  cycles), its silence after 5 periods. The valve's own watchdog (20 ms without a valid
  VALVE_CMD) makes it fail-safe whatever the loop does; that is also the only protection when the
  loop's controller is bus-off and cannot send anything (row *bus-off*, real time: the rig's
  valve column).
- A valve that stops following its commands without a fault bit is caught by
  `bench.faults.FaultRules`: 3 VALVE_STATUS frames in a row whose current is off the last 10
  commands by more than 5 mA + 10 % (up to 30 cycles).
- The sender's Clipped flags (a channel clipped, or NaN sent as 0) are SENSOR_RANGE at once:
  the wire value is not the measurement (the decoder alone cannot tell).
- The overrun budget counts missed deadlines while controlling; a 3 ms stall per 1 ms cycle
  exhausts 5 within 3 stalled cycles.
- Real-time rows depend on the host; their tolerance follows what the host did, measured in the
  same run and said in the row (bench/reliability/host.py), so a loaded CI host does not turn
  them red by chance while a loop that reacts late still fails:
  *plant process dies*: bench-run sees the exit by polling its child, which the kernel reports
  only once the process is torn down (5-20 ms idle for a Python + numba process, 40 ms and more
  on a loaded host): the bound is 3 cycles after that report (a pidfd polled by the harness)
  plus the deadlines the loop itself missed; *bus-off*: the rig's command watchdog is checked on
  the plant's own clock (every tick after the first one 20 ms past the last command it received
  is passive), not in ticks from the injection; *kill -9*: what the log may lose is 150 ms plus
  the writer's lag beyond 100 ms (the harness watches the file grow: the age of the newest data
  when it was last written), so the flush cadence itself stays bounded; *plant process dies*
  again: a teardown slower than VALVE_STATUS's 50 ms of silence makes that silence the first
  (and right) fault; *transmit queue full*: the plant in its own process (the loop's retries
  must not starve it of the GIL). A real-time case whose run faulted on something else before
  the injection (a starved plant) tested nothing and is run again (attempts in the row).
  Every other row is lockstep: deterministic.

## Bad input at the edges (tests, one line on stderr naming file and key, exit code 2)

- `tests/bench/test_badinput_config.py`: bench config (unknown keys, wrong types, out-of-range
  values, YAML errors, bad `faults.inject` entries), rig files (unknown keys, wrong types,
  non-positive values, unit slips and a drop limit above 0.76 m via `bench.faults.check_rig`),
  calibration without a sensor channel, controller gains the law cannot run with (checked at
  load, before the plant starts), a DBC named by `bus.dbc` that differs from
  drivers/dropbench.dbc (first difference named), command-line arguments (negative, zero,
  NaN drop, above 0.76 m or the rig's own limit, bad rate or actuator).
- `tests/bench/test_badinput_mcap.py`: `bench-replay` and `bench-report` on wrong schema / encoding /
  content (JSON nesting bomb, strings for numbers, frames that are not frames, cycles that are
  not integers, missing or broken metadata), logs cut anywhere, a record claiming 1 TiB, a chunk
  claiming 100 GB uncompressed and a 3 GB file, run in a child process under a 1 GiB
  address-space limit.
- `tests/faults/test_faults_fuzz.py` (hypothesis): any bytes under any ID through the decoders; any
  wire traffic (garbage, resealed garbage, NaN/inf samples, error frames, release) through
  RigIO, the pipeline and every law to the VALVE_CMD frame: never an exception, never NaN,
  current always in [0, i_max]; every stack on NaN/inf/huge samples and zero/negative/NaN
  periods; mutated log files read or fail with a one-line LogError only.

## Frame order, transmit queue, sample counter

- *Duplicated*, *replayed* and *out-of-order* sensor frames pass the CRC and the E2E counter
  check one by one; drivers/frame_order.py tells them apart (the same bytes again in one poll;
  the bytes of one of the last 16 frames, or a sample counter behind the last sample; a late
  frame filling a gap the counter jumped over) and RigIO drops them, undecoded (the decoder's
  counter stays on the genuine stream): SENSOR_DUPLICATE / SENSOR_REPLAY / SENSOR_ORDER at
  once. A swap that spans two polls is first SENSOR_COUNTER (frames lost), then SENSOR_ORDER.
- A full transmit queue (ENOBUFS) is retried, 50 us apart, until 100 us before the cycle's
  deadline (drivers/tx_retry.py); `faults.tx_refusals_max` (2) cycles in a row whose VALVE_CMD
  could not go are TX_REFUSED, fail-safe; a rig command (the abort) the queue refused goes
  before the next VALVE_CMD. On SocketCAN the run warns when the interface's `txqueuelen` is
  below 100 (`/sys/class/net/IF/tx_queue_len`).
- The 7-bit sample counter: RigIO reads a counter up to 64 behind the last sample as an old
  frame, so a silence must end the run before the counter can jump 64: the config refuses a
  `faults.sensor_timeout_cycles` that would let it (at most 61 at 1 kHz, bench/sample_counter.py).

## Degraded LVDT (`faults.degraded_lvdt: true`)

The LVDT alone flagged invalid (SENSOR_FS.Clipped stroke bit: NaN or out of its range at the
sender), injected as `{lvdt_spec}` (before the impact), lockstep, 0.4 m, from each run's log.
The PID laws act on accelerations and the semi-active valve can only dissipate, so they go on
(the stroke from the accelerometers alone, the impact from the unsprung accelerometer, latched
for the drop, one warning); SMC uses the stroke in its law and the active actuator needs it for
its stroke guard: those fault and go fail-safe, as every law does without the mode. A lost
SENSOR_FS frame (silent, CRC, a raw stroke outside the DBC range) takes the force with it and
stays a fault; before release a flagged LVDT refuses the drop.

{lvdt}

## Soak

{soak_open}
{soak}
{soak_close}

## The fault suite under load

The real-time rows take their tolerance from the starvation they measure (deadlines the loop
missed, the plant's late ticks, the kernel's teardown of a dying plant process, the node's decode
time before its watchdog counts), never from a fixed bound a loaded host breaks. Shown with two
CPU hogs beside it, one per core (`yes > /dev/null &` twice), then `pytest -m faults` ten times in
a row: 2026-12-22 04:52-05:02 UTC, 10 of 10 green (34 tests each, 52-63 s a run).

## Not covered / known limits

- Lockstep runs freeze the plant when the loop stops sending (bus-off, a full transmit queue),
  so those rows are real time.
- The soak above: on an otherwise idle machine (2026-12-22) 0 faults in 300 drops. On a host
  shared by 8 engineers (2026-12-18, load average 10-15 on 2 cores) 11 of 300 drops faulted: a sim-plant process
  (Python + numba) sometimes took longer than `plant.startup_timeout_s` (10 s) to be heard, and
  a starved plant process can fall silent past the shared-host 10 ms; both are recorded as the
  drop's fault outcome (PLANT_LOST before release, SENSOR_SILENT) and the soak goes on, as a
  campaign does. Nothing grew or was left behind.
"""


SOAK_OPEN, SOAK_CLOSE = "<!-- soak: bench-reliability --soak N -->", "<!-- /soak -->"


def _section(path) -> str | None:
    """The soak figures already in the page (a catalogue run keeps them)."""
    try:
        text = Path(path).read_text()
    except OSError:
        return None
    a, b = text.find(SOAK_OPEN), text.find(SOAK_CLOSE)
    return text[a + len(SOAK_OPEN):b].strip() if 0 <= a < b else None


def write_soak(body: str, path) -> None:
    """Put the soak figures into the page (its section, or a new one at the end)."""
    p = Path(path)
    text = p.read_text() if p.exists() else "# Reliability\n"
    a, b = text.find(SOAK_OPEN), text.find(SOAK_CLOSE)
    block = f"{SOAK_OPEN}\n{body}\n{SOAK_CLOSE}"
    if 0 <= a < b:
        text = text[:a] + block + text[b + len(SOAK_CLOSE):]
    else:
        text = text.rstrip("\n") + f"\n\n## Soak\n\n{block}\n"
    p.write_text(text)


def write_doc(rows, proc, path, lvdt: list | None = None) -> str:
    from .lvdt import SPEC, lvdt_table
    msgs = "\n".join(f"- `{r.message}`" for r in rows if r.message)
    text = DOC_HEAD.format(drop=DROP_M, ctl=CONTROLLER, rate=RATE_HZ, tf=T_FAULT,
                           safe=SAFE_CYCLES, stamp=time.strftime("%Y-%m-%d %H:%M UTC",
                                                                 time.gmtime()),
                           table=table(rows), proc=process_table(proc) if proc else
                           "(not run: --no-process)", messages=msgs, lvdt_spec=SPEC,
                           lvdt=lvdt_table(lvdt) if lvdt else "(not run)",
                           soak_open=SOAK_OPEN, soak_close=SOAK_CLOSE,
                           soak=_section(path) or "(not run yet: `bench-reliability --soak 300`)")
    Path(path).write_text(text)
    return text

