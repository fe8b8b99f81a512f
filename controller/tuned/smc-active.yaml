# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune smc --actuator active --budget 6000 --workers 2 --out smc-active.yaml --json
# shipped as controller/tuned/smc-active.yaml
# target: smc --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 90.09 m/s^2 (0.682 m, ms -10 %, seed 0), mean 64.55, max stroke 0.206 m, feasible on all
# date: 2026-12-18 03:01 UTC; optimiser seed 0, 5742 drops in 10 generations, 301 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator active
smc:
  lambda: 5.81704
  k: 37.5141
  phi: 0.136761
  ramp_s: 0.0796148
  travel_m: 0.16525
