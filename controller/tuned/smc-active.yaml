# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune smc --actuator active --budget 40000 --workers 2 --out smc-active.yaml --json
# shipped as controller/tuned/smc-active.yaml
# target: smc --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 80.36 m/s^2 (0.682 m, ms +10 %, seed 0), mean 54.45, max stroke 0.209 m, feasible on all
# date: 2026-12-24 19:31 UTC; optimiser seed 0, 39935 drops (budget 40000) in 122 generations, 103 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator active
smc:
  lambda: 167.048
  k: 56.8907
  phi: 0.0187379
  ramp_s: 0.091318
  travel_m: 0.172999
  handover_s: 0.0293592
  anchor_delay_s: 0.00855815
