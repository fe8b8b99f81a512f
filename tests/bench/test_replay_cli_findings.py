"""bench-replay's acceptance findings: a --csv reader that left is exit 141, not bad input; a log
cut before the end of its metadata is named once, as cut; --live says how many of the log's
messages the (decimating) live view sent, not only how many it was handed."""
import json
import re
import struct
import subprocess
import sys

import pytest
from mcap.writer import Writer

from bench import cli_replay
from bench.config import validate
from bench.log_schema import TOPICS
from bench.mcap_read import RUN_METADATA, LogError, read_log
from bench.run import DropRun


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    cfg = validate({})
    cfg["_source"] = "test"
    d = tmp_path_factory.mktemp("replay-findings") / "run"
    DropRun(cfg, 0.4, "smc", "semi-active", d, lockstep=True).execute()
    return d


def _records(data: bytes):
    """(opcode, start, end) of each record after the magic (opcode u8, length u64, body)."""
    i = 8
    while i + 9 <= len(data):
        op, n = data[i], struct.unpack_from("<Q", data, i + 1)[0]
        yield op, i, i + 9 + n
        i += 9 + n


def _main(capsys, *argv):
    rc = cli_replay.main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return rc, out, err


# --- 1: a reader that left ----------------------------------------------------------------------

def test_csv_to_a_reader_that_left_exits_141(run_dir):
    # `bench-replay RUN --csv /dev/stdout | head -1`: not "--csv /dev/stdout: Broken pipe", exit 2
    p = subprocess.Popen([sys.executable, "-m", "bench.cli_replay", str(run_dir), "--csv",
                          "/dev/stdout"], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    first = p.stdout.readline()  # (the CSV is far larger than a pipe's buffer)
    p.stdout.close()
    rc = p.wait(120)
    err = p.stderr.read().decode()
    p.stderr.close()
    assert first.startswith(b"cycle,t,acc_mq,")
    assert rc == 141 and err == "", err


def test_csv_that_cannot_be_written_is_still_bad_input(run_dir, tmp_path, capsys):
    where = tmp_path / "no-such-dir" / "steps.csv"
    rc, out, err = _main(capsys, run_dir, "--csv", where)
    assert rc == 2 and err == f"bench-replay: error: --csv {where}: No such file or directory\n"


# --- 2: a log cut before the end of its metadata ------------------------------------------------

def _cuts(log: bytes):
    """(bytes kept, "before"/"inside", the first missing record): the header cut, then the
    middle of each metadata record bench-replay needs."""
    cuts = [(8, "before", "run"), (20, "before", "run")]
    for op, s, e in _records(log):
        if op == 0x0C:  # Metadata: its name first (u32 length, bytes)
            n = struct.unpack_from("<I", log, s + 9)[0]
            name = log[s + 13:s + 13 + n].decode()
            if name in RUN_METADATA:
                cuts.append(((s + e) // 2, "inside", name))
    return cuts


def test_a_log_cut_in_its_metadata_says_so_and_names_the_file_once(run_dir, tmp_path, capsys):
    log = (run_dir / "log.mcap").read_bytes()
    cuts = _cuts(log)
    assert len(cuts) == 2 + len(RUN_METADATA)
    for n, where, name in cuts:
        p = tmp_path / f"cut{n}.mcap"
        p.write_bytes(log[:n])
        line = (f"bench-replay: error: {p}: log cut {where} its metadata ({n} bytes, no "
                f"{name!r} record)\n")
        for extra in ((), ("--live", "127.0.0.1:0", "--wait", "0")):
            rc, out, err = _main(capsys, p, *extra)
            assert (rc, out, err) == (2, "", line), (n, extra)
        # the reader itself: only when asked (other readers keep what a cut file holds)
        assert read_log(str(p)).truncated
        with pytest.raises(LogError) as e:
            read_log(str(p), require=RUN_METADATA)
        assert str(e.value) == line.split("error: ", 1)[1].rstrip("\n")


def test_a_log_cut_after_its_metadata_still_replays(run_dir, tmp_path, capsys):
    log = (run_dir / "log.mcap").read_bytes()
    att = [e for op, s, e in _records(log) if op == 0x09]  # Attachment
    p = tmp_path / "cut-att.mcap"
    p.write_bytes(log[:att[0] - 10])  # inside the first attachment: the metadata are whole
    rc, out, err = _main(capsys, p, "--json")
    assert rc == 0 and err == "" and json.loads(out)["truncated"]


def _without(src, dst, meta_mutate):
    """`src` rewritten whole (not cut) with its metadata changed by `meta_mutate`."""
    d = read_log(str(src))
    with open(dst, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        chans = {}
        for topic, (name, schema) in TOPICS.items():
            sid = w.register_schema(name=name, encoding="jsonschema",
                                    data=json.dumps(schema).encode())
            chans[topic] = w.register_channel(topic=topic, message_encoding="json",
                                              schema_id=sid)
        for name, m in meta_mutate(dict(d.metadata)).items():
            w.add_metadata(name, m)
        for topic, recs in d.messages.items():
            for i, (t, obj) in enumerate(recs):
                w.add_message(channel_id=chans[topic], log_time=t, publish_time=t,
                              data=json.dumps(obj).encode(), sequence=i)
        w.finish()
    return dst


@pytest.mark.parametrize("name,key,what", [
    ("config", None, "missing 'config'"),
    ("calibration", None, "missing 'calibration'"),
    ("run", "controller", "run: missing 'controller'"),
])
def test_a_whole_log_without_its_metadata_names_the_file_once(run_dir, tmp_path, capsys, name,
                                                              key, what):
    # was `X: bad run metadata: X: missing 'config' (not a bench-run log?)`
    def mutate(m):
        if key is None:
            m.pop(name)
        else:
            m[name] = {k: v for k, v in m[name].items() if k != key}
        return m
    p = _without(run_dir / "log.mcap", tmp_path / f"no-{name}.mcap", mutate)
    rc, out, err = _main(capsys, p)
    assert (rc, err) == (2, f"bench-replay: error: {p}: {what} (not a bench-run log?)\n")


# --- 3: --live says what the live view sent -----------------------------------------------------

def test_live_line_counts_what_the_view_sent(run_dir, capsys):
    # no client: the server still takes every frame the view sends it (--wait 0: no waiting)
    argv = (run_dir, "--live", "127.0.0.1:0", "--wait", "0", "--speed", "50", "--live-rate",
            "50")
    rc, out, err = _main(capsys, *argv)
    assert rc == 0, err
    rc, js, err = _main(capsys, *argv, "--json")
    assert rc == 0, err
    st = json.loads(js)
    log = read_log(str(run_dir))
    n = sum(len(m) for t, m in log.messages.items() if t in TOPICS)
    sent = st["live"]["sent"]
    assert st["messages"] == n and st["live"]["dropped"] == 0 and 0 < sent < n / 5
    m = re.fullmatch(r"played       (\d+) log messages \(\d+\.\d{3} s of log\) in \d+\.\d{3} s: "
                     r"(\d+) sent to ws://127\.0\.0\.1:\d+ \(decimated to 50 per topic and "
                     r"second; /state, /events: all\)\n", out)
    assert m, out
    assert (int(m[1]), int(m[2])) == (n, sent)
