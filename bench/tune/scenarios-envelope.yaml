# The default tuning envelope of bench-tune (issue 15), written out: what no --scenarios means.
heights_m: [0.171, 0.4, 0.474, 0.682]
ms_scale: [0.9, 1.0, 1.1]       # the plant's ms; the controller's model keeps the nominal
seeds: [0, 1]                   # sensor-noise seeds
after_impact_s: 0.5             # simulated time after the impact
