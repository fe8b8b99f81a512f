"""Run a campaign: every drop of the plan not yet in the index, each recorded as it completes.

offline: the drops are sweep cases (bench.sweep) on the Dask engine, one drop per task and one
task per worker in flight: a drop is committed as it comes back, before the next one is
submitted, so kill -9 loses at most the drop each worker is computing (rerun by --resume with
the same seeds, so the same results). lockstep / realtime / rig: one drop at a time through
bench.run.DropRun (as bench-run), a run folder per drop under DIR/runs/, one commit per drop; the
rig mode asks the operator before each release. A drop that fails (a fault, the plant process
died, a refused run) is recorded with its one-line reason and the campaign goes on; an
interrupted drop (Ctrl-C, SIGTERM, the operator declining a release) is not recorded and the
campaign stops there: `--resume` continues, another day if need be.
"""
from __future__ import annotations

import random
import signal
import sys
import time
from pathlib import Path

from .file import Campaign, drop_seed
from .index import INDEX_NAME, Index, IndexWriteError

CAMPAIGN_COPY = "campaign.yaml"
# Offline drops per Dask task: one, so that kill -9 loses at most the drop each worker is computing
# (the campaign's promise). It costs Dask's per-task overhead, ~10-12 ms of CPU per drop on a
# 2-core host on top of a ~20 ms drop: a 1,000-drop campaign on 2 workers took 25-33 s against
# 15-20 s in tasks of 8 (which lose up to 8 drops per worker) and 13-15 s in the sweep engine's
# 0.5 s chunks. docs/campaigns.md.
DROPS_PER_TASK = 1


class CampaignStateError(RuntimeError):
    """The output folder cannot be used as asked (one line)."""


def plan(c: Campaign) -> list[dict]:
    """Every drop of the campaign: configuration, height_m, repeat, seed. Interleaved order
    (repeat by repeat, every cell once per round) keeps the cells balanced when a campaign is
    stopped half way; `shuffled` randomises the order with the campaign seed (drift on a rig)."""
    drops = [{"configuration": conf["name"], "height_m": h, "repeat": k,
              "seed": drop_seed(c.seed, conf["name"], h, k)}
             for k in range(c.repeats) for h in c.heights for conf in c.configurations]
    if c.order == "shuffled":
        random.Random(c.seed).shuffle(drops)
    return drops


def offline_case(c: Campaign, d: dict) -> dict:
    conf = c.config(d["configuration"])
    return {**d, "controller": conf["controller"], "actuator": conf["actuator"],
            "rig": conf["rig"], "rig_overrides": conf["rig_overrides"] or None,
            "config": conf["config"], "config_overrides": conf["config_overrides"] or None,
            **{k: v for k, v in c.offline.items()}}


def _key(d: dict) -> tuple:
    return (d["configuration"], float(d["height_m"]), int(d["repeat"]))


def open_for_run(c: Campaign, out: Path, resume: bool, text: str) -> Index:
    """The index of `out`, checked: a new folder, or --resume of the same plan."""
    out.mkdir(parents=True, exist_ok=True)
    exists = (out / INDEX_NAME).exists()
    if exists and (out / INDEX_NAME).stat().st_size:
        # someone else's SQLite file there is not made into an index (tables added to it)
        ro = Index(out / INDEX_NAME, readonly=True)
        other = sorted(ro.tables - {"drops", "meta"})
        ro.close()
        if other:
            raise CampaignStateError(f"{out / INDEX_NAME}: not a campaign index (tables "
                                     f"{', '.join(other)}): use a new --out")
    idx = Index(out / INDEX_NAME)
    stored = idx.meta("plan")
    if stored is not None and stored != c.plan_json():
        idx.close()
        raise CampaignStateError(f"{out}: its index holds another campaign plan (configurations, "
                                 "heights, repeats, seed or files changed): use a new --out")
    if exists and stored is not None and not resume:
        n = len(idx.done())
        idx.close()
        raise CampaignStateError(f"{out}: a campaign index with {n} drops exists: --resume to "
                                 "continue it, or a new --out")
    if stored is None:
        idx.set_meta({"plan": c.plan_json(), "name": c.name, "mode": c.mode,
                      "campaign_file": c.source, "campaign_yaml": text,
                      "baseline": c.baseline, "report_height": repr(c.report_height)})
        (out / CAMPAIGN_COPY).write_text(text)
    return idx


