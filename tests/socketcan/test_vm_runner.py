"""Host-side checks of the VM tier's own machinery (no VM boots here): the runner's answers to bad
usage and a missing setup, and the judge that decides whether the SocketCAN tier really ran."""

from __future__ import annotations

import importlib.util
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
RUNNER = ROOT / "deploy" / "vcan-vm" / "run-in-vm.sh"


def load_judge():
    spec = importlib.util.spec_from_file_location("junit_summary", ROOT / "deploy/vcan-vm/junit_summary.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def runner(*args, env=None, tmp_path=None):
    base = {"PATH": "/usr/bin:/bin:/usr/sbin:/sbin", "DROPBENCH_VM_CACHE": str(tmp_path / "cache")}
    return subprocess.run(["bash", str(RUNNER), *args], capture_output=True, text=True,
                          timeout=30, env={**base, **(env or {})}, cwd=tmp_path)


@pytest.mark.parametrize("args, what", [
    (["--timeout", "soon", "true"], "--timeout: 'soon'"),
    (["--timeout", "0", "true"], "--timeout: '0'"),
    (["--timeout"], "--timeout needs a value"),
    (["--keep-console"], "--keep-console needs a file name"),
    (["--frobnicate", "true"], "unknown option '--frobnicate'"),
    ([], "nothing to do"),
])
def test_bad_usage_exits_2_with_a_one_line_reason(tmp_path, args, what):
    r = runner(*args, tmp_path=tmp_path)
    assert r.returncode == 2
    first = r.stderr.splitlines()[0]
    assert first.startswith("run-in-vm.sh: ") and what in first
    assert "Traceback" not in r.stderr and r.stdout == ""


def test_running_before_setup_names_the_missing_step(tmp_path):
    r = runner("true", tmp_path=tmp_path)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and "not set up" in r.stderr and "--setup" in r.stderr


def test_missing_kernel_in_cache_is_reported(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "current").write_text(f"kernel={cache}/gone/vmlinux\ninitrd={cache}/initramfs.cpio\n")
    r = runner("true", tmp_path=tmp_path)
    assert r.returncode == 2
    assert f"missing {cache}/gone/vmlinux" in r.stderr and "--setup" in r.stderr


def junit(tmp_path, cases: str) -> str:
    p = tmp_path / "junit.xml"
    p.write_text(f'<?xml version="1.0"?><testsuites><testsuite name="pytest">{cases}</testsuite></testsuites>')
    return str(p)


PASS = '<testcase classname="t" name="a"/>'
FAIL = '<testcase classname="t" name="b"><failure message="boom"/></testcase>'
ERROR = '<testcase classname="t" name="c"><error message="fixture"/></testcase>'
SKIP_VCAN = ('<testcase classname="t" name="d"><skipped message="socketcan: no SocketCAN vcan0 here '
             '(/sys/class/net/vcan0 missing)"/></testcase>')
SKIP_OTHER = '<testcase classname="t" name="e"><skipped message="bench-run missing"/></testcase>'


@pytest.mark.parametrize("cases, ok, counts", [
    (PASS * 3, True, "3 SocketCAN tests ran: 3 passed, 0 failed, 0 errors, 0 skipped"),
    (PASS + SKIP_OTHER, True, "1 SocketCAN tests ran: 1 passed, 0 failed, 0 errors, 1 skipped (0 "),
    (PASS + FAIL, False, "2 SocketCAN tests ran: 1 passed, 1 failed"),
    (PASS + ERROR, False, "2 SocketCAN tests ran: 1 passed, 0 failed, 1 errors"),
    (PASS + SKIP_VCAN, False, "1 skipped (1 for lack of vcan0)"),
    ("", False, "0 SocketCAN tests ran"),
    (SKIP_OTHER, False, "0 SocketCAN tests ran"),
])
def test_tier_judge(tmp_path, cases, ok, counts):
    got_ok, line = load_judge().summarize(junit(tmp_path, cases))
    assert got_ok is ok
    assert counts in line


def test_tier_judge_without_result_file(tmp_path):
    judge = load_judge()
    ok, line = judge.summarize(str(tmp_path / "absent.xml"))
    assert not ok and "did not run" in line
    (tmp_path / "bad.xml").write_text("<testsuites><testsuite")
    ok, line = judge.summarize(str(tmp_path / "bad.xml"))
    assert not ok and "unreadable" in line
    assert judge.main(["junit_summary.py", str(tmp_path / "absent.xml")]) == 1
