"""Run a campaign: every drop of the plan not yet in the index, each recorded as it completes.

offline: the drops are sweep cases (bench.sweep) on the Dask engine, one drop per task and one
task per worker in flight: a drop is committed as it comes back, before the next one is
submitted, so kill -9 loses at most the drop each worker is computing (rerun by --resume with
the same seeds, so the same results). lockstep / realtime / rig: one drop at a time through
bench.run.DropRun (as bench-run), a run folder per drop under DIR/runs/, one commit per drop; the
rig mode asks the operator before each release. A drop that fails (a fault, a refused preflight,
the plant process died mid-drop) is recorded with its one-line reason and the campaign goes on;
an interrupted drop (Ctrl-C, SIGTERM, the operator declining a release) or one that could not run
for a reason not its own (the bus, the plant process, the disk: loopdrop.py) is not recorded and
the campaign stops there: `--resume` continues, another day if need be. Nothing is made before
the checks (check_out, check_scheduler, the loop's bench config) and the engine are through.
"""
from __future__ import annotations

import json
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
    """The output folder cannot be used as asked, or the scheduler / engine is not there (one
    line, before the index is made)."""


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


def check_out(c: Campaign, out: Path, resume: bool) -> set:
    """`out` checked for this run, nothing made or changed in it: -> the keys of the drops
    recorded there (none: a new campaign). CampaignStateError (one line) when it cannot be used
    as asked: not writable, someone else's SQLite file, another plan with drops recorded, a
    campaign with drops and no --resume, --resume where there is no campaign. An index without a
    drop (a campaign stopped at its first drop) is taken with or without --resume, and with its
    plan changed (the bench config mended): nothing to lose."""
    _check_writable(out)
    path, stored, done = out / INDEX_NAME, None, set()
    if path.exists() and not path.is_file():
        raise CampaignStateError(f"{path}: not a campaign index (not a file): use a new --out")
    if path.is_file() and path.stat().st_size:
        ro = Index(path, readonly=True)
        try:
            # someone else's SQLite file there is not made into an index (tables added to it)
            other = sorted(ro.tables - {"drops", "meta"})
            if other:
                raise CampaignStateError(f"{path}: not a campaign index (tables "
                                         f"{', '.join(other)}): use a new --out")
            stored = ro.meta("plan")
            done = ro.done() if "drops" in ro.tables else set()
        finally:
            ro.close()
    if stored is None:
        if resume:
            raise CampaignStateError(f"--resume: {out}: no campaign index to resume")
        return set()
    if stored != c.plan_json() and done:
        raise CampaignStateError(f"{out}: its index holds another campaign plan "
                                 f"({_changes(json.loads(stored), json.loads(c.plan_json()))} "
                                 "changed): use a new --out")
    if done and not resume:
        raise CampaignStateError(f"{out}: a campaign index with {len(done)} drops exists: "
                                 "--resume to continue it, or a new --out")
    return done


def _check_writable(out: Path) -> None:
    """The campaign folder can be made / written: its nearest existing ancestor checked, nothing
    made (a refused run leaves no empty folder)."""
    from .report import not_writable
    p = out
    while not p.exists() and p != p.parent:
        p = p.parent
    if not p.is_dir():
        raise CampaignStateError(f"--out {out}: " + ("" if p == out else f"{p} is ")
                                 + "not a folder")
    why = not_writable(p)
    if why:
        raise CampaignStateError(f"--out {out}: not writable: {why}")


def _changes(old: dict, new: dict) -> str:
    """What differs between two plans, named: the keys, and the files whose content changed."""
    keys = [k for k in sorted(set(old) | set(new))
            if k != "file_sha256" and old.get(k) != new.get(k)]
    fo, fn = old.get("file_sha256") or {}, new.get("file_sha256") or {}
    files = [f"the content of {p}" for p in sorted(set(fo) & set(fn)) if fo[p] != fn[p]]
    return ", ".join(keys + files) or "the plan"


def check_scheduler(address: str) -> None:
    """bench.sweep.check_scheduler, its refusal as this module's one-line error."""
    from ..sweep import SchedulerError, check_scheduler as check
    try:
        check(address)
    except SchedulerError as e:
        raise CampaignStateError(str(e)) from None


