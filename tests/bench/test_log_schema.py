"""The log's schema has one owner (bench/log_schema.py): every message of a drop validates against
its topic's schema with every declared field present and none more (declared == written), the
log carries its DBC, rig and calibration, and log_time is ns on one clock, non-decreasing per
channel."""
import json
import os
import shutil
import subprocess
import sys

import jsonschema
import pytest
from mcap.reader import make_reader

from bench.config import validate
from bench.log_schema import EVENT_KIND_FIELDS, TOPICS, run_attachments
from bench.mcap_log import McapLog
from bench.mcap_read import read_log
from bench.run import DropRun
from drivers import codec


def _run(tmp_path, name, setup=None, controller="pid-mq"):
    cfg = validate({})
    cfg["_source"] = "test"
    run = DropRun(cfg, 0.4, controller, "semi-active", tmp_path / name, lockstep=True,
                  plant_setup=setup)
    return run, run.execute()


@pytest.fixture(scope="module")
def drops(tmp_path_factory):
    """A clean lockstep drop and one with a fault mid-drop (the fault events' fields)."""
    d = tmp_path_factory.mktemp("schema")

    def silence_after_impact(node):
        def hook(msg, n):
            return None if msg.arbitration_id == codec.ID_SENSOR_ACC and n.plant.t > 0.30 \
                else msg
        node.tx_hooks.append(hook)
    return [_run(d, "ok"), _run(d, "fault", silence_after_impact, controller="smc")]


def _validators():
    out = {}
    for topic, (_, schema) in TOPICS.items():
        jsonschema.Draft202012Validator.check_schema(schema)
        out[topic] = jsonschema.Draft202012Validator(schema)
    return out


def _declared(schema: dict, prefix="") -> set:
    """Every field path a schema declares (objects, and objects in arrays)."""
    out = set()
    if schema.get("type") == "array":
        return _declared(schema["items"], prefix + "[]")
    for k, sub in schema.get("properties", {}).items():
        out.add(prefix + k)
        out |= _declared(sub, prefix + k + ".")
    return out


def _written(obj, prefix="") -> set:
    out = set()
    if isinstance(obj, list):
        for x in obj:
            out |= _written(x, prefix + "[]")
        return out
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.add(prefix + k)
            out |= _written(v, prefix + k + ".")
    return out


def test_schemas_are_closed_and_every_field_has_a_description():
    def walk(s, where):
        if s.get("type") == "object":
            assert s["additionalProperties"] is False, where
            for k, sub in s["properties"].items():
                assert sub.get("description"), f"{where}.{k}"
                walk(sub, f"{where}.{k}")
        elif s.get("type") == "array":
            walk(s["items"], where + "[]")
    for topic, (_, schema) in TOPICS.items():
        walk(schema, topic)
    # units: the physical fields say theirs
    sensors = TOPICS["/sensors"][1]["properties"]
    assert "[m/s^2]" in sensors["acc_mq"]["description"]
    assert "[N]" in sensors["force"]["description"] and "[m]" in sensors["stroke"]["description"]
    assert "[mA]" in TOPICS["/valve_status"][1]["properties"]["current_mA"]["description"]


def test_every_message_validates_and_declared_equals_written(drops):
    val = _validators()
    seen = {t: set() for t in TOPICS}
    for run, res in drops:
        log = read_log(str(res.log_path))
        assert not log.truncated
        for topic, msgs in log.messages.items():
            for _, obj in msgs:
                errs = list(val[topic].iter_errors(obj))
                assert not errs, f"{topic}: {errs[0].message} in {json.dumps(obj)[:300]}"
                seen[topic] |= _written(obj)
    assert drops[1][1].outcome == "fault"
    # phase_lock events come only with loop.trigger: sample, in real time (lockstep runs on the
    # clock): their fields are checked against a real-time run's messages in
    # tests/live/test_live_run.py (every message validated) and against the trigger below
    realtime_only = {"/events": set(EVENT_KIND_FIELDS["phase_lock"])}
    for topic, (_, schema) in TOPICS.items():
        # both ways: declared and never written would be a schema that lies
        assert seen[topic] == _declared(schema) - realtime_only.get(topic, set()), topic


def test_the_phase_lock_event_is_what_the_sample_trigger_reports():
    import types
    from bench.trigger import SampleTrigger
    lock = types.SimpleNamespace(measured=1e-3, drift_ppm=12.5, n=300, rejected=2)
    for measured in (1e-3, None):  # before 200 samples the fit reports null
        lock.measured = measured
        trig = types.SimpleNamespace(late=1, lost=0, lock=lock)
        summary = SampleTrigger.summary(trig)
        assert set(summary) == set(EVENT_KIND_FIELDS["phase_lock"])
        event = {"t": 1.0, "kind": "phase_lock", "code": "", "channel": "", "message": "lock",
                 "cycle": 1000, **summary}
        assert _validators()["/events"].is_valid(event)
        assert not _validators()["/events"].is_valid({**event, "kind": "warning"})


def test_the_schema_catches_a_field_too_many_or_missing(drops):
    val = _validators()
    log = read_log(str(drops[0][1].log_path))
    rec = dict(log.topic("/sensors")[-1])
    assert val["/sensors"].is_valid(rec)
    assert not val["/sensors"].is_valid({**rec, "acc_mq_kin": 0.0})
    del rec["stroke"]
    assert not val["/sensors"].is_valid(rec)
    vs = dict(log.topic("/valve_status")[-1])
    assert not val["/valve_status"].is_valid({**vs, "current_mA": "12"})


