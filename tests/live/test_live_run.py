"""bench-run --live: a Foxglove WebSocket client sees the run's channels advertised with the log's
schemas and receives the records, decimated to the asked rate; clients that stall or leave change
nothing in the run; a port taken is refused before the drop; kill -9 leaves no server behind.
All servers on 127.0.0.1, free ports."""
import json
import os
import socket
import subprocess
import sys
import time

import jsonschema
import pytest

from bench.config import validate
from bench.live import LiveView
from bench.log_schema import TOPICS
from bench.mcap_read import read_log
from bench.run import DropRun
from bench.perf.ws_client import Client, free_port

DECIMATED = ("/sensors", "/controller", "/estimator", "/timing", "/can/rx", "/can/tx",
             "/valve_status")


def _bench_run(port, out, *extra, rate=None):
    argv = [sys.executable, "-m", "bench.cli_run", "--drop", "0.4", "--out", str(out),
            "--json", "--live", f"127.0.0.1:{port}", *extra]
    if rate:
        argv += ["--live-rate", str(rate)]
    return argv


def _rate(msgs) -> float:
    span = (msgs[-1][0] - msgs[0][0]) * 1e-9
    return (len(msgs) - 1) / span


def _check_stream(client, log_path, rate_hz):
    """What the client got against the log the run wrote (an independent record of it)."""
    assert client.error is None, client.error
    assert client.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    adv = {ch["topic"]: ch for ch in client.channels.values()}
    assert {"/sensors", "/controller", "/state"} <= set(adv)
    for topic, ch in adv.items():  # the same topics and schemas as the MCAP log
        assert ch["encoding"] == "json" and ch["schemaEncoding"] == "jsonschema"
        assert ch["schemaName"] == TOPICS[topic][0]
        assert json.loads(ch["schema"]) == TOPICS[topic][1]
    log = read_log(str(log_path))
    assert not log.truncated
    first = min(m[0][0] for m in client.messages.values())
    for topic in ("/sensors", "/controller", "/state"):
        assert client.messages.get(topic), topic
    thinned = {}
    for topic, msgs in client.messages.items():
        val = jsonschema.Draft202012Validator(TOPICS[topic][1])
        logged = {(ns, json.dumps(o, sort_keys=True)) for ns, o in log.messages[topic]}
        for ns, obj in msgs:
            assert val.is_valid(obj), (topic, obj)
            assert (ns, json.dumps(obj, sort_keys=True)) in logged, topic  # the log's record
        if topic in DECIMATED and len(msgs) > 20:
            # the asked rate, within 10 %, over the time it was streamed (a topic the log has
            # at a lower rate, VALVE_STATUS at 100 Hz: all of it)
            span = [(ns, o) for ns, o in log.messages[topic] if msgs[0][0] <= ns <= msgs[-1][0]]
            want = min(rate_hz, _rate(span))
            assert _rate(msgs) == pytest.approx(want, rel=0.10), topic
            thinned[topic] = (len(span) / len(msgs), _rate(span) / rate_hz)
    # the (up to) 1 kHz topics were thinned by the ratio of the rates (a loaded machine's
    # missed cycles are missing from the log too)
    for topic in ("/sensors", "/controller", "/timing"):
        got, want = thinned[topic]
        assert want > 2 and got == pytest.approx(want, rel=0.10), topic
    for topic in ("/state", "/events"):  # not decimated: all of it from the first received on
        want = [(ns, o) for ns, o in log.messages.get(topic, []) if ns > first]
        got = client.messages.get(topic, [])
        assert [m for m in got if m[0] > first] == want, topic


def _run_with_client(cmd, port, timeout=300):
    c = Client(port)
    c.start()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    c.stop.set()
    c.join(10)
    return p, c


def test_live_lockstep_run_streams_the_log_decimated(tmp_path):
    port = free_port()
    p, c = _run_with_client(_bench_run(port, tmp_path / "r", "--lockstep"), port)
    assert p.returncode == 0, p.stderr
    assert f"ws://127.0.0.1:{port}" in p.stderr
    _check_stream(c, tmp_path / "r" / "log.mcap", 100.0)


