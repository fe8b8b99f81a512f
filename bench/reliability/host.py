"""What the host did during a real-time case, measured in the run: a real-time row's tolerance
follows the starvation it measures instead of a fixed bound that a loaded host breaks.

- `ChildExitWatch`: when the kernel reported the sim-plant child gone (a pidfd polled in a thread:
  the child is left for bench-run to reap). A dying Python + numba process takes 5-20 ms
  to be torn down (more on a loaded host); bench-run can only see the exit after that.
- `PlantTrace`: the in-process plant's ticks and the VALVE_CMD frames it received, on the wall
  clock its command watchdog counts (rows where the rig's watchdog is the protection).
"""
from __future__ import annotations

import glob
import math
import os
import select
import threading
import time
from pathlib import Path

from ..run.plant_host import PLANT_MODULE

WATCHDOG_S = 20e-3  # sim_plant's command watchdog (PlantNode watchdog_ms default)


class ChildExitWatch:
    """Finds this process's sim-plant child once it starts and records `exit_wall` (time.time())
    when the kernel reports it exited. `with ChildExitWatch(): run...`"""

    def __init__(self, marker: bytes | None = None, poll_s: float = 0.005):
        self.marker = PLANT_MODULE.encode() if marker is None else marker
        self.poll_s = poll_s
        self.pid: int | None = None
        self.exit_wall: float | None = None
        self.error = ""
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True,
                                        name="reliability-child-exit")

    def __enter__(self):
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join(timeout=1.0)

    def _find(self) -> int | None:
        for f in glob.glob(f"/proc/{os.getpid()}/task/*/children"):
            try:
                kids = Path(f).read_text().split()
            except OSError:
                continue
            for k in kids:
                try:
                    if self.marker in Path(f"/proc/{k}/cmdline").read_bytes():
                        return int(k)
                except OSError:
                    continue
        return None

    def _watch(self) -> None:
        while self.pid is None and not self._stop.is_set():
            self.pid = self._find()
            if self.pid is None:
                time.sleep(self.poll_s)
        if self.pid is None:
            return
        try:  # a pidfd turns readable when the process exits, reaped by bench-run or not
            fd = os.pidfd_open(self.pid)
        except OSError as e:
            self.error = repr(e)  # gone before we looked: unknown (the row says so)
            return
        try:
            select.select([fd], [], [])
        finally:
            os.close(fd)
        self.exit_wall = time.time()


SILENCE_S = 0.05  # the first silence fault this row can see: VALVE_STATUS, 5 periods of 10 ms


def exit_bound(exit_wall: float | None, last_frame_ts: float | None, skipped: int,
               rate_hz: float, safe: int) -> tuple[int | None, str, float | None]:
    """Detection bound for the plant process's exit: `safe` cycles after the kernel reported it,
    plus the cycles from the plant's last frame to that report and the deadlines the loop itself
    missed in the window. -> (bound or None when not measured, the row's reason)."""
    if exit_wall is None or last_frame_ts is None:
        return None, "the kernel's exit report was not measured", None
    os_s = max(0.0, exit_wall - last_frame_ts)
    os_c = math.ceil(os_s * rate_hz)
    return safe + os_c + skipped, (
        f"real time: the exit is seen by polling the child once the kernel has torn the process "
        f"down, here {1e3 * os_s:.1f} ms after its last frame (measured on a pidfd); bound "
        f"{safe} + {os_c} cycles of teardown + {skipped} deadline(s) the loop missed"), os_s


class PlantTrace:
    """Hooks for an in-process plant: per tick (plant t, valve enabled, released, the node's
    clock, watchdog tripped) and the arrival stamp of every VALVE_CMD frame the node received
    (its own: what its watchdog counts from)."""

    def __init__(self, valve_cmd_id: int):
        self.ticks: list = []
        self.cmd_wall: list = []
        self._id = valve_cmd_id

    def install(self, node) -> None:
        node.tick_hooks.append(lambda n: self.ticks.append(
            (n.plant.t, n.effective_command().enable, n.released, n.clock(),
             n.watchdog_tripped)))
        node.rx_hooks.append(self._rx)

    def _rx(self, msg, node):
        if msg.arbitration_id == self._id:
            self.cmd_wall.append(node.rx_time)
        return msg

    def failsafe_after(self, t_at: float, rate_hz: float) -> int | None:
        """Plant ticks from `t_at` to the first one applying the passive valve."""
        off = next((t for t, en, rel, *_ in self.ticks if rel and t >= t_at - 1e-9 and not en),
                   None)
        return None if off is None else round((off - t_at) * rate_hz)

    def watchdog(self, t_at: float, watchdog_s: float = WATCHDOG_S) -> tuple[bool, str]:
        """The rig's own protection when the loop cannot send: from the last VALVE_CMD it
        received, every plant tick after the first one past `watchdog_s` (the tick that trips it
        records its valve before the check) applies the passive valve, however late the plant's
        thread ran. -> (held, what was measured)."""
        after = [x for x in self.ticks if x[2] and x[0] >= t_at - 1e-9]
        if not self.cmd_wall or not after:
            return False, "no command or no tick after the injection recorded"
        last = max(w for w in self.cmd_wall if w <= after[-1][3])
        late = [x for x in after if x[3] > last + watchdog_s + 1e-9]  # the node's own rule
        off = next((x for x in after if not x[1]), None)
        if not late:
            return False, "the drop ended before the watchdog's time"
        held = all(not x[1] for x in late[1:])
        got = "never" if off is None else f"{1e3 * (off[3] - last):.1f} ms"
        return held, f"rig watchdog: passive {got} after the last command it received " \
                     f"({1e3 * watchdog_s:g} ms + one tick, on the plant's clock)"
