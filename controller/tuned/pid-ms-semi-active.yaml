# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune pid-ms --actuator semi-active --budget 2500 --workers 2 --out pid-ms-semi.yaml --json
# shipped as controller/tuned/pid-ms-semi-active.yaml
# target: pid-ms --actuator semi-active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 65.75 m/s^2 (0.682 m, ms -10 %, seed 0), mean 46.75, max stroke 0.265 m, feasible on all
# date: 2026-12-18 03:17 UTC; optimiser seed 0, 1920 drops in 1 generations, 59 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller pid-ms --actuator semi-active
pid-ms:
  kp: 910.163
  ti: 0.0166009
  td: 0.00563171
  handover_s: 0.0186168
