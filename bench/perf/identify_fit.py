"""Benchmark: bench-identify's fit of three logs (issue 13: under 30 s on this machine).

    python -m bench.perf.identify_fit [--repeat 2] [--dir DIR]

Makes three `bench-run --lockstep` drops from 0.4 m on a rig 20-40 % off the packaged default
(passive and pid-mq on the semi-active rig, 1.5 / 1.0 s; smc on the active actuator, 1.0 s: the
recovery tests' set), then times `procedure.identify` on them from the default start rig: the
whole identification (reading the logs, model-free estimates, fit, validation) and the fit
alone, with the number of simulations and the time of one. Prints figures, asserts nothing.
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import yaml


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
             model: str = "linear", inject: list | None = None,
             command_delay_s: float = 0.0) -> Path:
    """One lockstep drop from 0.4 m on the truth rig; returns its log.mcap."""
    root.mkdir(parents=True, exist_ok=True)
    rig = root / "truth.yaml"
    if not rig.exists():
        rig.write_text(yaml.safe_dump(truth_rig_doc()))
    cfg_path = root / f"{name}.yaml"
    cfg_path.write_text(yaml.safe_dump({
        "plant": {"rig": str(rig), "model": model, "command_delay_s": command_delay_s},
        "loop": {"duration_s": duration},
        "faults": {"inject": inject or []}}))
    from bench.config import load_config
    from bench.run import DropRun
    cfg = load_config(str(cfg_path))
    res = DropRun(cfg, 0.4, controller, actuator, root / name, lockstep=True).execute()
    return Path(res.log_path)


# the recovery tests' drop set: (name, controller, actuator, duration)
DROPS = (("passive", "passive", "semi-active", 1.5), ("pid", "pid-mq", "semi-active", 1.0),
         ("active", "smc", "active", 1.0))


def _make_logs(root: Path) -> list[str]:
    return [str(make_log(root, *d)) for d in DROPS]


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.perf.identify_fit")
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--dir", help="keep the logs here (default: a temporary folder)")
    a = p.parse_args(argv)
    from sim_plant.rig import load_rig

    from bench.identify import greybox, procedure
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.dir or tmp)
        root.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        paths = _make_logs(root)
        print(f"3 lockstep logs made in {time.perf_counter() - t0:.1f} s")
        start = load_rig(None)
        for k in range(a.repeat):
            t0, c0 = time.perf_counter(), time.process_time()
            idn = procedure.identify(paths, start)
            total, cpu = time.perf_counter() - t0, time.process_time() - c0
            f = idn.fit
            print(f"run {k + 1}: identify {total:.2f} s wall, {cpu:.2f} s CPU (fit {f.seconds:.2f} "
                  f"s wall, {f.nfev} evaluations of 3 simulated drops, {len(f.names)} "
                  f"parameters; reduced chi-square {f.reduced_chi2:.3f})")
        lg = idn.logs[1]
        t0, c0 = time.perf_counter(), time.process_time()
        for _ in range(10):
            greybox.simulate(start, lg)
        print(f"one simulated drop with the logged commands replayed ({lg.duration:.1f} s, "
              f"{lg.n} ticks): {(time.perf_counter() - t0) * 100:.1f} ms wall, "
              f"{(time.process_time() - c0) * 100:.1f} ms CPU")
    return 0


if __name__ == "__main__":
    sys.exit(main())
