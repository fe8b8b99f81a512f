# Rig file, written by bench-tune (dropbench): bench-tune semi-active --law smc --workers 2 --out semi-active-smc.yaml --json
# shipped as sim_plant/rigs/tuned-semi-active-smc.yaml with the controller config controller/tuned/semi-active-smc.yaml
# target: semi-active (smc) on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 59.93 m/s^2 (0.682 m, ms -10 %, seed 1), mean 42.55, max stroke 0.278 m, feasible on all
# date: 2026-12-24 19:32 UTC; optimiser seed 0, 9999 drops (budget 10000) in 12 generations, 24 s
# use: --rig FILE (bench-sim, bench-run, bench-compare, bench-campaign)
name: default, bench-tune semi-active (smc)
gravity: 9.81
masses:
  mq: 20.0
  ms: 80.0
  mns: 15.0
upper:
  f_q: 7.5
  xi: 0.03
suspension:
  ks: 16000.0
  xi_compression: 0.6
  xi_extension: 0.9
  stroke_max: 0.3
tire:
  kp: 250000.0
endstop:
  k: 2000000.0
  c: 2000.0
limits:
  drop_max: 0.76
active:
  force_max: 6000.0
valve:
  i_deadband_mA: 4.0
  i_sat_mA: 40.0
  i_max_mA: 50.0
  hysteresis_mA: 1.0
  bandwidth_hz: 60.0
  damping: 0.7
  piston_area_m2: 0.001
  area_open_m2: 0.0002
  area_min_m2: 4.0e-05
  rho_kg_m3: 870.0
  cd: 0.7
  base_xi_compression: 0.238262
  base_xi_extension: 0.453369
sensors:
  sample_rate_hz: 1000.0
  accelerometer:
    range: 490.0
    noise_density: 0.003
    resolution: 0.015
    bias: 0.05
  force:
    range: 20000.0
    noise_density: 0.5
    resolution: 1.0
    bias: 2.0
  stroke:
    range: 0.35
    noise_density: 1.0e-05
    resolution: 1.0e-05
    bias: 0.0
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
