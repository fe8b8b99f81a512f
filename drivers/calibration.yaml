# Identity calibration for the simulated plant (sim-plant sends SI values on the wire).
# For the real rig: one entry per channel from the calibration certificates.
channels:
  acc_mq:  {unit: m/s^2, serial: SIM-ACC-MQ,  date: 2026-12-13, gain: 1.0, offset: 0.0}
  acc_ms:  {unit: m/s^2, serial: SIM-ACC-MS,  date: 2026-12-13, gain: 1.0, offset: 0.0}
  acc_mns: {unit: m/s^2, serial: SIM-ACC-MNS, date: 2026-12-13, gain: 1.0, offset: 0.0}
  force:   {unit: N,     serial: SIM-LC,      date: 2026-12-13, gain: 1.0, offset: 0.0}
  stroke:  {unit: m,     serial: SIM-LVDT,    date: 2026-12-13, gain: 1.0, offset: 0.0}
