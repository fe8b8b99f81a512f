"""The report reads the index and nothing else: on read-only media, in a read-only folder, on a
file that is not a campaign index; a junk index is one line, exit 2, for report and run alike;
identical drops (no spread) give n/a, not a number from rounding noise."""
import json
import os
import pickle
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest

from bench.campaign.index import INDEX_NAME, Index
from bench.campaign.report import load
from bench.cli_campaign import main

X = 56.20186833803419  # numpy's variance of 5 copies is 6e-29, not 0
CAMPAIGN = """name: t
mode: offline
repeats: 1
heights: [0.3]
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
"""


def _index(folder: Path, cells: dict) -> Path:
    """A campaign index as the runner writes it (WAL, closed), from {(configuration, height):
    [first peaks]} (the first configuration is the baseline)."""
    folder.mkdir(parents=True, exist_ok=True)
    confs = list(dict.fromkeys(c for c, _ in cells))
    plan = {"mode": "offline", "repeats": max(len(v) for v in cells.values()),
            "heights": sorted({h for _, h in cells}), "configurations": [{"name": c}
                                                                         for c in confs]}
    idx = Index(folder / INDEX_NAME)
    idx.set_meta({"plan": json.dumps(plan), "name": "t", "baseline": confs[0],
                  "report_height": "0.4"})
    idx.add([{"configuration": c, "height_m": h, "repeat": k, "seed": k, "outcome": "ok",
              "first_peak_mq_mps2": v} for (c, h), vs in cells.items() for k, v in enumerate(vs)])
    idx.close()
    return folder / INDEX_NAME


CELLS = {("passive", 0.4): [50.0, 51.0, 53.0], ("pid", 0.4): [40.0, 40.5, 42.0]}


def _state(folder: Path) -> dict:
    """The index files in the folder, the data (the file, its -wal) with bytes and mtime; the
    -shm only by name: SQLite's shared-memory scratch, where every WAL reader notes its reads."""
    return {p.name: None if p.name.endswith("-shm") else (p.read_bytes(), p.stat().st_mtime_ns)
            for p in sorted(folder.iterdir()) if p.name.startswith(INDEX_NAME)}


def _killed_writer(folder: Path) -> None:
    """A campaign killed after a commit: the drop only in campaign.sqlite-wal (a process that
    exits without closing does not checkpoint)."""
    code = ("import os, sys; from bench.campaign.index import Index; i = Index(sys.argv[1]); "
            "r = i.rows()[0]; i.add([{**r, 'repeat': 9}]); os._exit(0)")
    subprocess.run([sys.executable, "-c", code, str(folder / INDEX_NAME)], check=True)
    assert (folder / (INDEX_NAME + "-wal")).stat().st_size > 0


@pytest.mark.parametrize("kind", ["complete", "killed", "empty", "other-sqlite"])
def test_report_changes_nothing_in_the_index(tmp_path, capsys, kind):
    d = tmp_path / "c"
    if kind in ("complete", "killed"):
        _index(d, CELLS)
        if kind == "killed":
            _killed_writer(d)
    else:
        d.mkdir()
        (d / INDEX_NAME).write_bytes(b"")
        if kind == "other-sqlite":
            with sqlite3.connect(d / INDEX_NAME) as c:
                c.execute("CREATE TABLE t (x)")
    before = _state(d)
    rc = main(["report", str(d), "--json", "--no-figures"])
    out, err = capsys.readouterr()
    assert _state(d) == before  # no table added, no checkpoint, no -wal / -shm left behind
    if kind in ("complete", "killed"):
        assert rc == 0, err
        # the killed campaign's last drop is read from its -wal, not lost
        assert json.loads(out)["campaign"]["recorded"] == 6 + (kind == "killed")
    else:
        assert rc == 2
        assert err == (f"bench-campaign: error: {d / INDEX_NAME}: no campaign plan stored (not a "
                       "campaign index?)\n")


