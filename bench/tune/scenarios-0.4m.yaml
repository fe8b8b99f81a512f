# 0.4 m only, nominal ms, both sensor seeds: the paper's drop
heights_m: [0.4]
ms_scale: [1.0]
seeds: [0, 1]
