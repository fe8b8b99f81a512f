# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune pid-mq --actuator active --scenarios bench/tune/scenarios-0.4m.yaml --budget 1500 --workers 2 --out pid-mq-active-04.yaml --json
# shipped as controller/tuned/pid-mq-active-0.4m.yaml
# target: pid-mq --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 2 drops: heights 0.4 m x ms scale 1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 32.76 m/s^2 (0.4 m, ms nominal, seed 1), mean 32.75, max stroke 0.254 m, feasible on all
# date: 2026-12-18 03:18 UTC; optimiser seed 0, 1451 drops in 25 generations, 42 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller pid-mq --actuator active
pid-mq:
  kp: 167.852
  ti: 1.04106
  td: 0.0798969
  handover_s: 0.0298645
