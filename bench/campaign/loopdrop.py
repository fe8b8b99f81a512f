"""One campaign drop through the loop (lockstep / realtime / rig): bench.run.DropRun, as bench-run.

The drop's bench config is the campaign's `bench_config` (null: bench/default.yaml) with the
configuration's controller config, the drop's sensor-noise seed (simulated plant), its fault
injection and its rig. A rig with overrides is written into the drop's run folder (rig.yaml):
the run folder describes itself, and the override semantics are bench.sweep's (checked).

The index keeps a drop's run_dir and log relative to the campaign folder (`drop_path` opens
them), so a report works from any directory and on a copy of the folder. A drop that could not
run for a reason that is not its own (`_environment`: the bus, the plant process, the rig silent,
the disk) is no result: not recorded, the campaign stops there and --resume runs it again.
"""
from __future__ import annotations

import copy
import os
import time
from pathlib import Path, PurePosixPath

import numpy as np
import yaml

from bench.schema import SchemaError
from bench.sweep.cases import apply_rig_overrides, controller_config, window_figures
from drivers.calibration import G, load_calibration

from .file import Campaign, CampaignError


# What stops the campaign instead of being the drop's outcome: RunError is a run that could not
# start (bus, plant process, log path, no frames from the rig: bench/run/result.py), OSError the
# run folder or disk, SchemaError a file every drop reads (calibration). The two RunErrors that
# are about the drop or the plan (height above preflight.max_drop_m, lockstep without a plant)
# are refused up front by LoopDrop. Faults during a drop, a refused preflight, the plant dying
# mid-drop are outcomes of the drop (RunResult), recorded.
def _environment() -> tuple:
    from bench.run import RunError
    return (RunError, OSError, SchemaError)


def run_folder(d: dict) -> PurePosixPath:
    """A drop's run folder relative to the campaign folder, as the index stores it (the
    configuration name is one plain path component: file.py). repeat is 0-based in the index,
    1-based here and in the drop lines."""
    return PurePosixPath("runs", d["configuration"], f"{d['height_m']:g}m-{d['repeat'] + 1:03d}")


def drop_path(folder, row: dict, key: str = "log") -> Path | None:
    """The run_dir / log of an index row as a path to open. Stored relative to the campaign
    folder; an older index stored them as --out was typed (relative to the cwd of the run, or
    absolute): as stored then, or, the folder moved since, the drop's place in this folder."""
    stored = row.get(key)
    if not stored:
        return None
    folder = Path(folder)
    here = folder / stored  # (an absolute stored path stays itself)
    tail = run_folder(row) / (PurePosixPath(stored).name if key == "log" else "")
    for p in (here, Path(stored), folder / tail):
        if p.exists():
            return p
    return here


def _one_line(e: BaseException) -> str:
    msg = str(e).splitlines()[0] if str(e) else ""
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


class LoopDrop:
    def __init__(self, c: Campaign, out: Path, confirm=None, live=None):
        from bench.config import load_config
        self.c, self.out, self.confirm, self.live = c, Path(out), confirm, live
        self.base = load_config(c.bench_config)
        load_calibration(self.base["calibration"])  # a bad file: exit 2 now, not at each drop
        _check_bench(c, self.base)
        self.stopped: str | None = None
        self._run = None
        self._declined = False

    def interrupt(self, signame: str) -> None:
        run = self._run
        if run is not None:
            run.interrupt(signame)

    def run_dir(self, d: dict) -> Path:
        return self.out / run_folder(d)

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
        """The drop's index row, or None if it was interrupted, the release declined or the drop
        could not run for a reason not its own (`stopped` says which)."""
        from bench.run import DropRun
        conf = self.c.config(d["configuration"])
        rd = self.run_dir(d)
        row = {**d, "controller": conf["controller"], "actuator": conf["actuator"],
               "run_dir": run_folder(d).as_posix(), "log": None}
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
        except _environment() as e:  # not the drop's: unrecorded, --resume runs it again
            self.stopped = f"{line}: could not run ({_one_line(e)[:300]}); not recorded"
            return None
        except Exception as e:  # noqa: BLE001 - the drop's own error (a bug...): recorded, go on
            return {**row, "outcome": "error", "reason": _one_line(e)[:300],
                    "wall_s": time.perf_counter() - t0}
        finally:
            self._run = None
        if res.outcome == "interrupted" or self._declined:
            self.stopped = ("the operator declined the release" if self._declined
                            else f"interrupted ({res.interrupted})")
            return None
        row.update(_metrics(res, run))
        row["log"] = Path(os.path.relpath(res.log_path, self.out)).as_posix()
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


def _check_bench(c: Campaign, cfg: dict) -> None:
    """What DropRun would refuse at every drop of the plan, refused before the first one."""
    src = c.bench_config or "bench/default.yaml"
    if c.mode == "lockstep" and cfg["plant"] is None:
        raise CampaignError(f"{c.source}: mode: lockstep needs the simulated plant; bench_config "
                            f"{src} has plant: null")
    top = cfg["preflight"]["max_drop_m"]
    for i, h in enumerate(c.heights):
        if h > top:
            raise CampaignError(f"{c.source}: heights[{i}]: above bench_config {src}'s "
                                f"preflight.max_drop_m, {top:g} m, got float {h!r}")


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
