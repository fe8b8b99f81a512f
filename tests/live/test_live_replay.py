"""bench-replay LOG --live: a recorded drop plays over the Foxglove protocol at its own pace (or X
times it), the same records and times as the log, decimated like a live run."""
import json
import subprocess
import sys
import time

import pytest

from bench.config import validate
from bench.live import LiveError, play
from bench.mcap_read import read_log
from bench.run import DropRun
from bench.perf.ws_client import Client, free_port


@pytest.fixture(scope="module")
def drop_log(tmp_path_factory):
    cfg = validate({})
    cfg["_source"] = "test"
    d = tmp_path_factory.mktemp("replay-live")
    return DropRun(cfg, 0.4, "pid-mq", "semi-active", d / "r", lockstep=True).execute().log_path


@pytest.mark.realtime
@pytest.mark.parametrize("speed", [1.0, 3.0])
def test_replay_live_plays_the_log_at_its_pace(drop_log, speed):
    port = free_port()
    c = Client(port)
    c.start()
    p = subprocess.run([sys.executable, "-m", "bench.cli_replay", str(drop_log), "--live",
                        f"127.0.0.1:{port}", "--speed", str(speed), "--json"],
                       capture_output=True, text=True, timeout=300)
    c.stop.set()
    c.join(10)
    assert p.returncode == 0, p.stderr
    out = json.loads(p.stdout)
    log = read_log(str(drop_log))
    span = out["log_s"]
    assert span == pytest.approx(max(ns for m in log.messages.values() for ns, _ in m) * 1e-9
                                 - min(ns for m in log.messages.values() for ns, _ in m) * 1e-9)
    # never ahead of the log's clock; behind it only by what a loaded machine costs
    assert span / speed * 0.98 <= out["wall_s"] <= span / speed * 1.5 + 0.5
    got = c.messages["/sensors"]
    rx = c.received_at["/sensors"]
    assert (rx[-1] - rx[0]) >= (got[-1][0] - got[0][0]) * 1e-9 / speed * 0.9
    # the log's records with the log's times; all /state transitions
    logged = {ns: o for ns, o in log.messages["/controller"]}
    assert all(logged[ns] == o for ns, o in c.messages["/controller"])
    assert [o for _, o in c.messages["/state"]] == log.topic("/state")
    # decimated as a live run is: 100 Hz of log time per topic
    assert (len(got) - 1) / ((got[-1][0] - got[0][0]) * 1e-9) == pytest.approx(100.0, rel=0.1)


def test_play_paces_on_a_fake_clock(drop_log):
    log = read_log(str(drop_log))
    now = [0.0]
    sent = []

    class View:
        def __call__(self, topic, ns, data):
            sent.append((now[0], topic, ns))

    def sleep(s):
        now[0] += s
    st = play(log, View(), speed=2.0, sleep=sleep, clock=lambda: now[0])
    assert st["messages"] == sum(len(m) for m in log.messages.values()) == len(sent)
    ns0 = sent[0][2]
    # each message goes out when its log time comes, at twice the pace, in log-time order
    assert all(t == pytest.approx((ns - ns0) * 1e-9 / 2.0, abs=1e-9) for t, _, ns in sent)
    assert [ns for _, _, ns in sent] == sorted(ns for _, _, ns in sent)
    with pytest.raises(LiveError):
        play(log, View(), speed=0.0)


def test_replay_live_argument_errors(drop_log, capsys):
    from bench import cli_replay
    for argv in ([str(drop_log), "--speed", "2"], [str(drop_log), "--live", "--speed", "-1"],
                 [str(drop_log), "--live", "127.0.0.1:notaport"]):
        t = time.monotonic()
        assert cli_replay.main(argv) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("bench-replay: error: ")
        assert time.monotonic() - t < 30
