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
    ("loop:\n  rate_hz: 0\n", "loop.rate_hz", "must be >= 50, got 0"),
    ("loop:\n  rate_hz: .nan\n", "loop.rate_hz", "finite"),
    ("bus:\n  interface: udp_multicast\n", "bus.interface", "expected one of unixcan, virtual, "
     "socketcan, got 'udp_multicast'"),
    ("realtime:\n  priority: 1.5\n", "realtime.priority", "expected an integer"),
    ("realtime:\n  cpus: [a]\n", "realtime.cpus[0]", "expected an integer, got 'a'"),
    ("preflight:\n  max_drop_m: 0.9\n", "preflight.max_drop_m", "must be <= 0.76, got 0.9"),
    ("run:\n  controller: lqr\n", "run.controller", "expected one of passive, pid-ms, pid-mq, smc"),
    ("loop:\n  rate_hz: 1e3\n", "loop.rate_hz", "YAML 1.1 reads 1e3 as a string: write 1.0e+3"),
    ("loop:\n  spin_us: 2.5e2\n", "loop.spin_us", "reads 2.5e2 as a string: write 2.5e+2"),
    ("loop:\n  spin_us: nan\n", "loop.spin_us", "(YAML spells it .nan, with the dot), got 'nan'"),
    ("log:\n  queue_size: 5e4\n", "log.queue_size", "write 5.0e+4"),
    ("run:\n  out_dir: no\n", "run.out_dir", "quote it"),
    ("loop:\n  lockstep: 1\n", "loop.lockstep", "expected true or false, got 1"),
    ("realtime:\n  cpus: 1\n", "realtime.cpus", "expected a list"),
    ("plant:\n  seed: -1\n", "plant.seed", "must be >= 0, got -1"),
    ("rig: 5\n", "rig", "expected a string, got 5"),
    ("bus:\n  channel: null\n", "bus.channel", "must not be null"),
    ("controller: 3\n", "controller", "expected a mapping"),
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
    with pytest.raises(ConfigError, match=r"broken.yaml: line \d+: invalid YAML"):
        load_config(str(p))


def test_validate_of_nothing_is_the_packaged_default():
    """One place for each default: bench/default.yaml (the schema holds none of its own)."""
    cfg = load_config()
    cfg.pop("_source")
    assert validate({}) == validate(None) == cfg
    assert cfg["faults"]["sensor_timeout_cycles"] == 10 and cfg["faults"]["overrun_budget"] == 25
    assert cfg["realtime"]["priority"] == 50 and cfg["plant"]["priority"] == 40
    # a partial config gets the packaged values for every key it does not set (the fault
    # budgets counted in cycles: the packaged times, at the config's rate)
    part = validate({"loop": {"rate_hz": 2000}})
    assert part["loop"]["rate_hz"] == 2000.0
    assert part["faults"] == {**cfg["faults"], "sensor_timeout_cycles": 20, "overrun_budget": 50}


def test_every_schema_key_has_its_default_in_the_yaml():
    import yaml
    from bench.config import SCHEMA, default_path
    from bench.schema import Section
    doc = yaml.safe_load(open(default_path()))

    def walk(sec, d, prefix):
        for k, spec in sec.fields.items():
            assert k in d, f"{prefix}{k} has no default in bench/default.yaml"
            if isinstance(spec, Section):
                walk(spec, d[k], f"{prefix}{k}.")
    walk(SCHEMA, doc, "")


def test_file_paths_are_relative_to_the_config_file(tmp_path):
    import shutil

    from drivers.codec import DBC_PATH
    from sim_plant.rig import default_rig_path
    sub = tmp_path / "lab"
    (sub / "rigs").mkdir(parents=True)
    shutil.copy(default_rig_path(), sub / "rigs" / "bench1.yaml")
    shutil.copy(default_rig_path(), sub / "r.yaml")
    cal = tmp_path / "abs" / "cal.yaml"  # (read: the files a config names must exist)
    cal.parent.mkdir()
    shutil.copy(DBC_PATH.with_name("calibration.yaml"), cal)
    p = sub / "c.yaml"
    p.write_text(f"rig: rigs/bench1.yaml\ncalibration: {cal}\nplant:\n  rig: r.yaml\n")
    cfg = load_config(str(p))
    assert cfg["rig"] == str(sub / "rigs" / "bench1.yaml")
    assert cfg["calibration"] == str(cal)
    assert cfg["plant"]["rig"] == str(sub / "r.yaml")


def test_a_config_at_another_rate_keeps_the_default_budgets_time():
    # 5 kHz with the 1 kHz default's 10 cycles was a 2 ms silence timeout, under this host's
    # plant stalls (SENSOR_SILENT in 4 of 6 10 s runs); a budget the config gives is kept
    from bench.config import validate
    d = validate({})["faults"]
    f = validate({"loop": {"rate_hz": 5000.0}})["faults"]
    assert (f["sensor_timeout_cycles"], f["overrun_budget"]) == (
        5 * d["sensor_timeout_cycles"], 5 * d["overrun_budget"])
    own = validate({"loop": {"rate_hz": 5000.0}, "faults": {"sensor_timeout_cycles": 3}})
    assert own["faults"]["sensor_timeout_cycles"] == 3
    assert own["faults"]["overrun_budget"] == 5 * d["overrun_budget"]
    assert validate({"loop": {"rate_hz": 200.0}})["faults"]["sensor_timeout_cycles"] == 2
    # 10 kHz: 100 cycles would let the 7-bit sample counter wrap; capped as --rate caps it (a
    # config that only set the rate was refused, naming a value not in it)
    from bench import sample_counter
    f10 = validate({"loop": {"rate_hz": 10000.0}})["faults"]
    assert f10["sensor_timeout_cycles"] == sample_counter.max_timeout_cycles(10000.0, 10000.0)
    with pytest.raises(ConfigError, match="sensor_timeout_cycles: 100 at loop.rate_hz 10000"):
        validate({"loop": {"rate_hz": 10000.0}, "faults": {"sensor_timeout_cycles": 100}})
    assert validate({})["faults"] == d  # (the defaults themselves untouched)