class Runner:
    """`Runner(campaign, out_dir, ...).run() -> summary dict` (what `bench-campaign run` prints).

    progress: show a tqdm bar on stderr (and "drop i/N" lines in the loop modes); confirm:
    callable(prompt) -> bool asked before each release in the loop modes (bench-campaign passes
    one in mode rig unless --yes; a "no" stops the campaign, the drop unrecorded); workers /
    scheduler: the offline engine's; case_fn: what runs one offline drop's case on a worker
    (default bench.sweep.run_case; a module-level function, so that the workers unpickle it)."""

    def __init__(self, campaign: Campaign, out_dir, *, resume: bool = False,
                 workers: int | None = None, scheduler: str | None = None,
                 progress: bool = True, confirm=None, text: str | None = None, live=None,
                 case_fn=None):
        self.c, self.out = campaign, Path(out_dir)
        self.case_fn = case_fn
        self.live = live  # a bench.live.LiveView every loop drop streams to (None: no live view)
        self.resume, self.workers, self.scheduler = resume, workers, scheduler
        self.progress, self.confirm = progress, confirm
        self.text = text if text is not None else Path(campaign.source).read_text()
        self.stopped: str | None = None
        self._run = None  # the DropRun in flight (signals reach it)

    def run(self) -> dict:
        idx = open_for_run(self.c, self.out, self.resume, self.text)
        try:
            drops = plan(self.c)
            done = idx.done()
            todo = [d for d in drops if _key(d) not in done]
            before = len(drops) - len(todo)
            bar = _Progress(self.progress, len(drops), before, self.c.name)
            t0 = time.perf_counter()
            try:
                if self.c.mode == "offline":
                    ran = self._offline(idx, todo, bar)
                else:
                    ran = self._loop(idx, todo, bar, before, len(drops))
            finally:
                bar.close()
            rows = idx.rows()
        finally:
            idx.close()
        failed = sum(r["outcome"] != "ok" for r in rows)
        return {"campaign": self.c.name, "mode": self.c.mode, "out": str(self.out),
                "index": str(self.out / INDEX_NAME), "planned": len(drops),
                "recorded_before": before, "ran": ran, "recorded": len(rows), "failed": failed,
                "remaining": len(drops) - len(rows), "wall_s": time.perf_counter() - t0,
                "stopped": self.stopped}

    # ------------------------------------------------------------------ offline
    def _offline(self, idx: Index, todo: list, bar) -> int:
        from bench.sweep import Engine, run_case
        from bench.sweep.cases import error_row
        cases = [offline_case(self.c, d) for d in todo]
        ran = 0
        if not cases:
            return 0
        eng = Engine(workers=self.workers, scheduler=self.scheduler)
        try:
            with eng:
                # a task per worker: the next one is submitted once the last one back is
                # committed, so a kill loses at most the drops of the tasks being computed
                for start, rows in eng.imap_chunks(self.case_fn or run_case, cases,
                                                   chunk=DROPS_PER_TASK, on_error=error_row,
                                                   in_flight=max(1, eng.workers)):
                    idx.add([_offline_row(r) for r in rows])
                    ran += len(rows)
                    bar.update(len(rows))
        except KeyboardInterrupt:
            self.stopped = "interrupted (SIGINT)"
        except IndexWriteError as e:
            self.stopped = f"the index could not be written ({e})"
        return ran

    # ------------------------------------------------------------------ one drop at a time
    def _loop(self, idx: Index, todo: list, bar, before: int, total: int) -> int:
        from .loopdrop import LoopDrop
        runner = LoopDrop(self.c, self.out, confirm=self.confirm, live=self.live)

        def on_signal(signum, frame):
            self.stopped = f"interrupted ({signal.Signals(signum).name})"
            runner.interrupt(signal.Signals(signum).name)

        old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
        ran = 0
        try:
            for i, d in enumerate(todo):
                if self.stopped:  # a signal between two drops: the next one does not start
                    break
                line = (f"drop {before + i + 1}/{total}: {d['configuration']} at "
                        f"{d['height_m']:g} m, repeat {d['repeat'] + 1}/{self.c.repeats}")
                bar.say(line)
                row = runner.run(d, line)
                if row is None:  # interrupted or declined: not a result
                    self.stopped = self.stopped or runner.stopped
                    break
                try:
                    idx.add([row])
                except IndexWriteError as e:  # its log stays in its run folder; resume reruns it
                    self.stopped = f"the index could not be written ({e})"
                    break
                ran += 1
                bar.update(1)
                if row["outcome"] != "ok":
                    bar.say(f"drop {before + i + 1}/{total} failed: {row['reason']}")
        finally:
            for s, h in old.items():
                signal.signal(s, h)
        return ran


class _Progress:
    """The tqdm bar and the drop lines on stderr (`enabled` False: neither). A stream that
    closes (`bench-campaign run ... 2>&1 | head`) ends them, not the campaign."""

    def __init__(self, enabled: bool, total: int, initial: int, desc: str):
        self.on, self.bar = enabled, None
        if enabled:
            from tqdm import tqdm
            self.bar = tqdm(total=total, initial=initial, unit="drop", file=sys.stderr,
                            desc=desc, dynamic_ncols=True, disable=None)

    def say(self, line: str) -> None:
        if self.bar is not None and not self.bar.disable:
            self._do(self.bar.write, line, file=sys.stderr)
        else:
            self._do(print, line, file=sys.stderr, flush=True)

    def update(self, n: int) -> None:
        if self.bar is not None:
            self._do(self.bar.update, n)

    def close(self) -> None:
        if self.bar is not None:
            self._do(self.bar.close)

    def _do(self, fn, *args, **kw) -> None:
        if not self.on:
            return
        try:
            fn(*args, **kw)
        except BrokenPipeError:
            self.on = False


def _offline_row(r: dict) -> dict:
    out = dict(r)
    out["reason"] = r.get("error")
    if r["outcome"] != "ok":
        out["outcome"] = "error"
    return out
