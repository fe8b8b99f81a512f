# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune pid-mq --actuator semi-active --budget 2500 --workers 2 --out pid-mq-semi.yaml --json
# shipped as controller/tuned/pid-mq-semi-active.yaml
# target: pid-mq --actuator semi-active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 65.75 m/s^2 (0.682 m, ms -10 %, seed 0), mean 46.74, max stroke 0.264 m, feasible on all
# date: 2026-12-18 03:14 UTC; optimiser seed 0, 1920 drops in 1 generations, 179 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller pid-mq --actuator semi-active
pid-mq:
  kp: 998.595
  ti: 1.26241
  td: 0.0211886
  handover_s: 0.00523563
