"""bench-reliability's outputs and --only checked before any case runs: a --doc it cannot
write, an --out that is not a folder, an unknown case are one line on stderr, exit 2, not a
traceback after the whole catalogue ran (~20 s); the summary is the tool's result, on stdout."""
import json
import subprocess
import sys
import time

import pytest

from bench import cli_reliability
from bench.reliability import CASES
from bench.reliability.harness import Row

PROG = [sys.executable, "-m", "bench.reliability"]


def _ok_row(c, out):
    return Row(c.name, c.spec, c.how, c.mode, c.expect, code=c.expect, channel="bus",
               detected_after=0, failsafe_after_detection=0, valve_cmd="fail-safe",
               released=True, log_complete=True, ok=True)


@pytest.fixture
def ran(monkeypatch):
    """The specs of the cases (and the soaks) the CLI started: none may start on bad input."""
    started = []
    monkeypatch.setattr(cli_reliability, "run_case",
                        lambda c, out: started.append(c.spec) or _ok_row(c, out))
    monkeypatch.setattr(cli_reliability, "run_process_faults",
                        lambda out: started.append("process") or {})
    monkeypatch.setattr(cli_reliability, "lvdt_rows", lambda out: started.append("lvdt") or [])

    def soak(*a, **k):
        started.append("soak")
        raise AssertionError("the soak started")
    monkeypatch.setattr(cli_reliability, "run_soak", soak)
    return started


def _one_line(err: str, opt: str) -> str:
    assert err.count("\n") == 1, err
    assert err.startswith(f"bench-reliability: error: {opt} "), err
    assert "Traceback" not in err
    return err


# finding 1: --doc an existing folder ran all 25 cases, then IsADirectoryError, exit 1
@pytest.mark.parametrize("doc", ["somedir", "dir.md", "missing/rel.md"])
def test_doc_it_cannot_write_is_refused_before_any_case(doc, tmp_path, capsys, ran):
    (tmp_path / "somedir").mkdir()
    (tmp_path / "dir.md").mkdir()
    out = tmp_path / "relout"
    t0 = time.monotonic()
    rc = cli_reliability.main(["--no-process", "--doc", str(tmp_path / doc), "--out", str(out)])
    assert time.monotonic() - t0 < 5
    cap = capsys.readouterr()
    assert rc == 2 and ran == [] and cap.out == ""
    assert str(tmp_path / doc) in _one_line(cap.err, "--doc")
    assert not out.exists()  # nothing made for a run that does not start


def test_soak_doc_it_cannot_write_is_refused_before_the_first_drop(tmp_path, capsys, ran):
    rc = cli_reliability.main(["--soak", "3", "--warmup", "1", "--doc", str(tmp_path)])
    assert rc == 2 and ran == []
    _one_line(capsys.readouterr().err, "--doc")


def test_doc_folder_as_the_finding_gave_it_exits_2_at_once(tmp_path):
    (tmp_path / "somedir").mkdir()
    t0 = time.monotonic()
    p = subprocess.run(PROG + ["--no-process", "--doc", str(tmp_path / "somedir"),
                               "--out", str(tmp_path / "relout")],
                       capture_output=True, text=True, timeout=120)
    took = time.monotonic() - t0
    assert p.returncode == 2, p.stderr[-2000:]
    _one_line(p.stderr, "--doc")  # no case line: none ran
    assert took < 10, took  # the catalogue alone is 10-20 s


# finding 2: --out a regular file: exit 1, a 28-line RunError traceback from the first case
@pytest.mark.parametrize("out", ["afile", "afile/sub"])
@pytest.mark.parametrize("mode", [["--only", "E-stop"], ["--no-process"],
                                  ["--soak", "3", "--warmup", "1"]])
def test_out_that_is_not_a_folder_is_refused_before_any_case(out, mode, tmp_path, capsys,
                                                             ran):
    (tmp_path / "afile").write_text("")
    path = str(tmp_path / out)
    doc = [] if "--only" in mode else ["--doc", str(tmp_path / "rel.md")]
    rc = cli_reliability.main(["--out", path, *doc, *mode])
    cap = capsys.readouterr()
    assert rc == 2 and ran == [] and cap.out == ""
    assert path in _one_line(cap.err, "--out")
    assert (tmp_path / "afile").read_text() == "" and not (tmp_path / "rel.md").exists()


# --doc with --only, --soak with --only, --warmup without --soak were silently ignored
@pytest.mark.parametrize("argv,opt,what", [
    (["--only", "E-stop", "--doc", "x.md"], "--doc", "x.md: --only runs a subset"),
    (["--only", "E-stop", "--soak", "3"], "--only:", "the soak runs drops"),
    (["--warmup", "2"], "--warmup", "2: only with --soak"),
    (["--only", "E-stop", "--warmup", "2"], "--warmup", "2: only with --soak")])
