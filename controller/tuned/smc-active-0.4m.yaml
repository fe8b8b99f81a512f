# Controller config (over controller/defaults.yaml), written by bench-tune (dropbench): bench-tune smc --actuator active --scenarios bench/tune/scenarios-0.4m.yaml --budget 1500 --workers 2 --out smc-active-04.yaml --json
# shipped as controller/tuned/smc-active-0.4m.yaml
# target: smc --actuator active on rig sim_plant/rigs/default.yaml
# scenarios: 2 drops: heights 0.4 m x ms scale 1 x sensor seeds 0, 1
# objective: worst first peak of mq; hard constraints on every scenario: no bounce, stroke <= 0.28 m,
#   max |a_mq| after the window <= 1.005 x the first peak, actuator bounds
# result: worst 31.31 m/s^2 (0.4 m, ms nominal, seed 0), mean 31.26, max stroke 0.249 m, feasible on all
# date: 2026-12-18 03:19 UTC; optimiser seed 0, 1448 drops in 19 generations, 40 s
# use: bench-sim / bench-compare --config FILE; bench-campaign: a configuration's config: FILE; bench-run: as its config's controller: section; --controller smc --actuator active
smc:
  lambda: 83.3564
  k: 46.4435
  phi: 0.0874746
  ramp_s: 0.0653341
  travel_m: 0.24009
  handover_s: 0.020604
