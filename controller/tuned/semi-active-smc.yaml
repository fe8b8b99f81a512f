# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune semi-active --law smc --workers 2 --out semi-smc.yaml --json
# shipped as controller/tuned/semi-active-smc.yaml with the rig file sim_plant/rigs/tuned-semi-active-smc.yaml
# target: semi-active (smc) on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 60.32 m/s^2 (0.682 m, ms -10 %, seed 1), mean 42.79, max stroke 0.265 m, feasible on all
# date: 2026-12-18 02:49 UTC; optimiser seed 0, 9939 drops in 15 generations, 579 s
# use: bench-sim / bench-compare --config FILE --rig RIG; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator semi-active
semi_active:
  preset_speed_mps: 0.282845
smc:
  lambda: 86.8867
  k: 54.8829
  phi: 0.0514935
  ramp_s: 0.0683777
  travel_m: 0.223676