def test_report_on_read_only_media(tmp_path):
    """A real read-only filesystem (EROFS, also for root): a read-only bind mount in a mount
    namespace of the report's own; SQLite cannot open a WAL file there with mode=ro."""
    d = tmp_path / "c"
    _index(d, CELLS)
    md = tmp_path / "report.md"
    script = ('mount --bind "$1" "$1" && mount -o remount,ro,bind "$1" || exit 99; '
              'touch "$1/probe" 2>/dev/null && exit 99; shift; exec "$@"')
    cmd = ["unshare", "-m", "sh", "-c", script, "sh", str(d), sys.executable, "-m",
           "bench.cli_campaign", "report", str(d), "--json", "--out", str(md)]
    try:
        p = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    except FileNotFoundError:
        pytest.skip("no unshare")
    if p.returncode == 99 or "unshare failed" in p.stderr or "Operation not permitted" in p.stderr:
        pytest.skip(f"cannot mount read-only here: {p.stderr.strip()}")
    assert p.returncode == 0 and p.stderr == "", p.stderr
    rep = json.loads(p.stdout)
    assert rep["campaign"]["recorded"] == 6 and rep["figures"] == []
    assert rep["warnings"] == [f"{d}: not writable (Read-only file system): drops.csv and the "
                               "figures not written"]
    assert "| pid | 0.4 | 3 | 0 |" in md.read_text()
    assert sorted(os.listdir(d)) == [INDEX_NAME]


def _unprivileged(fn):
    """fn() as user nobody when root (chmod does not stop root); its result or exception."""
    if os.geteuid() != 0:
        return fn()
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:  # everything fn needs is imported: nobody cannot read root's Python
        try:
            os.setgid(65534)
            os.setuid(65534)
            try:
                res = ("ok", fn())
            except Exception as e:  # noqa: BLE001 - sent back to the test
                res = ("raised", f"{type(e).__name__}: {e}")
            os.write(w, pickle.dumps(res))
        finally:
            os._exit(0)
    os.close(w)
    with os.fdopen(r, "rb") as f:
        data = f.read()
    os.waitpid(pid, 0)
    kind, value = pickle.loads(data)
    assert kind == "ok", value
    return value


def test_report_loads_an_index_in_a_read_only_folder():
    """chmod 555 on the folder: SQLite's mode=ro cannot create the -shm a WAL file needs there
    (attempt to write a readonly database)."""
    top = tempfile.mkdtemp(prefix="cfix-ro-", dir="/tmp")  # not tmp_path: root-only (0700)
    try:
        os.chmod(top, 0o755)
        d = Path(top) / "c"
        _index(d, CELLS)
        os.chmod(d / INDEX_NAME, 0o444)
        os.chmod(d, 0o555)
        meta, rows = _unprivileged(lambda: load(d))
        assert meta["baseline"] == "passive" and len(rows) == 6
        assert sorted(os.listdir(d)) == [INDEX_NAME]
    finally:
        os.chmod(Path(top) / "c", 0o755)
        shutil.rmtree(top)


@pytest.mark.parametrize("args", [["report", "{d}"], ["run", "{f}", "--out", "{d}"],
                                  ["run", "{f}", "--out", "{d}", "--resume"]])
def test_junk_index_is_one_line_exit_2(tmp_path, capsys, args):
    d = tmp_path / "c"
    d.mkdir()
    (d / INDEX_NAME).write_text("junk\n")
    f = tmp_path / "camp.yaml"
    f.write_text(CAMPAIGN)
    rc = main([a.format(d=d, f=f) for a in args] + (["--workers", "0", "--quiet"]
                                                    if args[0] == "run" else []))
    err = capsys.readouterr().err
    assert rc == 2
    assert err == (f"bench-campaign: error: {d / INDEX_NAME}: not a readable campaign index "
                   "(file is not a database)\n")
    assert (d / INDEX_NAME).read_text() == "junk\n"


