"""Inverse servo-valve model: target valve force + measured v_rel -> supply current (mA).

Two models of the valve's steady state, same interface (`force`, `f_closed`, `current_for`):

(a) `OrificeValve`: the law of docs/architecture.md. Spool y(i) = 0 in the dead band, linear to 1
    at i_sat; area A(y) = A_open - y (A_open - A_min); F = sign(v) K v^2 (1/A^2 - 1/A_open^2),
    K = rho Ap^3 / (2 cd^2). Inverse in closed form:
        A = (F / (K v^2) + 1/A_open^2)^(-1/2),  y = (A_open - A)/(A_open - A_min),
        i = i_db + y (i_sat - i_db)  for y > 0 (the dead band is jumped), 0 for F = 0.
(b) `TableValve`: a measured characterisation (CSV, current x |v| -> force magnitude), linear
    in current and in v^2 between points; each velocity column is made monotone in current (running maximum: a
    measurement's noise must not make the inverse jump) and inverted by a bracket search.

Near v = 0 the orifice force vanishes; the inverse uses max(|v|, v_eps) so a small force at a
tiny speed asks for a finite current (and is flagged unreachable if beyond the valve's range).

`CurrentShaper` then turns the wanted current into the command: limits [0, i_max], slew-rate limit
on the part above the dead band (the jump across the dead band is not slewed, the spool needs it),
optional compensation of the valve's hysteresis (a play operator of width h: step h/2 ahead in the
direction of change).
"""
from __future__ import annotations

import bisect
import csv
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

VALVE_KEYS = ("i_deadband_mA", "i_sat_mA", "i_max_mA", "hysteresis_mA", "piston_area_m2",
              "area_open_m2", "area_min_m2", "rho_kg_m3", "cd")


class ValveModelError(ValueError):
    """Bad valve parameters or table: the message names the key or the file/row."""


@dataclass(frozen=True, slots=True)
class ValveParams:
    i_deadband_mA: float
    i_sat_mA: float
    i_max_mA: float
    hysteresis_mA: float
    piston_area_m2: float
    area_open_m2: float
    area_min_m2: float
    rho_kg_m3: float
    cd: float

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], where: str = "valve") -> "ValveParams":
        """From the rig's `valve:` mapping (extra keys such as bandwidth_hz are ignored)."""
        if not isinstance(data, Mapping):
            raise ValveModelError(f"{where}: expected a mapping, got {type(data).__name__}")
        kw = {}
        for k in VALVE_KEYS:
            if k not in data:
                raise ValveModelError(f"{where}: {k}: missing key")
            v = data[k]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or v < 0:
                raise ValveModelError(f"{where}: {k}: expected a finite number >= 0, got {v!r}")
            kw[k] = float(v)
        p = cls(**kw)
        if not p.i_sat_mA > p.i_deadband_mA:
            raise ValveModelError(f"{where}: i_sat_mA: must be > i_deadband_mA")
        if not 0 < p.area_min_m2 < p.area_open_m2:
            raise ValveModelError(f"{where}: area_min_m2: must be in (0, area_open_m2)")
        for k in ("piston_area_m2", "rho_kg_m3", "cd", "i_max_mA"):
            if getattr(p, k) <= 0:
                raise ValveModelError(f"{where}: {k}: must be > 0")
        return p

    @property
    def K(self) -> float:
        return self.rho_kg_m3 * self.piston_area_m2 ** 3 / (2.0 * self.cd ** 2)


