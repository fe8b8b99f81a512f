# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune semi-active --law pid-mq --budget 6000 --workers 2 --out semi-pid-mq.yaml --json
# shipped as controller/tuned/semi-active-pid-mq.yaml with the rig file sim_plant/rigs/tuned-semi-active-pid-mq.yaml
# target: semi-active (pid-mq) on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 60.58 m/s^2 (0.682 m, ms -10 %, seed 0), mean 42.95, max stroke 0.276 m, feasible on all
# date: 2026-12-18 03:11 UTC; optimiser seed 0, 5714 drops in 8 generations, 401 s
# use: bench-sim / bench-compare --config FILE --rig RIG; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller pid-mq --actuator semi-active
semi_active:
  preset_speed_mps: 1.70943
pid-mq:
  kp: 963.164
  ti: 0.0514662
  td: 0.0399768
  handover_s: 0.014268
