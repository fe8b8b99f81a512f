"""A log records the controller config in effect (over the defaults.yaml of its day), so that its
replay stays bit for bit after the defaults change; a log without that record is replayed over
today's defaults and says so."""
import dataclasses
import json

import pytest

import controller.registry as registry
from bench import cli_replay
from bench.config import validate
from bench.replay import load_run, replay
from bench.run import DropRun


@pytest.fixture(scope="module")
def smc_log(tmp_path_factory):
    cfg = validate({"controller": {"smc": {"k": 30.0}}})
    cfg["_source"] = "test"
    d = tmp_path_factory.mktemp("effective") / "run"
    DropRun(cfg, 0.4, "smc", "active", d, lockstep=True).execute()
    return d / "log.mcap", registry.validate_config({"smc": {"k": 30.0}})


@pytest.fixture
def other_defaults(tmp_path, monkeypatch):
    """defaults.yaml as a later release might ship it: other smc gains and start."""
    text = registry._DEFAULTS_PATH.read_text()
    text = text.replace("  anchor: contact ", "  anchor: detection ")
    text = text.replace("  lambda: ", "  lambda: 2", 1)  # (the first lambda: smc's is the only)
    assert "anchor: detection" in text
    p = tmp_path / "defaults.yaml"
    p.write_text(text)
    monkeypatch.setattr(registry, "_DEFAULTS_PATH", p)
    monkeypatch.setattr(registry, "_DEFAULTS_PARSED", {})
    assert registry.validate_config({})["smc"]["anchor"] == "detection"


def test_the_effective_config_is_in_the_log(smc_log):
    path, effective = smc_log
    lr = load_run(str(path))
    assert lr.controller_config_logged and lr.controller_config == json.loads(
        json.dumps(effective))
    assert lr.config["controller"] == {"smc": {"k": 30.0}}  # the section as configured


def test_replay_bit_for_bit_after_the_defaults_changed(smc_log, other_defaults, capsys):
    path, _ = smc_log
    lr = load_run(str(path))
    res = replay(lr)
    assert res.compared > 1000 and res.bit_exact
    # without the record (an older log): today's defaults under the configured section, and the
    # replay no longer matches, which is why the record is kept
    old = dataclasses.replace(lr, controller_config=lr.config["controller"],
                              controller_config_logged=False)
    assert replay(old).mismatches > 0
    assert cli_replay.main([str(path), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["controller_config"] == "logged"


def test_a_log_without_the_record_is_replayed_over_todays_defaults(tmp_path, monkeypatch,
                                                                     capsys):
    from bench.run import drop
    meta = drop.DropRun._metadata
    monkeypatch.setattr(drop.DropRun, "_metadata",
                        lambda self, cal: {k: v for k, v in meta(self, cal).items()
                                           if k != "controller"})
    cfg = validate({})
    cfg["_source"] = "test"
    DropRun(cfg, 0.4, "pid-mq", "semi-active", tmp_path / "r", lockstep=True).execute()
    lr = load_run(str(tmp_path / "r" / "log.mcap"))
    assert not lr.controller_config_logged and lr.controller_config == {}
    assert replay(lr).bit_exact  # today's defaults are still the run's
    assert cli_replay.main([str(tmp_path / "r")]) == 0
    out = capsys.readouterr().out
    assert "replayed over today's defaults.yaml" in out and "bit for bit" in out