class OrificeValve:
    __slots__ = ("p", "v_eps", "_K", "_ao", "_span", "_inv_ao2", "_cmax", "_idb", "_ispan",
                 "_isat", "_driver_limited")

    def __init__(self, params: ValveParams, v_eps: float = 0.01):
        self.p = params
        self.v_eps = float(v_eps)
        self._K = params.K
        self._ao = params.area_open_m2
        self._span = params.area_open_m2 - params.area_min_m2
        self._inv_ao2 = 1.0 / (self._ao * self._ao)
        self._cmax = self._K * (1.0 / params.area_min_m2 ** 2 - self._inv_ao2)
        self._idb = params.i_deadband_mA
        self._isat = min(params.i_sat_mA, params.i_max_mA)
        self._ispan = params.i_sat_mA - params.i_deadband_mA
        self._driver_limited = self._isat < params.i_sat_mA   # i_max below full closure

    def f_closed(self, v_rel: float) -> float:
        """Largest added force magnitude at v_rel (valve closed as far as the driver allows)."""
        if self._driver_limited:
            return abs(self.force(self._isat, v_rel))
        return self._cmax * v_rel * v_rel

    def force(self, i_mA: float, v_rel: float) -> float:
        """Forward steady state (the same law as the plant's valve)."""
        if i_mA <= self._idb or v_rel == 0.0:
            return 0.0
        y = (i_mA - self._idb) / self._ispan
        if y > 1.0:
            y = 1.0
        a = self._ao - y * self._span
        return math.copysign(self._K * v_rel * v_rel * (1.0 / (a * a) - self._inv_ao2), v_rel)

    def current_for(self, force: float, v_rel: float) -> tuple[float, bool]:
        """Current (mA) giving `force` at v_rel in steady state; reachable=False if clipped."""
        if force == 0.0 or force != force:
            return 0.0, force == 0.0
        if v_rel != 0.0 and (force > 0.0) != (v_rel > 0.0):
            return 0.0, False  # the valve cannot push against the motion
        v = abs(v_rel)
        if v < self.v_eps:
            v = self.v_eps
        q = abs(force) / (self._K * v * v) + self._inv_ao2
        a = 1.0 / math.sqrt(q)
        y = (self._ao - a) / self._span
        reachable = abs(v_rel) >= self.v_eps
        if y > 1.0:
            y, reachable = 1.0, False
        i = self._idb + y * self._ispan
        if i > self._isat:
            i, reachable = self._isat, False
        return i, reachable


class TableValve:
    """Measured characterisation: rows = currents (mA, ascending), columns = |v| (m/s, ascending),
    cells = added force magnitude (N). CSV: header `current_mA,<v1>,<v2>,...`."""

    __slots__ = ("currents", "speeds", "forces", "v_eps", "i_max", "source")

    def __init__(self, currents, speeds, forces, v_eps: float = 0.01, i_max: float = math.inf,
                 source: str = "valve table"):
        src = source
        if len(currents) < 2 or len(speeds) < 2:
            raise ValveModelError(f"{src}: need at least 2 currents and 2 speeds")
        for name, seq in (("current", currents), ("speed", speeds)):
            if any(not math.isfinite(x) or x < 0 for x in seq):
                raise ValveModelError(f"{src}: {name} values must be finite and >= 0")
            if any(b <= a for a, b in zip(seq, seq[1:])):
                raise ValveModelError(f"{src}: {name} values must be strictly ascending")
        if len(forces) != len(currents) or any(len(r) != len(speeds) for r in forces):
            raise ValveModelError(f"{src}: force grid must be {len(currents)} x {len(speeds)}")
        for i, row in enumerate(forces):
            for j, f in enumerate(row):
                if not math.isfinite(f) or f < 0:
                    raise ValveModelError(f"{src}: row {i + 1} (current {currents[i]!r}), "
                                          f"column {j + 1}: force must be finite and >= 0, got {f!r}")
        # monotone envelope in current, per speed column
        cols = []
        for j in range(len(speeds)):
            col, run = [], 0.0
            for i in range(len(currents)):
                run = max(run, float(forces[i][j]))
                col.append(run)
            cols.append(col)
        self.currents = [float(c) for c in currents]
        self.speeds = [float(s) for s in speeds]
        self.forces = cols  # forces[j][i]: column-major, monotone in i
        self.v_eps = float(v_eps)
        self.i_max = min(float(i_max), self.currents[-1])
        self.source = src

    @classmethod
    def from_csv(cls, path: str | Path, **kw) -> "TableValve":
        path = Path(path)
        try:
            with path.open(newline="") as fh:
                rows = [r for r in csv.reader(fh) if r and not r[0].lstrip().startswith("#")]
        except OSError as e:
            raise ValveModelError(f"{path}: cannot read valve table: {e.strerror or e}") from None
        if len(rows) < 3:
            raise ValveModelError(f"{path}: need a header and at least 2 rows")
        try:
            speeds = [float(x) for x in rows[0][1:]]
        except ValueError:
            raise ValveModelError(f"{path}: row 1: header must be current_mA,<speed m/s>...") \
                from None
        currents, forces = [], []
        for n, r in enumerate(rows[1:], start=2):
            if len(r) != len(speeds) + 1:
                raise ValveModelError(f"{path}: row {n}: expected {len(speeds) + 1} fields, "
                                      f"got {len(r)}")
            try:
                vals = [float(x) for x in r]
            except ValueError:
                raise ValveModelError(f"{path}: row {n}: not a number in {r!r}") from None
            currents.append(vals[0])
            forces.append(vals[1:])
        return cls(currents, speeds, forces, source=str(path), **kw)

    def _f_at(self, i: int, j: int, w: float, v: float) -> float:
        fj, fk = self.forces[j][i], self.forces[j + 1][i]
        f = fj + w * (fk - fj)
        sp0 = self.speeds[0]
        if v < sp0 and sp0 > 0.0:
            f *= (v / sp0) ** 2  # below the first measured speed: orifice-like v^2 to zero
        elif v > self.speeds[-1]:
            f *= (v / self.speeds[-1]) ** 2  # beyond the table: quadratic extrapolation
        return f

    def _column(self, v: float) -> tuple[int, float]:
        """Bracketing speed columns and the weight, linear in v^2 (exact for an orifice law)."""
        sp = self.speeds
        if v <= sp[0]:
            return 0, 0.0
        if v >= sp[-1]:
            return len(sp) - 2, 1.0
        j = bisect.bisect_right(sp, v) - 1
        a, b = sp[j] * sp[j], sp[j + 1] * sp[j + 1]
        return j, (v * v - a) / (b - a)

    def force(self, i_mA: float, v_rel: float) -> float:
        if v_rel == 0.0:
            return 0.0
        v = abs(v_rel)
        j, w = self._column(v)
        cur = self.currents
        i = self.i_max if i_mA > self.i_max else i_mA
        if i <= cur[0]:
            k, u = 0, 0.0
        elif i >= cur[-1]:
            k, u = len(cur) - 2, 1.0
        else:
            k = bisect.bisect_right(cur, i) - 1
            u = (i - cur[k]) / (cur[k + 1] - cur[k])
        f0, f1 = self._f_at(k, j, w, v), self._f_at(k + 1, j, w, v)
        return math.copysign(f0 + u * (f1 - f0), v_rel)

    def f_closed(self, v_rel: float) -> float:
        return abs(self.force(self.i_max, v_rel)) if v_rel != 0.0 else 0.0

    def current_for(self, force: float, v_rel: float) -> tuple[float, bool]:
        if force == 0.0 or force != force:
            return 0.0, force == 0.0
        if v_rel != 0.0 and (force > 0.0) != (v_rel > 0.0):
            return 0.0, False
        v = abs(v_rel)
        reachable = v >= self.v_eps
        if v < self.v_eps:
            v = self.v_eps
        target = abs(force)
        j, w = self._column(v)
        cur = self.currents
        if target <= self._f_at(0, j, w, v):
            return cur[0], reachable
        if target > self.f_closed(v):
            return self.i_max, False
        # bisection on the monotone column: first row whose force reaches the target
        lo, hi = 0, len(cur) - 1
        while hi - lo > 1:
            mid = (lo + hi) >> 1
            if self._f_at(mid, j, w, v) >= target:
                hi = mid
            else:
                lo = mid
        f0, f1 = self._f_at(lo, j, w, v), self._f_at(hi, j, w, v)
        i = cur[lo] + (target - f0) / (f1 - f0) * (cur[hi] - cur[lo]) if f1 > f0 else cur[hi]
        return min(i, self.i_max), reachable


