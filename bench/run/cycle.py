"""One control cycle of a drop: read -> supervise -> update -> write -> record.

ros2_control's read/update/write is the model, with the health checks between the read and the
law: the fault found in a cycle already gets that cycle's fail-safe command.

- read: poll the bus (decode, pair samples: drivers.rig_io.RigIO), keep what preflight counts;
- supervise: the health monitor with its rules (bench/monitor.py `supervise`, bench/faults.py),
  which decides what the rig and the bus report is a fault; the operator's interrupt; after the
  write, the simulated plant's process (a dead plant takes no command: its fault is the next
  cycle's, and its waitpid is not between the sample and the command);
- update: the law on every new sample (bench/pipeline.py, also while faulted: the log shows
  what it wanted), the state's procedure (procedure.py), the valve command the state allows;
- write: RIG_CMD (arm, release, abort on the first fault), VALVE_CMD, the lockstep plant's tick;
- record: the cycle's records to the log (records.py), the status line.
"""
from __future__ import annotations

from ..state import FaultCode, RunState
from . import records


class Cycle:
    def __init__(self, run, io, bus, plant, pipe, mon, procedure, loop, traces):
        self.run, self.sm, self.p = run, run.sm, run.progress
        self.io, self.bus, self.plant = io, bus, plant
        self.pipe, self.mon, self.proc = pipe, mon, procedure
        self.loop, self.clock, self.period = loop, loop.clock, loop.period
        self.log, self.traces = run.log, traces
        self.raw_frames = run.cfg["log"]["raw_frames"]
        self.status_every = max(1, int(run.rate_hz / run.cfg["loop"]["status_hz"]))
        self.leave = None  # what the last cycle said: True go on, False over, "confirm"
        self.trigger = loop.trigger  # sample-locked: the wait read this cycle's frames
        self.loop_stats = loop.stats
        self.lock_every = max(1, int(run.rate_hz))  # a phase-lock event a second

    def __call__(self, info) -> bool:
        """`FixedRateLoop.run`'s cycle: True to go on."""
        k = info.k
        p = self.p
        p.cycle = k
        p.t_loop = t_loop = k * self.period
        batch = []
        self.io.set_deadline(self.clock, info.deadline + self.period)  # ENOBUFS: retry until
        res, rx = self.read(k, t_loop, batch)
        self.supervise(info, k, res, rx)
        cmd, send_rig, steps = self.update(k, t_loop, res, rx)
        self.write(k, cmd, send_rig)
        self.check_plant()
        for s, state_name in steps:  # recorded after the write: not between sample and command
            self.record_steps(s, k, t_loop, batch, state_name)
        self.record(info, k, t_loop, cmd, batch)
        self.leave = self.proc.end(k, t_loop)
        return self.leave is True

    def read(self, k, t_loop, batch):
        p = self.p
        res = self.io.poll() if self.trigger is None else self.trigger.take()
        rx, _ = self.bus.take()
        if self.raw_frames and rx:
            batch.append(("/can/rx", t_loop, (records.frames_record, (t_loop, k, rx, None))))
        if res.valve_status is not None:
            p.vs_count += 1
            batch.append(("/valve_status", t_loop,
                          (records.valve_record, (t_loop, k, res.valve_status))))
        if res.samples and p.first_fault_cycle is None:
            if self.trigger is not None:  # where the figures stop should a fault follow
                p.samples_at_last = self._counts()
            if p.released_at is not None:
                # the longest wait for a sample after release: how steady the rig/plant was
                # (until a fault: the silence that raised it, and any after it, are its own)
                if p.last_sample_k is not None:
                    p.max_gap = max(p.max_gap, k - p.last_sample_k)
                p.last_sample_k = k
        if res.rig_status is not None:
            p.rs_count += 1
        return res, rx

    def _counts(self) -> tuple:
        """(timed cycles, *counts in progress.COUNTED's order) so far: a sample-locked run's
        figures up to a fault are cut there (Progress.samples_at_fault). Plain ints: this is
        taken at every sample."""
        st = self.loop_stats
        return (len(st.lateness_s), self.trigger.late, self.trigger.lost, st.overruns,
                st.missed)

    def supervise(self, info, k, res, rx) -> None:
        run, sm = self.run, self.sm
        released = self.p.released_at is not None
        t_run, _ = run.run_time()
        for f in self.mon.supervise(self.clock.now(), t_run, res, rx, k,
                                    sm.state is RunState.CONTROL, info, released):
            run.raise_fault(f)
        if run.interrupted and not (sm.faults and sm.faults[-1].code is FaultCode.ABORT):
            run.fault(FaultCode.ABORT, "operator", run.interrupted)

    def check_plant(self) -> None:
        plant = self.plant
        if plant is not None and not plant.alive() and not self.sm.faulted:
            self.run.fault(FaultCode.PLANT_LOST, "plant", plant.stderr_tail())

    def update(self, k, t_loop, res, rx):
        """-> (the valve command, the RIG_CMD to send or None, the control steps taken with the
        run state each was taken in, for record_steps)."""
        try:
            steps = self.pipe.observe(res.samples, rx)
        except Exception as e:
            steps = []
            self.run.fault(FaultCode.CONTROLLER_ERROR, self.run.controller,
                           f"{type(e).__name__}: {e}")
        sm = self.sm
        taken = [(steps, sm.state.value)]
        send_rig = self.proc.step(k, t_loop, res,
                                  lambda more: taken.append((more, sm.state.value)))
        return self.proc.command(k), send_rig, taken

    def write(self, k, cmd, send_rig) -> None:
        sm, p, run = self.sm, self.p, self.run
        if sm.faulted:
            if run.status:
                for f in sm.faults[p.faults_shown:]:
                    run.status(f.message(), final=True)
            p.faults_shown = len(sm.faults)
            if p.first_fault_cycle is None:
                p.first_fault_cycle = k
                if self.trigger is not None:
                    # what follows the last complete sample is the fault's, not the host's (a
                    # silent sensor's cycles up to its timeout are late too)
                    p.samples_at_fault = p.samples_at_last or self._counts()
                send_rig = ("abort", 0.0)
                self.mon.aborted = True  # what the rig reports of it is expected
        if send_rig is not None:
            self.io.send_rig_command(send_rig[0], send_rig[1])
        self.io.send_valve(cmd)
        self.mon.sent(cmd)
        self.pump()

    def pump(self) -> None:
        """Lockstep: the in-process plant handles what was just sent (one tick)."""
        if self.plant is not None:
            self.plant.pump()

    def record(self, info, k, t_loop, cmd, batch) -> None:
        log, p, run = self.log, self.p, self.run
        _, tx = self.bus.take()
        if self.raw_frames and tx:
            batch.append(("/can/tx", t_loop, (records.frames_record, (t_loop, k, tx, cmd))))
        batch.append(("/timing", t_loop, records.timing_record(
            t_loop, k, info.lateness, self.clock.now() - info.wake, info.skipped, log.dropped)))
        log.log_many(batch)
        if log.error and not p.log_error_reported:
            p.log_error_reported = True
            run.warnings.append(f"log writer failed mid-run ({log.error}); control "
                                "continued, the log is incomplete")
        if run.status and k % self.status_every == 0:
            run.status_line(self.pipe, cmd, self.loop)
        if self.trigger is not None and k % self.lock_every == 0:
            run.event("phase_lock", self.trigger.event_text(), **self.trigger.summary())

    def record_steps(self, steps, k, t_loop, batch, state_name) -> None:
        """/sensors, /controller, /estimator for each control step (taken in run state
        `state_name`), and the traces."""
        for s in steps:
            m, c = s.m, s.cmd
            batch.append(("/sensors", t_loop, (records.sensor_record, (m, k, s.index))))
            batch.append(("/controller", t_loop, (records.controller_record,
                                                  (m, c, s.internals, k, s.index, state_name))))
            batch.append(("/estimator", t_loop,
                          (records.estimator_record, (m, s.internals, k))))
            self.traces.add(m, c.current_mA, k)