@pytest.mark.parametrize("resume", [False, True])
def test_run_leaves_someone_elses_sqlite_file_alone(tmp_path, capsys, resume):
    d = tmp_path / "c"
    d.mkdir()
    with sqlite3.connect(d / INDEX_NAME) as c:
        c.execute("CREATE TABLE t (x)")
    before = (d / INDEX_NAME).read_bytes()
    f = tmp_path / "camp.yaml"
    f.write_text(CAMPAIGN)
    rc = main(["run", str(f), "--out", str(d), "--workers", "0", "--quiet"]
              + (["--resume"] if resume else []))
    err = capsys.readouterr().err
    assert rc == 2 and err.count("\n") == 1 and "not a campaign index (tables t)" in err
    assert (d / INDEX_NAME).read_bytes() == before


def test_identical_drops_report_n_a_not_rounding_noise(tmp_path, capsys):
    d = tmp_path / "c"
    flat = {("passive", 0.4): [X] * 5, ("pid", 0.4): [X - 12.0] * 5}
    _index(d, flat)
    assert main(["report", str(d), "--json", "--no-figures"]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # no scipy RuntimeWarning
    c = json.loads(out)["comparisons"][0]
    assert c["difference_mps2"] == pytest.approx(-12.0)
    assert [c[k] for k in ("t", "df", "p", "p_holm", "hedges_g", "significant")] == [None] * 6
    assert "no spread" in c["note"]
    cell = json.loads(out)["cells"][0]
    assert cell["sd"] == 0.0
    md = (d / "report.md").read_text()
    assert "| pid | 0.4 | -12.00 | 21.4 % | n/a | n/a | n/a | n/a |" in md
    assert f"- pid at 0.4 m: {c['note']}" in md


@pytest.mark.parametrize("cells, family", [
    # "one" has a single drop: no p-value, so not in Holm's family (stats.holm's m)
    ({**CELLS, ("one", 0.4): [45.0]}, "Holm over the 1 comparison with a p-value (of 2)"),
    ({**CELLS, ("one", 0.4): [45.0], ("up", 0.4): [50.001, 51.001, 53.001],
      ("down", 0.4): [49.999, 50.999, 52.999]},
     "Holm over the 3 comparisons with a p-value (of 4)"),
    (CELLS, "Holm over the 1 comparison,"),
])
def test_the_report_states_the_holm_family_it_used(tmp_path, capsys, cells, family):
    d = tmp_path / "c"
    _index(d, cells)
    assert main(["report", str(d), "--no-figures"]) == 0
    md = capsys.readouterr().out
    assert f"## Against `passive` (Welch's t-test, {family}" in md
    if ("up", 0.4) in cells:  # differences of +-0.001: a zero, without a sign
        assert "| up | 0.4 | 0.00 | 0.0 % |" in md and "| down | 0.4 | 0.00 | 0.0 % |" in md
        assert "-0.0" not in md


def test_a_campaign_whose_rig_file_is_gone_still_reports(tmp_path, capsys, monkeypatch):
    # the folder taken to another machine without the rig file its drops were simulated on:
    # the statistics need the index alone; the mean-trace figure, which re-simulates, is
    # skipped with a warning
    from bench.sweep import cases
    from sim_plant.rig import default_rig_path
    rig = tmp_path / "rig.yaml"
    rig.write_text(Path(default_rig_path()).read_text())
    camp = tmp_path / "c.yaml"
    camp.write_text(CAMPAIGN.replace("heights: [0.3]", "heights: [0.3]\nreport_height: 0.3")
                    .replace("actuator: semi-active}", f"actuator: semi-active, rig: {rig}}}"))
    d = tmp_path / "c"
    assert main(["run", str(camp), "--out", str(d), "--workers", "0", "--quiet"]) == 0
    rig.unlink()
    monkeypatch.setattr(cases, "_RIGS", {})  # (as in a new process: the run's are cached)
    capsys.readouterr()
    assert main(["report", str(d), "--json"]) == 0
    out, err = capsys.readouterr()
    rep = json.loads(out)
    assert rep["cells"][0]["n"] == 1 and rep["cells"][0]["mean_first_peak_mq_mps2"] > 40.0
    assert any("not re-simulated" in w and "rig" in w for w in rep["warnings"]), rep["warnings"]
