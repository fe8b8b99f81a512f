# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune semi-active --law smc --workers 2 --out semi-active-smc.yaml --json
# shipped as controller/tuned/semi-active-smc.yaml with the rig file sim_plant/rigs/tuned-semi-active-smc.yaml
# target: semi-active (smc) on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 59.93 m/s^2 (0.682 m, ms -10 %, seed 1), mean 42.55, max stroke 0.278 m, feasible on all
# date: 2026-12-24 19:32 UTC; optimiser seed 0, 9999 drops (budget 10000) in 12 generations, 24 s
# use: bench-sim / bench-compare --config FILE --rig RIG; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator semi-active
semi_active:
  preset_speed_mps: 3.17997
smc:
  lambda: 6.90376
  k: 26.533
  phi: 0.138183
  ramp_s: 0.145245
  travel_m: 0.267899
  handover_s: 0.0171907
  anchor_delay_s: 0.00494071
