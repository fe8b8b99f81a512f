"""Malformed and hostile MCAP files given to bench-replay and bench-report: one line on stderr
naming the file, exit code 2, never a traceback, bounded memory (a child process under an
address-space limit for the files that claim huge sizes)."""
import json
import resource
import struct
import subprocess
import sys

import pytest
from mcap.writer import CompressionType, Writer

from bench import cli_replay, cli_report, cli_run
from bench.log_schema import TOPICS
from bench.mcap_read import read_log


@pytest.fixture(scope="module")
def good_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("badmcap")
    cfg = d / "cfg.yaml"
    cfg.write_text("loop:\n  duration_s: 0.4\nlog:\n  raw_frames: true\n")
    assert cli_run.main(["--drop", "0.4", "--lockstep", "--controller", "pid-mq", "--config",
                         str(cfg), "--out", str(d / "run"), "--json"]) == 0
    return d / "run" / "log.mcap"


def _rewrite(src, dst, mutate=lambda topic, obj: obj, encoding="json", meta_mutate=None,
             compression=CompressionType.NONE):
    """Copy a bench-run log message by message through `mutate(topic, obj) -> obj | bytes`."""
    d = read_log(str(src))
    with open(dst, "wb") as f:
        w = Writer(f, compression=compression)
        w.start(profile="", library="test")
        chans = {}
        for topic, (name, schema) in TOPICS.items():
            sid = w.register_schema(name=name, encoding="jsonschema",
                                    data=json.dumps(schema).encode())
            chans[topic] = w.register_channel(topic=topic, message_encoding=encoding,
                                              schema_id=sid)
        meta = dict(d.metadata)
        if meta_mutate:
            meta = meta_mutate(meta)
        for name, m in meta.items():
            w.add_metadata(name, m)
        seq = 0
        for topic, recs in d.messages.items():
            for t, obj in recs:
                out = mutate(topic, obj)
                if out is None:
                    continue
                seq += 1
                data = out if isinstance(out, bytes) else json.dumps(out).encode()
                w.add_message(channel_id=chans[topic], log_time=t, publish_time=t, data=data,
                              sequence=seq)
        w.finish()
    return dst


def _cli(capsys, fn, path):
    rc = fn([str(path)])
    out, err = capsys.readouterr()
    return rc, err


def _assert_refused(rc, err, path, what):
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err
    assert str(path) in err and what in err, err


def test_the_good_log_replays(good_log, capsys):
    rc, err = _cli(capsys, cli_replay.main, good_log)
    assert rc == 0, err


@pytest.mark.parametrize("case,what", [
    ("json_bomb", "not valid JSON"),
    ("not_json", "not valid JSON"),
    ("json_list", "not a JSON object"),
    ("sensor_string", "without a number field"),
    ("frames_not_list", "bad frame record"),
    ("frame_bad_hex", "bad frame record"),
    ("cycle_string", "cycle"),
    ("no_run_metadata", "missing 'run'"),
    ("bad_config_json", "bad run metadata"),
    ("cbor_encoding", "message encoding 'cbor'"),
])
def test_wrong_schema_or_content_is_refused(good_log, tmp_path, capsys, case, what):
    def mutate(topic, obj):
        if case == "json_bomb" and topic == "/events":
            return b"[" * 100_000 + b"]" * 100_000  # nesting: a recursion bomb for parsers
        if case == "not_json" and topic == "/sensors":
            return b"\xff\xfe not json"
        if case == "json_list" and topic == "/timing":
            return b"[1, 2, 3]"
        if case == "sensor_string" and topic == "/sensors":
            return {**obj, "acc_mq": "fast"}
        if case == "frames_not_list" and topic == "/can/rx":
            return {**obj, "frames": 7}
        if case == "frame_bad_hex" and topic == "/can/rx":
            return {**obj, "frames": [{**f, "data": "zz"} for f in obj["frames"]]}
        if case == "cycle_string" and topic == "/can/rx":
            return {**obj, "cycle": "twelve"}
        return obj

    def meta(m):
        if case == "no_run_metadata":
            m.pop("run")
        if case == "bad_config_json":
            m["config"] = {"json": "{not json"}
        return m
    p = _rewrite(good_log, tmp_path / f"{case}.mcap", mutate,
                 encoding="cbor" if case == "cbor_encoding" else "json", meta_mutate=meta)
    # bench-report reads metadata, events, sensors and controller records, not frames
    frames_only = case in ("frames_not_list", "frame_bad_hex", "cycle_string")
    for fn in (cli_replay.main,) if frames_only else (cli_replay.main, cli_report.main):
        rc, err = _cli(capsys, fn, p)
        _assert_refused(rc, err, p, what)


