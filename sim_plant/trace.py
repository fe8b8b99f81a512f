"""The offline drop's trace row: `TRACE_KEYS` (one sample per control tick) and its column indices.

`TRACE_KEYS` is the one statement of the order; the `R_*` indices below are looked up in it, and
both row writers (`_rk4jit._fill_row`, which the compiled drop tick and run_drop's Python loop
share) address the row through them. Blocks (the six states, three accelerations, five sensor
readings) are contiguous; the checks at the end refuse a reordering that breaks that.
"""
from __future__ import annotations

TRACE_KEYS = ("t", "zq", "zms", "zmns", "vq", "vms", "vmns", "acc_mq", "acc_ms", "acc_mns",
              "stroke", "v_rel", "damper_force", "suspension_force", "tyre_force", "contact",
              "spool", "current_mA", "force_cmd_N", "energy_residual_J",
              "meas_acc_mq", "meas_acc_ms", "meas_acc_mns", "meas_force", "meas_stroke")
N_TRACE = len(TRACE_KEYS)

_STATE = ("zq", "zms", "zmns", "vq", "vms", "vmns")
_ACC = ("acc_mq", "acc_ms", "acc_mns")
_MEAS = ("meas_acc_mq", "meas_acc_ms", "meas_acc_mns", "meas_force", "meas_stroke")

R_T = TRACE_KEYS.index("t")
R_STATE = TRACE_KEYS.index(_STATE[0])      # first of the 6 states (x[0..5])
R_ACC = TRACE_KEYS.index(_ACC[0])          # first of the 3 kinematic accelerations
R_STROKE = TRACE_KEYS.index("stroke")
R_V_REL = TRACE_KEYS.index("v_rel")
R_DAMPER = TRACE_KEYS.index("damper_force")
R_SUSPENSION = TRACE_KEYS.index("suspension_force")
R_TYRE = TRACE_KEYS.index("tyre_force")
R_CONTACT = TRACE_KEYS.index("contact")
R_SPOOL = TRACE_KEYS.index("spool")
R_CURRENT = TRACE_KEYS.index("current_mA")
R_FORCE_CMD = TRACE_KEYS.index("force_cmd_N")
R_ENERGY = TRACE_KEYS.index("energy_residual_J")
R_MEAS = TRACE_KEYS.index(_MEAS[0])        # first of the 5 sensor readings

for _first, _block in ((R_STATE, _STATE), (R_ACC, _ACC), (R_MEAS, _MEAS)):
    if TRACE_KEYS[_first:_first + len(_block)] != _block:
        raise AssertionError(f"TRACE_KEYS: {_block} must stay contiguous, in this order")