def test_an_option_that_would_do_nothing_is_refused(argv, opt, what, tmp_path, capsys, ran):
    rc = cli_reliability.main(argv + ["--out", str(tmp_path / "o")])
    cap = capsys.readouterr()
    assert rc == 2 and ran == [] and cap.out == ""
    assert what in _one_line(cap.err, opt)
    assert not (tmp_path / "o").exists() and not (tmp_path / "x.md").exists()


def test_out_file_as_the_finding_gave_it_exits_2(tmp_path):
    (tmp_path / "afile").write_text("")
    p = subprocess.run(PROG + ["--out", "afile", "--only", "E-stop"], cwd=tmp_path,
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr[-2000:]
    assert "afile" in _one_line(p.stderr, "--out")


def test_out_folder_is_made_and_the_cases_run_in_it(tmp_path, capsys, ran):
    out = tmp_path / "new" / "runs"
    assert cli_reliability.main(["--only", "E-stop", "--out", str(out)]) == 0
    assert out.is_dir() and ran == ["estop@t=0.3"]


# finding 3: --only estop listed only the specs, though names are accepted too
def test_unknown_only_lists_specs_and_names_on_one_line(capsys, ran):
    assert cli_reliability.main(["--only", "estop"]) == 2
    err = _one_line(capsys.readouterr().err, "--only")
    assert ran == []
    for c in CASES:
        assert f'{c.spec} "{c.name}"' in err, c
    assert 'did you mean E-stop or estop@t=0.3?' in err


@pytest.mark.parametrize("given", [["e-stop"], ["estop"], ["E-stop", "CRC error"]])
def test_only_still_matches_exactly(given, capsys, ran):
    # the hint is a hint: a near miss is refused, not run in place of what was typed
    assert cli_reliability.main(["--only", *given]) == 2
    assert ran == []
    _one_line(capsys.readouterr().err, "--only")


def test_only_takes_specs_and_names(tmp_path, capsys, ran):
    assert cli_reliability.main(["--only", "E-stop", "crc:fs@t=0.3", "sensor-silent:acc",
                                 "--out", str(tmp_path)]) == 0
    assert ran == ["crc:fs@t=0.3", "estop@t=0.3", "sensor-silent:acc"]  # catalogue order


# the result on stdout, progress on stderr; --json: stdout is the JSON object alone
def test_summary_on_stdout_progress_on_stderr(tmp_path, capsys, ran):
    assert cli_reliability.main(["--only", "E-stop", "CRC errors", "--out", str(tmp_path)]) == 0
    cap = capsys.readouterr()
    assert cap.out == "2 of 2 cases ok\n"
    assert [ln.split(":")[0] for ln in cap.err.splitlines()] == ["ok   CRC errors", "ok   E-stop"]


def test_whole_run_says_what_it_wrote_on_stdout(tmp_path, capsys, ran):
    doc = tmp_path / "rel.md"
    assert cli_reliability.main(["--no-process", "--doc", str(doc), "--out", str(tmp_path)]) == 0
    cap = capsys.readouterr()
    assert cap.out == f"{len(CASES)} of {len(CASES)} cases ok; wrote {doc}\n"
    assert doc.read_text().startswith("# Reliability") and len(cap.err.splitlines()) == len(CASES)


def test_failed_case_is_named_in_the_summary(tmp_path, capsys, monkeypatch, ran):
    def bad(c, out):
        r = _ok_row(c, out)
        r.ok, r.problems = False, ["no abort"]
        return r
    monkeypatch.setattr(cli_reliability, "run_case", bad)
    assert cli_reliability.main(["--only", "E-stop", "--out", str(tmp_path)]) == 1
    assert capsys.readouterr().out == "0 of 1 cases ok (FAIL: E-stop)\n"


def test_json_stdout_is_the_json_object_alone(tmp_path, capsys, ran):
    assert cli_reliability.main(["--only", "E-stop", "--out", str(tmp_path), "--json"]) == 0
    cap = capsys.readouterr()
    d = json.loads(cap.out)
    assert [r["name"] for r in d["rows"]] == ["E-stop"] and d["process"] == {}
    assert cap.err.splitlines()[-1] == "1 of 1 cases ok"


# --soak 3 alone was refused for the default warm-up of 10 the user had not given
@pytest.mark.parametrize("n,warmup", [(3, 1), (1, 0), (40, 10)])
def test_a_short_soak_gets_a_warm_up_it_can_have(n, warmup, tmp_path, monkeypatch):
    got = {}

    class Started(Exception):
        pass

    def soak(count, out, warmup, **k):
        got.update(count=count, warmup=warmup)
        raise Started
    monkeypatch.setattr(cli_reliability, "run_soak", soak)
    with pytest.raises(Started):
        cli_reliability.main(["--soak", str(n), "--doc", str(tmp_path / "r.md"),
                              "--out", str(tmp_path / "o")])
    assert got == {"count": n, "warmup": warmup}
