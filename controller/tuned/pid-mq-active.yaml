# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune pid-mq --actuator active --workers 2 --out pid-mq-active-10k.yaml --json
# shipped as controller/tuned/pid-mq-active.yaml
# target: pid-mq --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 24 drops: heights 0.171, 0.4, 0.474, 0.682 m x ms scale 0.9, 1, 1.1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 61.86 m/s^2 (0.682 m, ms -10 %, seed 0), mean 42.20, max stroke 0.280 m, feasible on all
# date: 2026-12-18 03:30 UTC; optimiser seed 0, 9832 drops in 23 generations, 277 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller pid-mq --actuator active
pid-mq:
  kp: 50.1839
  ti: 4.93719
  td: 0.0212209
  handover_s: 0.00968828
