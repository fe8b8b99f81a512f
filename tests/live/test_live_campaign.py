"""bench-campaign --live: one Foxglove server for the whole campaign, every loop drop streamed to
it; a port taken or an offline campaign is refused before any drop. 127.0.0.1, free ports."""
import socket
import sqlite3
import subprocess
import sys

from bench.perf.ws_client import Client, free_port

CAMPAIGN = """name: live
mode: lockstep
repeats: 2
heights: [0.4]
configurations:
  - {name: passive, controller: passive, actuator: semi-active}
baseline: passive
"""


def _campaign(tmp_path, text=CAMPAIGN):
    f = tmp_path / "c.yaml"
    f.write_text(text)
    return f


def _cmd(f, out, port):
    return [sys.executable, "-m", "bench.cli_campaign", "run", str(f), "--out", str(out),
            "--quiet", "--json", "--live", f"127.0.0.1:{port}"]


def test_every_drop_of_a_lockstep_campaign_streams_to_one_server(tmp_path):
    port = free_port()
    c = Client(port)
    c.start()
    p = subprocess.run(_cmd(_campaign(tmp_path), tmp_path / "out", port), capture_output=True,
                       text=True, timeout=600)
    c.stop.set()
    c.join(10)
    assert p.returncode == 0, p.stderr
    assert c.error is None, c.error
    assert {"/sensors", "/controller", "/state"} <= {ch["topic"] for ch in c.channels.values()}
    assert c.messages.get("/sensors") and c.messages.get("/controller")
    # /state is not decimated: both drops' runs reach DONE on the same stream
    done = [o for _, o in c.messages["/state"] if o.get("to") == "DONE"]
    assert len(done) == 2
    with sqlite3.connect(tmp_path / "out" / "campaign.sqlite") as db:
        assert db.execute("SELECT count(*) FROM drops WHERE outcome = 'ok'").fetchone()[0] == 2


def test_port_taken_is_one_line_exit_2_and_no_drop(tmp_path):
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen()
    try:
        p = subprocess.run(_cmd(_campaign(tmp_path), tmp_path / "out", s.getsockname()[1]),
                           capture_output=True, text=True, timeout=120)
    finally:
        s.close()
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "--live" in lines[0], p.stderr
    assert not (tmp_path / "out").exists()  # refused before the folder is made


def test_live_on_an_offline_campaign_is_refused(tmp_path):
    f = _campaign(tmp_path, CAMPAIGN.replace("mode: lockstep", "mode: offline"))
    p = subprocess.run(_cmd(f, tmp_path / "out", free_port()), capture_output=True, text=True,
                       timeout=120)
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert p.returncode == 2 and len(lines) == 1 and "--live" in lines[0], p.stderr
    assert not (tmp_path / "out").exists()
