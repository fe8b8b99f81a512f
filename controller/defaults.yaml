# Default gains and limits of the control stack on the default rig (sim_plant/rigs/default.yaml),
# 1 kHz, through the estimator and the sensor models: see docs/controllers.md. The laws' gains are
# tuned over the drop envelope (below); the other sections are the hand tuning at 0.4 m.
# SI units, valve current in mA. A user config overrides any subset of these keys; unknown keys are
# errors. Forces are on ms, > 0 pushes ms up; u is the force added to the nominal passive damper.
impact:
  threshold_m: 0.001           # stroke above this = landed (the paper: stroke becomes positive);
                               # 4.5 sigma of the default LVDT noise (2.2e-4 m rms at 1 kHz)
  hysteresis_m: 0.0005         # samples in [threshold - hysteresis, threshold] hold the debounce run
  debounce: 2                  # consecutive samples above threshold
  acc_threshold_mps2: 29.43    # fallback: mns accelerometer above 3 g ...
  acc_fallback_delay_s: 0.015  # ... for this long without a stroke detection
estimator:
  crossover_hz: 30.0           # LVDT / double-integrated accelerometers complementary filter
  damping: 0.7
active:
  force_max_N: 3000.0          # stated limit of the ideal active actuator (the plant's is 6 kN)
  min_suspension_force_N: 0.0  # passive + active force on ms never below this (-1e9: no floor)
  relief_fraction: 0.75        # the force may relieve ms by at most this fraction of the nominal
                               # damper force at the impact speed (low drops: no wheel hop)
  stroke_guard_m: 0.0          # > 0: the force never lets ms + mq run past this stroke (0: off)
semi_active:
  valve_model: orifice         # orifice (the architecture's law) | table (measured CSV)
  table: ""                    # CSV for valve_model: table; "" = packaged controller/data/valve_table.csv
  v_eps_mps: 0.01              # inverse regularised below this |v_rel|
  preset_speed_mps: 2.8        # before impact v_rel is sensor noise: the spool is held where
                               # it emulates the nominal damper at this closing speed (0.4 m)
  slew_mA_per_s: 20000.0       # driver slew-rate limit above the dead band
  compensate_hysteresis: true
# The laws' gains: bench-tune over the envelope (bench/tune/scenarios-envelope.yaml: 0.171-0.682 m x
# ms -10/0/+10 % x 2 sensor seeds) on the active actuator, worst first peak of mq, hard constraints
# (no bounce, no end stop, stroke <= 0.28 m, first peak the largest, actuator bounds); one set for
# both actuators: the same gains pass `bench-tune check` on the semi-active valve too (feasible on
# all 24 drops). The section's tuned keys are copied from controller/tuned/<law>-active.yaml
# (its header: command, result, date); the keys it leaves out are the hand tuning's.
pid-ms:                        # bench-tune pid-ms --actuator active --budget 6000 (pid-ms-active)
  kp: 24.203                   # N per m/s^2 of error
  ti: 0.776253                 # s (.inf: no integral)
  td: 7.80448e-05              # s
  a: 0.1                       # derivative filter: Td p / (a Td p + 1)
  setpoint_mps2: 0.0           # desired kinematic acceleration of the fed-back mass
  window_periods: 1.0          # on for this many proper periods of mq from impact; 0: always
  handover_s: 0.0              # after the window, fade the force to passive over this time
pid-mq:                        # bench-tune pid-mq --actuator active (pid-mq-active)
  kp: 50.1839
  ti: 4.93719
  td: 0.0212209
  a: 0.1
  setpoint_mps2: 0.0
  window_periods: 1.0
  handover_s: 0.00968828
smc:                           # bench-tune smc --actuator active --budget 40000 (smc-active)
  lambda: 167.048              # 1/s, sliding surface s = de/dt + lambda e
  k: 56.8907                   # m/s^2, reaching gain
  phi: 0.0187379               # m/s, boundary layer
  ramp_s: 0.091318             # desired deceleration ramps in over this time
  travel_m: 0.172999           # ms travel from its start to rest in the desired trajectory
  use_f5: true                 # equivalent control's model term (eq. 17); false: eq. 19 as printed
  mode: windowed               # windowed (one proper period of mq from impact) | always
  window_periods: 1.0
  handover_s: 0.0293592
  end_at_rest: true            # windowed: also hand over once x2d has come to rest
  anchor: contact              # the trajectory starts anchor_delay_s after the tyre's contact
  anchor_delay_s: 0.00855815   # (passive until then) | detection: from the detection's state
