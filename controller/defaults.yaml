# Default gains and limits of the control stack, tuned on the default rig (sim_plant/rigs/default.yaml)
# at 0.4 m, 1 kHz, through the estimator and the sensor models: see docs/controllers.md.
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
pid-ms:                        # tuned for its own objective: min |acc ms| over the first period
  kp: 80.0                     # N per m/s^2 of error
  ti: 0.05                     # s (.inf: no integral)
  td: 0.0                      # s
  a: 0.1                       # derivative filter: Td p / (a Td p + 1)
  setpoint_mps2: 0.0           # desired kinematic acceleration of the fed-back mass
  window_periods: 1.0          # on for this many proper periods of mq from impact; 0: always
  handover_s: 0.0              # after the window, fade the force to passive over this time
pid-mq:                        # tuned for min first peak of acc mq
  kp: 240.0
  ti: 0.3
  td: 0.04
  a: 0.1
  setpoint_mps2: 0.0
  window_periods: 1.0
  handover_s: 0.0
smc:
  lambda: 50.0                 # 1/s, sliding surface s = de/dt + lambda e
  k: 30.0                      # m/s^2, reaching gain
  phi: 0.05                    # m/s, boundary layer
  ramp_s: 0.09                 # desired deceleration ramps in over this time
  travel_m: 0.25               # ms travel from impact to rest in the desired trajectory
  use_f5: true                 # equivalent control's model term (eq. 17); false: eq. 19 as printed
  mode: windowed               # windowed (one proper period of mq from impact) | always
  window_periods: 1.0
  handover_s: 0.0
  end_at_rest: true            # windowed: also hand over once x2d has come to rest
