# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune smc --actuator active --scenarios bench/tune/scenarios-0.4m.yaml --budget 3000 --workers 2 --out smc-active-0.4m.yaml --json
# shipped as controller/tuned/smc-active-0.4m.yaml
# target: smc --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 2 drops: heights 0.4 m x ms scale 1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 31.31 m/s^2 (0.4 m, ms nominal, seed 0), mean 31.26, max stroke 0.237 m, feasible on all
# date: 2026-12-24 19:31 UTC; optimiser seed 0, 1970 drops (budget 3000) in 31 generations, 5 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator active
smc:
  lambda: 17.7892
  k: 35.2559
  phi: 0.0901142
  ramp_s: 0.0551088
  travel_m: 0.247097
  handover_s: 0.012951
  anchor_delay_s: 0.000594204
