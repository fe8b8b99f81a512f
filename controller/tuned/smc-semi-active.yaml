# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune smc --actuator semi-active --budget 2500 --workers 2 --out smc-semi.yaml --json
# shipped as controller/tuned/smc-semi-active.yaml
# target: smc --actuator semi-active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 65.76 m/s^2 (0.682 m, ms -10 %, seed 1), mean 46.78, max stroke 0.264 m, feasible on all
# date: 2026-12-18 03:16 UTC; optimiser seed 0, 2016 drops in 1 generations, 83 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator semi-active
smc:
  lambda: 56.4305
  k: 42.5891
  phi: 0.101375
  ramp_s: 0.0771677
  travel_m: 0.2607
  handover_s: 0.00369498