class CurrentShaper:
    """Wanted current -> commanded current: limits, slew rate, hysteresis compensation."""

    __slots__ = ("i_db", "i_max", "slew", "half_h", "i_out", "i_model")

    def __init__(self, i_deadband_mA: float, i_max_mA: float, slew_mA_per_s: float = math.inf,
                 hysteresis_mA: float = 0.0, compensate_hysteresis: bool = True):
        self.i_db = float(i_deadband_mA)
        self.i_max = float(i_max_mA)
        self.slew = float(slew_mA_per_s)
        self.half_h = 0.5 * float(hysteresis_mA) if compensate_hysteresis else 0.0
        self.reset()

    def reset(self) -> None:
        self.i_out = 0.0     # last command
        self.i_model = 0.0   # model of the current the spool acts on (after the play)

    def step(self, i_want: float, dt: float) -> float:
        if not i_want > 0.0:  # also NaN: de-energise
            self.i_out = self.i_model = 0.0
            return 0.0
        if i_want > self.i_max:
            i_want = self.i_max
        # slew on the part above the dead band (the spool's useful range)
        prev = self.i_model - self.i_db if self.i_model > self.i_db else 0.0
        want = i_want - self.i_db if i_want > self.i_db else 0.0
        step = self.slew * dt
        if want > prev + step:
            want = prev + step
        elif want < prev - step:
            want = prev - step
        i_eff = self.i_db + want if want > 0.0 else min(i_want, self.i_db)
        h = self.half_h
        if i_eff > self.i_model:
            out = i_eff + h
        elif i_eff < self.i_model:
            out = i_eff - h
        else:
            out = self.i_out
        self.i_model = i_eff
        if out > self.i_max:
            out = self.i_max
        elif out < 0.0:
            out = 0.0
        self.i_out = out
        return out