def _tolerant(tmp_path, duration_s):
    """A bench config tolerant of a loaded machine's stalls (a shared CI box: the run goes on)."""
    cfg = tmp_path / "tolerant.yaml"
    cfg.write_text(f"loop:\n  duration_s: {duration_s}\nfaults:\n  sensor_timeout_cycles: 60\n"
                   "  overrun_budget: 1000000\npreflight:\n  min_rate_fraction: 0.1\n")
    return str(cfg)


@pytest.mark.realtime
def test_live_real_time_run_at_another_rate(tmp_path):
    port = free_port()
    p, c = _run_with_client(_bench_run(port, tmp_path / "rt", "--config",
                                       _tolerant(tmp_path, 1.5), rate=50), port)
    assert p.returncode in (0, 1), p.stderr  # (a loaded machine may fault the run: still logs)
    _check_stream(c, tmp_path / "rt" / "log.mcap", 50.0)
    # every message of the real-time run validates against its schema
    log = read_log(str(tmp_path / "rt" / "log.mcap"))
    for topic, msgs in log.messages.items():
        val = jsonschema.Draft202012Validator(TOPICS[topic][1])
        for _, obj in msgs:
            assert val.is_valid(obj), (topic, next(val.iter_errors(obj)).message)


def _lockstep(tmp_path, name, tee=None):
    cfg = validate({})
    cfg["_source"] = "test"
    run = DropRun(cfg, 0.4, "pid-mq", "semi-active", tmp_path / name, lockstep=True,
                  log_tee=tee)
    res = run.execute()
    return res, read_log(str(res.log_path))


def test_clients_that_stall_or_leave_change_nothing_in_the_run(tmp_path):
    ref, ref_log = _lockstep(tmp_path, "ref")
    view = LiveView("127.0.0.1", 0)
    clients = [Client(view.port), Client(view.port, stall_after=30),
               Client(view.port, leave_after=100)]
    for c in clients:
        c.start()
    for c in clients:
        assert c.connected.wait(60)
    late = Client(view.port)  # one more that connects mid-run

    def join_late():
        while view.sent < 300:
            time.sleep(0.005)
        late.start()
    import threading
    threading.Thread(target=join_late, daemon=True).start()
    try:
        res, log = _lockstep(tmp_path, "live", view)
    finally:
        st = view.close()
        for c in clients + [late]:
            c.stop.set()
            if c.is_alive():
                c.join(10)
    assert st["sent"] > 1000 and st["error"] is None
    assert clients[0].n > 1000 and clients[2].n >= 100
    assert late.n > 0 and late.n < clients[0].n  # it saw the rest of the run
    assert res.metrics == ref.metrics and res.outcome == ref.outcome == "ok"
    # the run is deterministic: the same law's every step, sample and transition
    for topic in ("/sensors", "/controller", "/estimator", "/valve_status"):
        assert [o for _, o in log.messages[topic]] == [o for _, o in ref_log.messages[topic]]
    assert [(o["from"], o["to"]) for o in log.topic("/state")] == \
        [(o["from"], o["to"]) for o in ref_log.topic("/state")]


def test_port_taken_is_one_line_exit_2_and_no_drop(tmp_path):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    port = s.getsockname()[1]
    try:
        p = subprocess.run(_bench_run(port, tmp_path / "x", "--lockstep"), capture_output=True,
                           text=True, timeout=120)
    finally:
        s.close()
    assert p.returncode == 2
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("bench-run: error: --live 127.0.0.1:")
    assert "in use" in lines[0]
    assert not (tmp_path / "x").exists() and p.stdout == ""  # no drop, no empty run folder


