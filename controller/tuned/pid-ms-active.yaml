# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune pid-ms --actuator active --budget 6000 --workers 2 --out pid-ms-active.yaml --json
# shipped as controller/tuned/pid-ms-active.yaml
# target: pid-ms --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 82.82 m/s^2 (0.682 m, ms -10 %, seed 1), mean 59.70, max stroke 0.223 m, feasible on all
# date: 2026-12-18 03:04 UTC; optimiser seed 0, 5040 drops in 4 generations, 151 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller pid-ms --actuator active
pid-ms:
  kp: 24.203
  ti: 0.776253
  td: 7.80448e-05
