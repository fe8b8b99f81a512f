"""The drop's procedure, one handler per state of bench/state.py's machine:

- preflight: count what the window hears, check the valve's echo of the test current, then the
  verdict (bus, rates, frames, echo, rig ready, tare, top-out), tare and arm;
- arm: wait for the rig's armed status (the operator's confirmation first, if any), release;
- release: wait for the impact the controller detects;
- settle: control for `loop.settle_s` after the impact.

A handler returns the RIG_CMD (command, drop height) to send this cycle, or None. `command`
picks the valve command the state allows, `end` says whether the loop goes on.
"""
from __future__ import annotations

import math

import numpy as np

from controller.types import FAILSAFE, MODE_SEMI, Command

from ..faults import preflight_fault, rest_fault
from ..state import FaultCode, RunState

ECHO_START = 0.25  # fraction of the preflight window after which the test current is sent
ARM_TIMEOUT_S = 0.5
END_CYCLES_AFTER_FAULT = 3  # fail-safe frames sent before a pre-release fault ends the run


class Procedure:
    def __init__(self, run, pipe, stack, io, period: float):
        cfg = run.cfg
        pf = cfg["preflight"]
        self.run, self.sm, self.p = run, run.sm, run.progress
        self.pipe, self.stack, self.io = pipe, stack, io
        self.pf, self.period = pf, period
        self.duration_s, self.settle_s = cfg["loop"]["duration_s"], cfg["loop"]["settle_s"]
        self.pre_cycles = max(2, int(round(pf["window_s"] * run.rate_hz)))
        self.echo_from = int(self.pre_cycles * ECHO_START)
        self.i_test = pf["valve_test_mA"]
        self.test_cmd = Command(self.i_test, 0.0, True, MODE_SEMI, 0.0) \
            if run.actuator == "semi-active" else FAILSAFE
        self.i_max = run.rig.valve.i_max_mA
        self.handlers = {RunState.PREFLIGHT: self.preflight, RunState.ARMED: self.arm,
                         RunState.RELEASED: self.release, RunState.CONTROL: self.settle}

    def step(self, k: int, t_loop: float, res, record) -> tuple | None:
        """The current state's handler; `record(steps)` logs a control step taken here."""
        if self.sm.state is RunState.IDLE:
            self.sm.to(RunState.PREFLIGHT, t_loop, "start")
        handler = self.handlers.get(self.sm.state)
        return handler(k, t_loop, res, record) if handler is not None else None

    # ------------------------------------------------------------------ handlers
    def preflight(self, k, t_loop, res, record):
        p = self.p
        p.samples_pre += len(res.samples)
        p.errors_pre += len(res.errors)
        for e in res.errors:
            p.error_kinds[e.kind] = p.error_kinds.get(e.kind, 0) + 1
        vs = res.valve_status
        if k >= self.echo_from and vs is not None and self.test_cmd.enable \
                and abs(vs.current_mA - self.i_test) <= self.pf["valve_echo_tol_mA"]:
            p.echo_ok = True
        if vs is not None and k >= self.echo_from:
            p.echo_seen = vs.current_mA
        if k < self.pre_cycles:
            return None
        self.verdict(res)
        if self.sm.faulted:
            return None
        n = self.pipe.tare()
        self.run.event("tare", f"tared on {n} samples at rest", n=n, rest=self.run.rest)
        self.sm.to(RunState.ARMED, t_loop, "preflight passed")
        p.armed_at = k
        return ("arm", self.run.drop)

    def arm(self, k, t_loop, res, record):
        p = self.p
        rs = self.io.latest_rig_status
        if rs is not None and rs.armed:
            if p.confirm_pending:
                p.confirm_pending = False
                p.ask = True  # finish this cycle (fail-safe), then ask
                return None
            step = self.pipe.release()
            p.released_at = t_loop
            self.sm.to(RunState.RELEASED, 0.0, "release")
            if step is not None:
                record([step])
            return ("release", self.run.drop)
        if k - p.armed_at > ARM_TIMEOUT_S * self.run.rate_hz:
            self.run.fault(FaultCode.RIG_NOT_READY, "RIG_STATUS",
                           "not armed within %.1f s" % ARM_TIMEOUT_S)
        return None

    def release(self, k, t_loop, res, record):
        if self.stack.impact:
            self.p.impact_t = self.stack.impact_time
            self.sm.to(RunState.CONTROL, self.pipe.t_last, "impact detected")
        return None

    def settle(self, k, t_loop, res, record):
        if self.pipe.t_last >= (self.p.impact_t or 0.0) + self.settle_s:
            self.sm.to(RunState.SETTLED, self.pipe.t_last, "settled")
        return None

    # ------------------------------------------------------------------ the valve, the end
    def command(self, k: int) -> Command:
        """Fail-safe unless the state allows the valve: the test current in preflight (after
        ECHO_START of the window), the law's command after release if it is a valid one."""
        sm = self.sm
        if not sm.valve_enabled:
            return FAILSAFE
        if sm.state is RunState.PREFLIGHT:
            return self.test_cmd if k >= self.echo_from else FAILSAFE
        cmd = self.pipe.last_cmd
        if not (math.isfinite(cmd.current_mA) and math.isfinite(cmd.force_N)
                and -1e-9 <= cmd.current_mA <= self.i_max + 1e-9):
            self.run.fault(FaultCode.COMMAND_INVALID, self.run.controller,
                           f"current {cmd.current_mA!r} mA, force {cmd.force_N!r} N")
            return FAILSAFE
        return cmd

    def end(self, k: int, t_loop: float):
        """True: go on; False: the run is over; "confirm": leave the loop to ask the operator."""
        p, sm = self.p, self.sm
        if sm.faulted:
            # After release: keep logging (fail-safe) to the end of the drop; before: stop.
            if self.run.interrupted or p.released_at is None:
                if k - p.first_fault_cycle >= END_CYCLES_AFTER_FAULT:
                    return False
            elif t_loop - p.released_at >= self.duration_s:
                return False
        elif p.released_at is not None and t_loop - p.released_at >= self.duration_s:
            if sm.state is RunState.RELEASED:
                self.run.warnings.append("no impact detected before the end of the drop")
                sm.to(RunState.SETTLED, self.pipe.t_last, "end of drop without impact")
            elif sm.state is RunState.CONTROL:
                sm.to(RunState.SETTLED, self.pipe.t_last, "end of drop")
            return False
        if p.ask:
            p.ask = False
            return "confirm"
        return True

    # ------------------------------------------------------------------ the verdict
    def verdict(self, res) -> None:
        """The end of the preflight window (bench/faults.py's preflight rules): the first check
        that fails raises its fault; all passed: the readings at rest (run.rest)."""
        run = self.run
        window = self.pre_cycles * self.period
        found = preflight_fault(self.p, self.pf, run.fs, window, run.actuator == "semi-active",
                                res.bus_state, self.io.latest_rig_status)
        pre = list(self.pipe.pre)
        found = found or rest_fault(pre, self.pf, run.rig.g)
        if found is not None:
            return run.fault(*found)
        run.rest = {n: float(np.mean([getattr(s, n) for s in pre]))
                    for n in ("acc_mq", "acc_ms", "acc_mns", "force", "stroke")}
