"""Rig files: the default rig's derived values and one test per kind of bad file."""
import math

import pytest
import yaml

from sim_plant.rig import RigError, default_rig_path, load_rig

MINIMAL = {
    "masses": {"mq": 10.0, "ms": 50.0, "mns": 10.0},
    "upper": {"kq": 20000.0, "xi": 0.05},
    "suspension": {"ks": 10000.0, "xi_compression": 0.5, "xi_extension": 0.8, "stroke_max": 0.25},
    "tire": {"kp": 200000.0},
}


def _write(tmp_path, doc, name="rig.yaml"):
    p = tmp_path / name
    p.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc))
    return p


def _error(tmp_path, doc) -> str:
    p = _write(tmp_path, doc)
    with pytest.raises(RigError) as e:
        load_rig(p)
    msg = str(e.value)
    assert "\n" not in msg and str(p) in msg  # one line, names the file
    return msg


def _with(section, key, value):
    doc = {k: dict(v) for k, v in MINIMAL.items()}
    if value is _DEL:
        del doc[section][key]
    else:
        doc[section][key] = value
    return doc


_DEL = object()


def test_default_rig_derived_values():
    r = load_rig()
    assert r.f_q == pytest.approx(7.5)
    assert r.cq == pytest.approx(2 * 0.03 * math.sqrt(r.kq * r.mq))
    assert r.cs_compression == pytest.approx(2 * 0.6 * math.sqrt(r.ks * r.ms))
    assert r.cs_extension == pytest.approx(2 * 0.9 * math.sqrt(r.ks * r.ms))
    assert r.kp == 250000.0 and r.stroke_max == 0.3 and r.drop_max == 0.76
    assert r.source == str(default_rig_path())


def test_minimal_rig_gets_default_optional_sections(tmp_path):
    r = load_rig(_write(tmp_path, MINIMAL))
    d = load_rig()
    assert (r.mq, r.kq, r.ks, r.kp) == (10.0, 20000.0, 10000.0, 200000.0)
    assert r.valve == d.valve and r.sensors == d.sensors


def test_upper_given_by_frequency(tmp_path):
    doc = dict(MINIMAL, upper={"f_q": 6.0, "xi": 0.07})
    r = load_rig(_write(tmp_path, doc))
    assert r.f_q == pytest.approx(6.0) and r.xi_q == 0.07


def test_missing_file(tmp_path):
    with pytest.raises(RigError, match="nope.yaml: cannot read"):
        load_rig(tmp_path / "nope.yaml")


def test_invalid_yaml(tmp_path):
    assert "line 2: invalid YAML" in _error(tmp_path, "masses: {mq: 1\n  bad: [\n")


def test_not_a_mapping(tmp_path):
    assert "top level: expected a mapping, got a list" in _error(tmp_path, "- 1\n- 2\n")


def test_missing_section(tmp_path):
    doc = {k: v for k, v in MINIMAL.items() if k != "tire"}
    assert "tire: missing section" in _error(tmp_path, doc)


def test_unknown_section(tmp_path):
    assert "wheels: unknown key (known: name, gravity, masses" in _error(tmp_path, dict(MINIMAL, wheels={}))


def test_unknown_key(tmp_path):
    assert "masses.mz: unknown key" in _error(tmp_path, _with("masses", "mz", 3.0))


def test_missing_key(tmp_path):
    assert "suspension.ks: missing key" in _error(tmp_path, _with("suspension", "ks", _DEL))


def test_negative_mass(tmp_path):
    assert "masses.ms: must be > 0, got -50" in _error(tmp_path, _with("masses", "ms", -50))


def test_negative_damping_rate(tmp_path):
    msg = _error(tmp_path, _with("suspension", "xi_extension", -0.1))
    assert "suspension.xi_extension: must be >= 0" in msg


def test_not_a_number(tmp_path):
    assert "tire.kp: expected a number, got 'stiff'" in _error(tmp_path, _with("tire", "kp", "stiff"))


def test_boolean_is_not_a_number(tmp_path):
    assert "masses.mq: expected a number, got True" in _error(tmp_path, _with("masses", "mq", True))


def test_non_finite(tmp_path):
    assert "tire.kp: must be finite" in _error(tmp_path, _with("tire", "kp", float("inf")))


def test_section_not_a_mapping(tmp_path):
    assert "tire: expected a mapping" in _error(tmp_path, dict(MINIMAL, tire=250000))


def test_upper_needs_exactly_one_stiffness(tmp_path):
    doc = dict(MINIMAL, upper={"kq": 1000.0, "f_q": 7.0, "xi": 0.03})
    assert "upper.kq: give exactly one of kq or f_q" in _error(tmp_path, doc)


def test_inconsistent_valve(tmp_path):
    v = dict(yaml.safe_load(default_rig_path().read_text())["valve"], i_sat_mA=2.0)
    assert "valve.i_sat_mA: must exceed i_deadband_mA" in _error(tmp_path, dict(MINIMAL, valve=v))


def test_sensor_key_is_named_in_full(tmp_path):
    s = yaml.safe_load(default_rig_path().read_text())["sensors"]
    s["force"] = dict(s["force"], range=-1.0)
    assert "sensors.force.range: must be > 0" in _error(tmp_path, dict(MINIMAL, sensors=s))


def test_yaml11_exponent_without_a_dot(tmp_path):
    """PyYAML reads `kp: 1e12` as the string '1e12' (YAML 1.1): the message says how to write it."""
    msg = _error(tmp_path, "masses: {mq: 10.0, ms: 50.0, mns: 10.0}\nupper: {kq: 20000.0, xi: 0.05}\n"
                           "suspension: {ks: 10000.0, xi_compression: 0.5, xi_extension: 0.8, "
                           "stroke_max: 0.25}\ntire: {kp: 1e12}\n")
    assert msg.endswith("tire.kp: expected a number (YAML 1.1 reads 1e12 as a string: write "
                        "1.0e+12), got '1e12'")
    # the advice is right: what it says to write is a number to PyYAML, and so is the rig then
    assert yaml.safe_load("kp: 1.0e+12") == {"kp": 1.0e12}
    p = _write(tmp_path, dict(MINIMAL, tire={"kp": 1.0e12}))
    assert load_rig(p).kp == 1.0e12


def test_partial_optional_section_is_refused_not_patched(tmp_path):
    """A section given is checked in full: half a valve is an error, not the default's other half."""
    assert "valve.i_sat_mA: missing key" in _error(tmp_path, dict(MINIMAL, valve={"i_deadband_mA": 1}))


def test_string_where_a_name_belongs(tmp_path):
    assert "name: expected a string, got 5" in _error(tmp_path, dict(MINIMAL, name=5))