def open_for_run(c: Campaign, out: Path, text: str) -> Index:
    """The index of `out` to write, made with the plan for a new campaign (check_out first)."""
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise CampaignStateError(f"--out {out}: cannot make the folder: {e.strerror or e}") \
            from None
    idx = Index(out / INDEX_NAME)
    # new, or a campaign that stopped before its first drop (the bus down, a wrong channel in
    # its bench config): nothing recorded, so the plan as it is now is taken
    if idx.meta("plan") != c.plan_json() and not idx.done():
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
    (default bench.sweep.run_case; a module-level function, so that the workers unpickle it).
    `prepare()` checks what it can before anything is made (run() does it if not done)."""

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
        self._drops = self._todo = self._loop_drop = None

    def prepare(self) -> None:
        """The folder's state, the scheduler's address, the loop's bench config: a bad one is a
        one-line error before the index (or the folder) is made."""
        if self._todo is not None:
            return
        done = check_out(self.c, self.out, self.resume)
        self._drops = plan(self.c)
        todo = [d for d in self._drops if _key(d) not in done]
        if self.c.mode != "offline":
            from .loopdrop import LoopDrop
            self._loop_drop = LoopDrop(self.c, self.out, confirm=self.confirm)
        elif todo and self.scheduler:
            check_scheduler(self.scheduler)
        self._todo = todo

    def run(self) -> dict:
        self.prepare()
        drops, todo = self._drops, self._todo
        t0 = time.perf_counter()
        # the engine is up before the folder and its index are made: one that does not start
        # leaves neither behind
        eng = None
        try:
            eng = self._engine() if self.c.mode == "offline" and todo else None
        except KeyboardInterrupt:  # Ctrl-C while the cluster starts: stopped, as in a drop
            self.stopped = "interrupted (SIGINT)"
        try:
            idx = open_for_run(self.c, self.out, self.text)
            try:
                before = len(drops) - len(todo)
                bar = _Progress(self.progress, len(drops), before, self.c.name,
                                lines=self.c.mode == "offline")
                try:
                    if self.c.mode == "offline":
                        ran = self._offline(idx, todo, bar, eng)
                    else:
                        ran = self._loop(idx, todo, bar, before, len(drops))
                finally:
                    bar.close()
                rows = idx.rows()
            finally:
                idx.close()
        finally:
            if eng is not None:
                eng.close()
        failed = sum(r["outcome"] != "ok" for r in rows)
        return {"campaign": self.c.name, "mode": self.c.mode, "out": str(self.out),
                "index": str(self.out / INDEX_NAME), "planned": len(drops),
                "recorded_before": before, "ran": ran, "recorded": len(rows), "failed": failed,
                "remaining": len(drops) - len(rows), "wall_s": time.perf_counter() - t0,
                "stopped": self.stopped}

    # ------------------------------------------------------------------ offline
    def _engine(self):
        from bench.sweep import Engine

        from .loopdrop import _one_line
        eng = Engine(workers=self.workers, scheduler=self.scheduler)
        try:
            eng.start()
        except Exception as e:  # noqa: BLE001 - whatever Dask raises: one line, no index made
            eng.close()
            where = f"--scheduler {self.scheduler}" if self.scheduler else "the Dask engine"
            raise CampaignStateError(f"{where}: did not start ({_one_line(e)})") from None
        return eng

    def _offline(self, idx: Index, todo: list, bar, eng) -> int:
        from bench.sweep import run_case
        from bench.sweep.cases import error_row
        cases = [offline_case(self.c, d) for d in todo]
        ran = 0
        if not cases or eng is None:
            return 0
        try:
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
        runner = self._loop_drop
        runner.live = self.live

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
    """The progress on stderr (`enabled` False: none): a tqdm bar on a terminal; elsewhere (`2>
    file`, where tqdm draws nothing) with `lines`, a line per tenth of the campaign done (the
    loop modes have their drop lines). A stream that closes (`bench-campaign run ... 2>&1 |
    head`) ends them, not the campaign."""

    def __init__(self, enabled: bool, total: int, initial: int, desc: str, lines: bool = False):
        self.on, self.bar = enabled, None
        self.desc, self.total, self.done, self.lines = desc, total, initial, lines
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
        tenth = 10 * self.done // max(1, self.total)
        self.done += n
        if self.bar is not None and not self.bar.disable:
            self._do(self.bar.update, n)
        elif self.lines and 10 * self.done // max(1, self.total) > tenth:
            self.say(f"{self.desc}: {self.done}/{self.total} drops")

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