@pytest.mark.parametrize("arg", ["127.0.0.1:http", "127.0.0.1:70000"])
def test_bad_live_address_is_one_line_exit_2(tmp_path, capsys, arg):
    from bench import cli_run
    assert cli_run.main(["--drop", "0.4", "--lockstep", "--out", str(tmp_path / "y"),
                         "--live", arg]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--live" in err[0]


def _started_by(pid: int) -> list:
    """Processes a bench-run `pid` started: the live server (`--parent PID`) and the plant
    process (its bus channel `dropbench-PID-N`): their command lines name it."""
    out = []
    for d in os.listdir("/proc"):
        if not d.isdigit() or int(d) == pid:
            continue
        try:
            with open(f"/proc/{d}/cmdline", "rb") as f:
                argv = f.read().split(b"\0")
        except OSError:
            continue
        live = b"bench.live_server" in argv and b"--parent" in argv and \
            argv[argv.index(b"--parent") + 1] == str(pid).encode()
        plant = any(f"dropbench-{pid}-".encode() in a for a in argv)
        if live or plant:
            out.append((int(d), b"live" if live else b"plant"))
    return out


@pytest.mark.parametrize("mode", ["lockstep", pytest.param("real time", marks=pytest.mark.realtime)])
def test_kill_9_during_live_leaves_a_readable_log_and_no_process(tmp_path, mode):
    cfg = _tolerant(tmp_path, 20)  # a long drop
    out = tmp_path / "k9"
    port = free_port()
    c = Client(port)
    c.start()
    extra = ["--lockstep"] if mode == "lockstep" else []
    err = tmp_path / "stderr.txt"  # (what the run said, should the check below fail)
    with open(err, "wb") as fe:
        p = subprocess.Popen(_bench_run(port, out, *extra, "--config", cfg),
                             stdout=subprocess.DEVNULL, stderr=fe)
    try:
        for _ in range(1200):
            if c.n > 300 and (out / "log.mcap").exists() \
                    and (out / "log.mcap").stat().st_size > 500_000:
                break
            time.sleep(0.05)
        kids = {k for _, k in _started_by(p.pid)}
        assert c.n > 300 and kids == ({b"live"} if extra else {b"live", b"plant"}), \
            (c.n, kids, p.poll(), err.read_text()[-2000:])
        p.kill()
        p.wait(timeout=10)
    finally:
        if p.poll() is None:
            p.kill()
    for _ in range(200):  # the server sees its pipe close and ends (the plant its bus)
        if not _started_by(p.pid):
            break
        time.sleep(0.05)
    assert not _started_by(p.pid)
    c.stop.set()
    c.join(10)
    log = read_log(str(out / "log.mcap"))
    assert log.truncated and len(log.topic("/controller")) > 300
    assert log.attachments.keys() >= {"dropbench.dbc", "rig.yaml"}


def test_ctrl_c_at_the_terminal_the_view_shows_the_fail_safe_to_the_end(tmp_path):
    import signal
    port = free_port()
    c = Client(port)
    c.start()
    p = subprocess.Popen(_bench_run(port, tmp_path / "int", "--lockstep", "--config",
                                    _tolerant(tmp_path, 20)),
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         start_new_session=True)
    try:
        for _ in range(1200):
            if c.n > 300:
                break
            time.sleep(0.05)
        os.killpg(p.pid, signal.SIGINT)  # what Ctrl-C does: the whole group
        assert p.wait(timeout=60) == 130
    finally:
        if p.poll() is None:
            p.kill()
    c.stop.set()
    c.join(10)
    # the server outlived the interrupt: the abort, the fail-safe and the end reached the viewer
    states = [o["to"] for _, o in c.messages.get("/state", [])]
    assert states[-2:] == ["FAULT", "DONE"]
    assert any(o["kind"] == "end" for _, o in c.messages["/events"])
    assert not _started_by(p.pid)


def test_live_addresses():
    from bench.live import LiveError, parse_address
    assert parse_address("127.0.0.1:8765") == ("127.0.0.1", 8765)
    assert parse_address(":9000") == parse_address("9000") == ("127.0.0.1", 9000)  # local only
    assert parse_address("[::1]:9000") == ("::1", 9000)
    for bad in ("h:x", "h:-1", "h:", "h:65536"):
        with pytest.raises(LiveError, match="--live"):
            parse_address(bad)


def test_a_live_view_on_a_non_loopback_address_is_warned_about():
    # (judged without binding one: nothing leaves the machine in the tests)
    from bench.live import _loopback
    assert all(_loopback(h) for h in ("127.0.0.1", "127.0.0.2", "::1", "localhost"))
    assert not any(_loopback(h) for h in ("0.0.0.0", "::", "192.168.1.5", "rig-pc.lab"))
