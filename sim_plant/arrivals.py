"""Valve commands in transit: each acts from the substep of the tick in which it arrived.

A rig's valve amplifier applies a current when the frame arrives, not at the plant's next sample;
the simulated plant keeps the arrival time of every command (`add`) and, when it integrates a
tick, splits it at their substeps (`due`, for `stepper.Plant.step(..., then=...)`). Commands that
arrive after the tick's span wait for the next.
"""
from __future__ import annotations

import math


class Arrivals:
    def __init__(self):
        self.pending: list[tuple] = []  # (arrival time, command), in arrival order

    def add(self, t: float, cmd) -> None:
        self.pending.append((t, cmd))

    def clear(self) -> None:
        self.pending.clear()

    def due(self, start: float | None, span: float, n: int) -> list:
        """(substep, command) of the commands that arrived before `start + span`, in order: the
        substep of n (each span / n long) that holds the arrival, 0 for one before `start`.
        `start` None: every pending command, from substep 0."""
        pending = self.pending
        if start is None:
            out = [(0, c) for _, c in pending]
            pending.clear()
            return out
        h = span / n
        end = start + span - 1e-12
        out = []
        while pending and pending[0][0] < end:
            t, cmd = pending.pop(0)
            # (1e-9: an arrival computed as start + j * h lands in substep j, not j - 1)
            out.append((min(max(int(math.floor((t - start) / h + 1e-9)), 0), n), cmd))
        return out
