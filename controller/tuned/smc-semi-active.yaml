# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune smc --actuator semi-active --budget 10000 --workers 2 --out smc-semi-active.yaml --json
# shipped as controller/tuned/smc-semi-active.yaml
# target: smc --actuator semi-active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 65.74 m/s^2 (0.682 m, ms -10 %, seed 0), mean 47.09, max stroke 0.242 m, feasible on all
# date: 2026-12-24 19:31 UTC; optimiser seed 0, 8064 drops (budget 10000) in 7 generations, 14 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator semi-active
smc:
  lambda: 17.0517
  k: 59.3867
  phi: 0.0136881
  ramp_s: 0.0362549
  travel_m: 0.22137
  handover_s: 0.00585608
  anchor_delay_s: 0.00561228
