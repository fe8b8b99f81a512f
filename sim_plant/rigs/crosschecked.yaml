# The default rig after the paper's cross-check on the bench: upper damping rate 7 % instead of 3 %.
# Everything else as the default rig (docs/physics.md).
name: crosschecked
gravity: 9.81
masses: {mq: 20.0, ms: 80.0, mns: 15.0}
upper: {f_q: 7.5, xi: 0.07}
suspension: {ks: 16000.0, xi_compression: 0.60, xi_extension: 0.90, stroke_max: 0.30}
tire: {kp: 250000.0}
endstop: {k: 2.0e+6, c: 2000.0}
limits: {drop_max: 0.76}
active: {force_max: 6000.0}
valve:
  i_deadband_mA: 4.0
  i_sat_mA: 40.0
  i_max_mA: 50.0
  hysteresis_mA: 1.0
  bandwidth_hz: 60.0
  damping: 0.7
  piston_area_m2: 1.0e-3
  area_open_m2: 2.0e-4
  area_min_m2: 4.0e-5
  rho_kg_m3: 870.0
  cd: 0.7
  base_xi_compression: 0.30
  base_xi_extension: 0.90
sensors:
  sample_rate_hz: 1000.0
  accelerometer: {range: 490.0, noise_density: 0.003, resolution: 0.015, bias: 0.05}
  force: {range: 20000.0, noise_density: 0.5, resolution: 1.0, bias: 2.0}
  stroke: {range: 0.35, noise_density: 1.0e-5, resolution: 1.0e-5, bias: 0.0}
nonlinear:
  tire_table: tire_default.csv
  tire_pressure_bar: 2.0
  c_low_compression: 1000.0
  c_low_extension: 1600.0
  k_high_compression: 250.0
  k_high_extension: 300.0
  v_knee: 0.3
  blowoff_force: 8000.0
  blowoff_slope: 500.0
  friction_N: 40.0
  friction_v: 0.01
  position_gain: 0.0
