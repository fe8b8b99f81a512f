"""One campaign drop through the loop (lockstep / realtime / rig): bench.run.DropRun, as bench-run.

The drop's bench config is the campaign's `bench_config` (null: bench/default.yaml) with the
configuration's controller config, the drop's sensor-noise seed (simulated plant), its fault
injection and its rig. A rig with overrides is written into the drop's run folder (rig.yaml):
the run folder describes itself, and the override semantics are bench.sweep's (checked).
"""
from __future__ import annotations

import copy
import time
from pathlib import Path

import numpy as np
import yaml

from bench.sweep.cases import apply_rig_overrides, controller_config, window_figures
from drivers.calibration import G

from .file import Campaign


def _one_line(e: BaseException) -> str:
    msg = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


class LoopDrop:
    def __init__(self, c: Campaign, out: Path, confirm=None, live=None):
        from bench.config import load_config
        self.c, self.out, self.confirm, self.live = c, Path(out), confirm, live
        self.base = load_config(c.bench_config)
        self.stopped: str | None = None
        self._run = None
        self._declined = False

    def interrupt(self, signame: str) -> None:
        run = self._run
        if run is not None:
            run.interrupt(signame)

    def run_dir(self, d: dict) -> Path:
        return (self.out / "runs" / d["configuration"]
                / f"{d['height_m']:g}m-{d['repeat'] + 1:03d}")

    def config_for(self, d: dict, run_dir: Path) -> dict:
        conf = self.c.config(d["configuration"])
        cfg = copy.deepcopy(self.base)
        cfg["controller"] = controller_config(conf["config"], conf["config_overrides"])
        cfg["faults"]["inject"] = list(conf["faults"])
        cfg["loop"]["lockstep"] = self.c.mode == "lockstep"
        if cfg["plant"] is not None:
            cfg["plant"]["seed"] = d["seed"]
        rig = conf["rig"]
        if conf["rig_overrides"]:
            rig = write_rig(conf["rig"], conf["rig_overrides"], run_dir / "rig.yaml")
        if rig is not None:
            cfg["rig"] = rig
            if cfg["plant"] is not None:
                cfg["plant"]["rig"] = rig
        return cfg

    def run(self, d: dict, line: str) -> dict | None:
        """The drop's index row, or None if it was interrupted / the release declined."""
        from bench.run import DropRun
        conf = self.c.config(d["configuration"])
        rd = self.run_dir(d)
        row = {**d, "controller": conf["controller"], "actuator": conf["actuator"],
               "run_dir": str(rd), "log": None}
        t0 = time.perf_counter()
        self._declined = False
        try:
            rd.mkdir(parents=True, exist_ok=True)
            cfg = self.config_for(d, rd)
            run = DropRun(cfg, d["height_m"], conf["controller"], conf["actuator"], rd,
                          lockstep=self.c.mode == "lockstep",
                          confirm=self._asker(line) if self.confirm else None,
                          log_tee=self.live)
            self._run = run
            res = run.execute()
        except Exception as e:  # noqa: BLE001 - refused run, plant died...: recorded, go on
            return {**row, "outcome": "error", "reason": _one_line(e)[:300],
                    "wall_s": time.perf_counter() - t0}
        finally:
            self._run = None
        if res.outcome == "interrupted" or self._declined:
            self.stopped = ("the operator declined the release" if self._declined
                            else f"interrupted ({res.interrupted})")
            return None
        row.update(_metrics(res, run))
        row["log"] = str(res.log_path)
        row["wall_s"] = time.perf_counter() - t0
        if res.outcome == "ok":
            row.update(outcome="ok", reason=None)
        else:
            msg = res.faults[0]["message"] if res.faults else res.outcome
            row.update(outcome="fault", reason=str(msg).splitlines()[0][:300])
        return row

    def _asker(self, line: str):
        def ask(prompt: str) -> bool:
            ok = bool(self.confirm(f"{line}: {prompt}")) if self.confirm else True
            self._declined = not ok
            return ok
        return ask


def _metrics(res, run) -> dict:
    m = {k: (v if isinstance(v, (bool, type(None), str)) else float(v))
         for k, v in res.metrics.items()}
    tr = res.traces
    if "t" in tr and len(tr["t"]):
        t = np.asarray(tr["t"], float)
        rest = getattr(run, "rest", None) or {}
        pre = t < 0
        base = {k: rest.get(k, float(np.mean(tr[k][pre])) if pre.any() else G)
                for k in ("acc_mq", "acc_ms")}
        m.update(window_figures(t, np.asarray(tr["acc_mq"]) - base["acc_mq"],
                                np.asarray(tr["acc_ms"]) - base["acc_ms"],
                                m.get("impact_time_s"), run.rig.f_q,
                                m.get("first_peak_mq_mps2")))
        if "current" in tr and len(tr["current"]):
            m["peak_current_mA"] = float(np.max(tr["current"]))
    return m


def write_rig(base: str | None, overrides: dict, path: Path) -> str:
    """The rig file `base` (None: packaged) with rig-key-path overrides, as a YAML file at `path`;
    checked to load as bench.sweep's apply_rig_overrides builds it."""
    from sim_plant.rig import default_rig_path, load_rig
    src = Path(base) if base else default_rig_path()
    doc = yaml.safe_load(src.read_text())
    ref = apply_rig_overrides(load_rig(base), overrides)
    for key, v in overrides.items():
        parts = key.split(".")
        d = doc
        for p in parts[:-1]:
            d = d.setdefault(p, {})
        d[parts[-1]] = v
    doc["upper"] = {"kq": ref.kq, "xi": ref.xi_q}  # the spring, as the sweep keeps it
    nl = doc.get("nonlinear")
    if isinstance(nl, dict) and isinstance(nl.get("tire_table"), str):
        cand = src.parent / nl["tire_table"]
        if cand.exists():
            nl["tire_table"] = str(cand.resolve())
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    got = load_rig(path)
    for f in ("g", "mq", "ms", "mns", "kq", "xi_q", "ks", "xi_compression", "xi_extension",
              "stroke_max", "kp", "valve", "sensors"):
        if getattr(got, f) != getattr(ref, f) and not (
                isinstance(getattr(ref, f), float)
                and abs(getattr(got, f) - getattr(ref, f)) <= 1e-12 * abs(getattr(ref, f))):
            raise ValueError(f"{path}: rig override {f}: file gives {getattr(got, f)!r}, the "
                             f"sweep {getattr(ref, f)!r}")
    return str(path)
