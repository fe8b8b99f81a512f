"""Drop logs for the bench-identify tests: `bench-run --lockstep` (bench.run.DropRun, in-process,
deterministic) on a rig whose stiffness and damping differ from the packaged default by 20-40 %."""
from __future__ import annotations

from pathlib import Path

import yaml

from bench.config import load_config
from bench.run import DropRun

# The packaged default rig is the start rig; this one is the "real" rig the logs come from.
TRUTH = {"f_q": 9.0,                    # default 7.5 Hz   (+20 %)
         "xi_q": 0.04,                  # default 0.03     (+33 %)
         "ks": 21000.0,                 # default 16000    (+31 %)
         "xi_compression": 0.45,        # default 0.60     (-25 %)
         "xi_extension": 0.70,          # default 0.90     (-22 %)
         "base_xi_compression": 0.40,   # default 0.30     (+33 %)
         "base_xi_extension": 0.65,     # default 0.90     (-28 %)
         "kp": 320000.0}                # default 250000   (+28 %)

VALVE = {"i_deadband_mA": 4.0, "i_sat_mA": 40.0, "i_max_mA": 50.0, "hysteresis_mA": 1.0,
         "bandwidth_hz": 60.0, "damping": 0.7, "piston_area_m2": 1.0e-3, "area_open_m2": 2.0e-4,
         "area_min_m2": 4.0e-5, "rho_kg_m3": 870.0, "cd": 0.7}


def truth_rig_doc() -> dict:
    t = TRUTH
    return {"name": "truth", "masses": {"mq": 20.0, "ms": 80.0, "mns": 15.0},
            "upper": {"f_q": t["f_q"], "xi": t["xi_q"]},
            "suspension": {"ks": t["ks"], "xi_compression": t["xi_compression"],
                           "xi_extension": t["xi_extension"], "stroke_max": 0.3},
            "tire": {"kp": t["kp"]},
            "valve": {**VALVE, "base_xi_compression": t["base_xi_compression"],
                      "base_xi_extension": t["base_xi_extension"]}}


def make_log(root: Path, name: str, controller: str, actuator: str, duration: float = 1.0,
             model: str = "linear", inject: list | None = None) -> Path:
    """One lockstep drop from 0.4 m on the truth rig; returns its log.mcap."""
    root.mkdir(parents=True, exist_ok=True)
    rig = root / "truth.yaml"
    if not rig.exists():
        rig.write_text(yaml.safe_dump(truth_rig_doc()))
    cfg_path = root / f"{name}.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "plant": {"rig": str(rig), "model": model},
        "loop": {"duration_s": duration},
        "faults": {"inject": inject or []}}))
    cfg = load_config(str(cfg_path))
    res = DropRun(cfg, 0.4, controller, actuator, root / name, lockstep=True).execute()
    return Path(res.log_path)