def test_schemas_in_the_file_are_the_declared_ones(drops):
    with open(drops[0][1].log_path, "rb") as f:
        s = make_reader(f).get_summary()
    by_topic = {c.topic: s.schemas[c.schema_id] for c in s.channels.values()}
    assert set(by_topic) == set(TOPICS)
    for topic, sch in by_topic.items():
        assert sch.encoding == "jsonschema" and sch.name == TOPICS[topic][0]
        assert json.loads(sch.data) == TOPICS[topic][1]


def test_attachments_are_the_files_used(drops):
    run, res = drops[0]
    log = read_log(str(res.log_path))
    from drivers.calibration import load_calibration
    cal = load_calibration(run.cfg["calibration"])
    want = {"dropbench.dbc": codec.DBC_PATH, "rig.yaml": run.rig.source,
            "calibration.yaml": cal.source}
    assert set(log.attachments) == set(want)
    for name, path in want.items():
        with open(path, "rb") as f:
            assert log.attachments[name][1] == f.read(), name
    assert log.attachments["dropbench.dbc"][0] == "text/x-dbc"
    # the mcap library's own reader sees them too, with their CRCs checked
    with open(res.log_path, "rb") as f:
        names = {a.name for a in make_reader(f, validate_crcs=True).iter_attachments()}
    assert names == set(want)


def test_log_time_is_ns_on_one_clock_non_decreasing_per_channel(drops):
    for run, res in drops:
        with open(res.log_path, "rb") as f:
            reader = make_reader(f, validate_crcs=True)
            last, t0 = {}, None
            for _, ch, msg in reader.iter_messages(log_time_order=False):
                assert msg.log_time >= last.get(ch.topic, 0), ch.topic
                last[ch.topic] = msg.log_time
                obj = json.loads(msg.data)
                if ch.topic in ("/timing", "/can/rx", "/can/tx", "/valve_status"):
                    # the cycle's loop time, in ns from the log's start: one clock for all
                    if t0 is None:
                        t0 = msg.log_time - round(obj["t"] * 1e9)
                    assert msg.log_time - t0 == pytest.approx(obj["t"] * 1e9, abs=2)
        assert t0 is not None and abs(t0 / 1e9 - __import__("time").time()) < 3600
        # every channel on the same clock: in the clean drop (a sample each cycle to the end)
        # they end within a cycle of each other
        if res.outcome == "ok":
            ends = [v for k, v in last.items() if k not in ("/state", "/events")]
            assert max(ends) - min(ends) <= 2e6


def test_crc_validation_over_the_whole_file(drops):
    for run, res in drops:
        with open(res.log_path, "rb") as f:
            n = sum(1 for _ in make_reader(f, validate_crcs=True).iter_messages())
        assert n == run.log.written > 1000  # every record written, each chunk's CRC right


def test_unreadable_attachment_is_refused_before_the_log_is_created(tmp_path):
    p = tmp_path / "x.mcap"
    with pytest.raises(OSError):
        McapLog(str(p), attachments=[("rig.yaml", tmp_path / "missing.yaml", "x")])
    assert not p.exists()
    assert [a[0] for a in run_attachments(None, "<identity>")] == ["dropbench.dbc"]


def _doctor(path) -> dict:
    """pymcap-cli doctor's findings of severity error/warning by code, and its summary."""
    exe = shutil.which("pymcap-cli", path=os.path.dirname(sys.executable)) or \
        shutil.which("pymcap-cli")
    if exe is None:
        pytest.skip("pymcap-cli not installed (test extra)")
    p = subprocess.run([exe, "doctor", "--strict-message-order", "--format", "jsonl",
                        str(path)], capture_output=True, text=True, timeout=300)
    lines = [json.loads(ln) for ln in p.stdout.splitlines() if ln.startswith("{")]
    summary = [d for d in lines if d.get("type") == "summary"]
    assert summary, p.stdout + p.stderr  # it ran to its end
    bad = {d["code"]: d["message"] for d in lines
           if d.get("type") == "finding" and d.get("severity") in ("error", "warning")}
    return {"bad": bad, "summary": summary[0], "rc": p.returncode}


def test_pymcap_cli_doctor_finds_nothing_the_mcap_library_does_not_also_get(drops, tmp_path):
    # a reference written by the mcap library itself, same shape (JSON schema channels,
    # metadata, an attachment), through its plain Writer and its defaults
    from mcap.writer import Writer
    ref = tmp_path / "ref.mcap"
    with open(ref, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="ref")
        sid = w.register_schema("s", "jsonschema", json.dumps(TOPICS["/timing"][1]).encode())
        cid = w.register_channel("/timing", "json", sid)
        w.add_metadata("run", {"a": "b"})
        w.add_attachment(1, 1, "rig.yaml", "application/yaml", b"a: 1\n")
        for k in range(100):
            w.add_message(cid, log_time=k * 1000, publish_time=k * 1000, sequence=k,
                          data=json.dumps({"t": k}).encode())
        w.finish()
    want = _doctor(ref)
    for _, res in drops:
        got = _doctor(res.log_path)
        assert set(got["bad"]) <= set(want["bad"]), got["bad"]
        assert got["summary"]["errors"] <= want["summary"]["errors"], got["summary"]
        assert got["summary"]["complete"] and got["summary"]["messages"] > 1000
