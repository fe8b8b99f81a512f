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

The arithmetic is functions on a parameter block (`VP_*` slots at offset `po`) and, for the table,
its arrays; the shaper's on a state block (`SH_*`) too: the classes run them on their own vectors,
the control stack on its own, compiled.
"""
from __future__ import annotations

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


# The valve model's parameter block: the kind, then the orifice's constants (a table model's
# numbers are its arrays: currents, speeds, forces[speed][current]).
(VP_KIND, VP_V_EPS, VP_I_MAX, VP_K, VP_AO, VP_SPAN, VP_INV_AO2, VP_CMAX, VP_IDB, VP_ISAT,
 VP_ISPAN, VP_DRIVER_LIMITED) = range(12)
VP_SIZE = 12
KIND_ORIFICE, KIND_TABLE = 0.0, 1.0
# (currents, speeds, forces) where no table is used (orifice model, active actuator): the
# compiled functions take the same array types on every path
NO_TABLE = ([0.0, 1.0], [0.0, 1.0], [[0.0, 0.0], [0.0, 0.0]])


def _orifice_force(p, po, i_mA, v_rel):
    if i_mA <= p[po + VP_IDB] or v_rel == 0.0:
        return 0.0
    y = (i_mA - p[po + VP_IDB]) / p[po + VP_ISPAN]
    if y > 1.0:
        y = 1.0
    a = p[po + VP_AO] - y * p[po + VP_SPAN]
    return math.copysign(p[po + VP_K] * v_rel * v_rel * (1.0 / (a * a) - p[po + VP_INV_AO2]),
                         v_rel)


def _orifice_current_for(p, po, force, v_rel):
    if force == 0.0 or force != force:
        return 0.0, force == 0.0
    if v_rel != 0.0 and (force > 0.0) != (v_rel > 0.0):
        return 0.0, False  # the valve cannot push against the motion
    v_eps = p[po + VP_V_EPS]
    v = abs(v_rel)
    if v < v_eps:
        v = v_eps
    q = abs(force) / (p[po + VP_K] * v * v) + p[po + VP_INV_AO2]
    a = 1.0 / math.sqrt(q)
    y = (p[po + VP_AO] - a) / p[po + VP_SPAN]
    reachable = abs(v_rel) >= v_eps
    if y > 1.0:
        y, reachable = 1.0, False
    i = p[po + VP_IDB] + y * p[po + VP_ISPAN]
    if i > p[po + VP_ISAT]:
        i, reachable = p[po + VP_ISAT], False
    return i, reachable


def _bracket(seq, x):
    """The last k with seq[k] <= x (seq ascending, seq[0] <= x): bisect_right - 1."""
    lo, hi = 0, len(seq)
    while lo < hi:
        mid = (lo + hi) >> 1
        if x < seq[mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo - 1


def _table_f_at(sp, tf, i, j, w, v):
    fj, fk = tf[j][i], tf[j + 1][i]
    f = fj + w * (fk - fj)
    # q * q, not q ** 2: numba computes a square as a product, Python's pow differs in the
    # last bit now and then
    sp0, spn = sp[0], sp[len(sp) - 1]
    if v < sp0 and sp0 > 0.0:
        q = v / sp0
        f *= q * q  # below the first measured speed: orifice-like v^2 to zero
    elif v > spn:
        q = v / spn
        f *= q * q  # beyond the table: quadratic extrapolation
    return f


def _table_column(sp, v):
    """Bracketing speed columns and the weight, linear in v^2 (exact for an orifice law)."""
    last = len(sp) - 1
    if v <= sp[0]:
        return 0, 0.0
    if v >= sp[last]:
        return last - 1, 1.0
    j = _bracket(sp, v)
    a, b = sp[j] * sp[j], sp[j + 1] * sp[j + 1]
    return j, (v * v - a) / (b - a)


def _table_force(p, po, tc, sp, tf, i_mA, v_rel):
    if v_rel == 0.0:
        return 0.0
    v = abs(v_rel)
    j, w = _table_column(sp, v)
    i_max = p[po + VP_I_MAX]
    i = i_max if i_mA > i_max else i_mA
    last = len(tc) - 1
    if i <= tc[0]:
        k, u = 0, 0.0
    elif i >= tc[last]:
        k, u = last - 1, 1.0
    else:
        k = _bracket(tc, i)
        u = (i - tc[k]) / (tc[k + 1] - tc[k])
    f0, f1 = _table_f_at(sp, tf, k, j, w, v), _table_f_at(sp, tf, k + 1, j, w, v)
    return math.copysign(f0 + u * (f1 - f0), v_rel)


def _table_current_for(p, po, tc, sp, tf, force, v_rel):
    if force == 0.0 or force != force:
        return 0.0, force == 0.0
    if v_rel != 0.0 and (force > 0.0) != (v_rel > 0.0):
        return 0.0, False
    v_eps, i_max = p[po + VP_V_EPS], p[po + VP_I_MAX]
    v = abs(v_rel)
    reachable = v >= v_eps
    if v < v_eps:
        v = v_eps
    target = abs(force)
    j, w = _table_column(sp, v)
    if target <= _table_f_at(sp, tf, 0, j, w, v):
        return tc[0], reachable
    if target > valve_f_closed(p, po, tc, sp, tf, v):
        return i_max, False
    # bisection on the monotone column: first row whose force reaches the target
    lo, hi = 0, len(tc) - 1
    while hi - lo > 1:
        mid = (lo + hi) >> 1
        if _table_f_at(sp, tf, mid, j, w, v) >= target:
            hi = mid
        else:
            lo = mid
    f0, f1 = _table_f_at(sp, tf, lo, j, w, v), _table_f_at(sp, tf, hi, j, w, v)
    i = tc[lo] + (target - f0) / (f1 - f0) * (tc[hi] - tc[lo]) if f1 > f0 else tc[hi]
    return (i if i < i_max else i_max), reachable


def valve_force(p, po, tc, sp, tf, i_mA, v_rel):
    """Forward steady state: the added force at current i_mA and v_rel."""
    if p[po + VP_KIND] == KIND_ORIFICE:
        return _orifice_force(p, po, i_mA, v_rel)
    return _table_force(p, po, tc, sp, tf, i_mA, v_rel)


def valve_f_closed(p, po, tc, sp, tf, v_rel):
    """Largest added force magnitude at v_rel (valve closed as far as the driver allows)."""
    if p[po + VP_KIND] == KIND_ORIFICE:
        if p[po + VP_DRIVER_LIMITED] != 0.0:
            return abs(_orifice_force(p, po, p[po + VP_ISAT], v_rel))
        return p[po + VP_CMAX] * v_rel * v_rel
    return abs(_table_force(p, po, tc, sp, tf, p[po + VP_I_MAX], v_rel)) if v_rel != 0.0 else 0.0


def valve_current_for(p, po, tc, sp, tf, force, v_rel):
    """Current (mA) giving `force` at v_rel in steady state; reachable=False if clipped."""
    if p[po + VP_KIND] == KIND_ORIFICE:
        return _orifice_current_for(p, po, force, v_rel)
    return _table_current_for(p, po, tc, sp, tf, force, v_rel)


class _ValveModel:
    """A valve model on its own parameter block and arrays (`valve_*` above)."""

    __slots__ = ("vp", "tc", "sp", "tf")

    def force(self, i_mA: float, v_rel: float) -> float:
        return valve_force(self.vp, 0, self.tc, self.sp, self.tf, i_mA, v_rel)

    def f_closed(self, v_rel: float) -> float:
        return valve_f_closed(self.vp, 0, self.tc, self.sp, self.tf, v_rel)

    def current_for(self, force: float, v_rel: float) -> tuple[float, bool]:
        return valve_current_for(self.vp, 0, self.tc, self.sp, self.tf, force, v_rel)

    v_eps = property(lambda self: self.vp[VP_V_EPS])


class OrificeValve(_ValveModel):
    __slots__ = ("p",)

    def __init__(self, params: ValveParams, v_eps: float = 0.01):
        self.p = params
        vp = self.vp = [0.0] * VP_SIZE
        vp[VP_KIND], vp[VP_V_EPS] = KIND_ORIFICE, float(v_eps)
        vp[VP_K] = params.K
        vp[VP_AO] = params.area_open_m2
        vp[VP_SPAN] = params.area_open_m2 - params.area_min_m2
        vp[VP_INV_AO2] = 1.0 / (vp[VP_AO] * vp[VP_AO])
        vp[VP_CMAX] = vp[VP_K] * (1.0 / params.area_min_m2 ** 2 - vp[VP_INV_AO2])
        vp[VP_IDB] = params.i_deadband_mA
        vp[VP_ISAT] = vp[VP_I_MAX] = min(params.i_sat_mA, params.i_max_mA)
        vp[VP_ISPAN] = params.i_sat_mA - params.i_deadband_mA
        vp[VP_DRIVER_LIMITED] = float(vp[VP_ISAT] < params.i_sat_mA)  # i_max below full closure
        self.tc, self.sp, self.tf = NO_TABLE


class TableValve(_ValveModel):
    """Measured characterisation: rows = currents (mA, ascending), columns = |v| (m/s, ascending),
    cells = added force magnitude (N). CSV: header `current_mA,<v1>,<v2>,...`."""

    __slots__ = ("source",)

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
        self.tc = [float(c) for c in currents]
        self.sp = [float(s) for s in speeds]
        self.tf = cols  # forces[j][i]: column-major, monotone in i
        vp = self.vp = [0.0] * VP_SIZE
        vp[VP_KIND], vp[VP_V_EPS] = KIND_TABLE, float(v_eps)
        vp[VP_I_MAX] = min(float(i_max), self.tc[-1])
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

    currents = property(lambda self: self.tc)
    speeds = property(lambda self: self.sp)
    forces = property(lambda self: self.tf, doc="forces[j][i]: speed j, current i")
    i_max = property(lambda self: self.vp[VP_I_MAX])


(SH_I_OUT, SH_I_MODEL) = range(2)
SH_SIZE = 2
SHP_I_DB, SHP_I_MAX, SHP_SLEW, SHP_HALF_H = range(4)
SHP_SIZE = 4


def shaper_params(p, po: int, i_deadband_mA: float, i_max_mA: float, slew_mA_per_s: float,
                  hysteresis_mA: float, compensate_hysteresis: bool) -> None:
    p[po + SHP_I_DB] = float(i_deadband_mA)
    p[po + SHP_I_MAX] = float(i_max_mA)
    p[po + SHP_SLEW] = float(slew_mA_per_s)
    p[po + SHP_HALF_H] = 0.5 * float(hysteresis_mA) if compensate_hysteresis else 0.0


def shaper_reset(s, so: int) -> None:
    s[so + SH_I_OUT] = 0.0     # last command
    s[so + SH_I_MODEL] = 0.0   # model of the current the spool acts on (after the play)


def shaper_step(s, so, p, po, i_want, dt):
    if not i_want > 0.0:  # also NaN: de-energise
        s[so + SH_I_OUT] = s[so + SH_I_MODEL] = 0.0
        return 0.0
    i_db, i_max = p[po + SHP_I_DB], p[po + SHP_I_MAX]
    if i_want > i_max:
        i_want = i_max
    # slew on the part above the dead band (the spool's useful range)
    i_model = s[so + SH_I_MODEL]
    prev = i_model - i_db if i_model > i_db else 0.0
    want = i_want - i_db if i_want > i_db else 0.0
    step = p[po + SHP_SLEW] * dt
    if want > prev + step:
        want = prev + step
    elif want < prev - step:
        want = prev - step
    i_eff = i_db + want if want > 0.0 else (i_want if i_want < i_db else i_db)
    h = p[po + SHP_HALF_H]
    if i_eff > i_model:
        out = i_eff + h
    elif i_eff < i_model:
        out = i_eff - h
    else:
        out = s[so + SH_I_OUT]
    s[so + SH_I_MODEL] = i_eff
    if out > i_max:
        out = i_max
    elif out < 0.0:
        out = 0.0
    s[so + SH_I_OUT] = out
    return out


class CurrentShaper:
    """Wanted current -> commanded current: limits, slew rate, hysteresis compensation."""

    __slots__ = ("s", "p")

    def __init__(self, i_deadband_mA: float, i_max_mA: float, slew_mA_per_s: float = math.inf,
                 hysteresis_mA: float = 0.0, compensate_hysteresis: bool = True):
        self.p = [0.0] * SHP_SIZE
        shaper_params(self.p, 0, i_deadband_mA, i_max_mA, slew_mA_per_s, hysteresis_mA,
                      compensate_hysteresis)
        self.s = [0.0] * SH_SIZE

    def reset(self) -> None:
        shaper_reset(self.s, 0)

    def step(self, i_want: float, dt: float) -> float:
        return shaper_step(self.s, 0, self.p, 0, i_want, dt)

    i_out = property(lambda self: self.s[SH_I_OUT])
    i_model = property(lambda self: self.s[SH_I_MODEL])