@pytest.mark.parametrize("cut", [0.01, 0.2, 0.55, 0.9, 0.999])
def test_truncated_logs_replay_what_they_hold_or_are_refused(good_log, tmp_path, capsys, cut):
    data = good_log.read_bytes()
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[:int(len(data) * cut)])
    rc = cli_replay.main([str(p), "--json"])
    out, err = capsys.readouterr()
    assert "Traceback" not in err
    if rc == 2:  # cut inside the metadata: not a run any more
        _assert_refused(rc, err, p, "")
        return
    res = json.loads(out)
    assert res["truncated"] and res["mismatches"] == 0 and res["frame_mismatches"] == 0
    # exit 0: bit for bit once a command was logged; before that nothing to compare (no
    # mismatch either: only a mismatch exits 1)
    assert rc == 0 and (res["bit_exact"] or (res["compared"] == 0 and not res["bit_exact"]))


def _child(argv, limit_bytes=1 << 30):
    """Run a CLI in a child process under an address-space limit (bounded memory)."""
    def lim():
        resource.setrlimit(resource.RLIMIT_AS, (limit_bytes, limit_bytes))
    code = ("import sys; from bench import cli_replay, cli_report; "
            f"sys.exit({{'replay': cli_replay.main, 'report': cli_report.main}}"
            f"[{argv[0]!r}]({argv[1:]!r}))")
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120, preexec_fn=lim)


def test_huge_record_and_chunk_claims_are_refused_in_bounded_memory(good_log, tmp_path):
    data = bytearray(good_log.read_bytes())
    # the header record right after the magic: opcode (1) + length (8) claiming 1 TiB
    huge = bytearray(data)
    huge[9:17] = struct.pack("<Q", 1 << 40)
    p1 = tmp_path / "huge_record.mcap"
    p1.write_bytes(bytes(huge))
    # a chunk claiming 100 GB uncompressed (a decompression bomb's header)
    p2 = _rewrite(good_log, tmp_path / "bomb.mcap", compression=CompressionType.ZSTD)
    b = bytearray(p2.read_bytes())
    i = 8
    while b[i] != 0x06:  # walk the records (opcode u8, length u64, body) to the first chunk
        i += 9 + struct.unpack_from("<Q", b, i + 1)[0]
    # chunk body: message_start_time u64, message_end_time u64, uncompressed_size u64, ...
    b[i + 9 + 16:i + 9 + 24] = struct.pack("<Q", 100 << 30)
    p2.write_bytes(bytes(b))
    # a file above the size limit (sparse: costs no disk)
    p3 = tmp_path / "big.mcap"
    with open(p3, "wb") as f:
        f.write(bytes(data[:64]))
        f.truncate(3 << 30)
    for p, what in ((p1, "malformed MCAP"), (p2, "above the"), (p3, "above the")):
        for tool in ("replay", "report"):
            r = _child([tool, str(p)])
            assert r.returncode == 2, (tool, p.name, r.stderr[-500:])
            assert r.stderr.count("\n") == 1 and "Traceback" not in r.stderr
            assert what in r.stderr and str(p) in r.stderr


def test_not_a_file_and_directory(tmp_path, capsys):
    for p in (tmp_path / "missing.mcap", tmp_path):
        for fn in (cli_replay.main, cli_report.main):
            rc, err = _cli(capsys, fn, p)
            assert rc == 2 and err.count("\n") == 1 and "Traceback" not in err
