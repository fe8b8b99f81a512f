"""Config: packaged files load, and every kind of bad value is one line naming file and key."""
import pytest

from bench.config import ConfigError, load_config, validate


def test_packaged_configs_load():
    d = load_config()
    assert d["bus"]["interface"] == "unixcan" and d["plant"]["process"] is True
    assert d["loop"]["lockstep"] is False
    lab = load_config("bench/lab.yaml")
    assert lab["bus"] == {**lab["bus"], "interface": "socketcan", "channel": "can0"}
    assert lab["plant"] is None and lab["run"]["confirm_arm"] and lab["run"]["real_rig"]


def test_defaults_fill_missing_keys():
    cfg = validate({"loop": {"rate_hz": 500}})
    assert cfg["loop"]["rate_hz"] == 500.0 and isinstance(cfg["loop"]["rate_hz"], float)
    assert cfg["loop"]["duration_s"] == 1.5


@pytest.mark.parametrize("text,key,what", [
    ("loop:\n  rate_hz: 1000\n  ratehz: 5\n", "loop.ratehz", "unknown key"),
    ("lop: {}\n", "lop", "unknown key"),
    ("loop:\n  rate_hz: fast\n", "loop.rate_hz", "expected a number"),
    ("loop:\n  rate_hz: true\n", "loop.rate_hz", "expected a number"),
    ("loop:\n  rate_hz: 0\n", "loop.rate_hz", "out of range"),
    ("loop:\n  rate_hz: .nan\n", "loop.rate_hz", "finite"),
    ("bus:\n  interface: udp_multicast\n", "bus.interface", "not one of"),
    ("realtime:\n  priority: 1.5\n", "realtime.priority", "expected an integer"),
    ("realtime:\n  cpus: [a]\n", "realtime.cpus[0]", "non-negative integer"),
    ("preflight:\n  max_drop_m: 0.9\n", "preflight.max_drop_m", "out of range"),
    ("run:\n  controller: lqr\n", "run.controller", "not one of"),
    ("loop: 5\n", "loop", "expected a mapping"),
    ("- 1\n- 2\n", "top level", "expected a mapping"),
    ("run:\n  real_rig: true\n", "plant", "must be null"),
    ("faults:\n  sensor_timeout_cycles: 62\n", "faults.sensor_timeout_cycles", "sample counter"),
])
def test_bad_values_name_file_and_key(tmp_path, text, key, what):
    p = tmp_path / "bad.yaml"
    p.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_config(str(p))
    msg = str(e.value)
    assert "\n" not in msg
    assert msg.startswith(str(p)) and key in msg and what in msg


def test_unreadable_and_invalid_yaml(tmp_path):
    with pytest.raises(ConfigError, match="cannot read config"):
        load_config(str(tmp_path / "missing.yaml"))
    p = tmp_path / "broken.yaml"
    p.write_text("loop: [1,\n")
    with pytest.raises(ConfigError, match=r"broken.yaml: line \d+: YAML error"):
        load_config(str(p))


def test_file_paths_are_relative_to_the_config_file(tmp_path):
    sub = tmp_path / "lab"
    sub.mkdir()
    p = sub / "c.yaml"
    p.write_text("rig: rigs/bench1.yaml\ncalibration: /abs/cal.yaml\nplant:\n  rig: r.yaml\n")
    cfg = load_config(str(p))
    assert cfg["rig"] == str(sub / "rigs" / "bench1.yaml")
    assert cfg["calibration"] == "/abs/cal.yaml"
    assert cfg["plant"]["rig"] == str(sub / "r.yaml")
