"""The tuned files shipped in controller/tuned/ and sim_plant/rigs/tuned-*.yaml: read as they are,
feasible where the envelope binds, and never below the bound on the same scenario."""
from pathlib import Path

import pytest

from bench.tune.bound import bound
from bench.tune.objective import drop_row
from bench.tune.scenarios import Scenario
from controller.registry import load_config
from sim_plant.rig import load_rig

ROOT = Path(__file__).resolve().parents[1]
TUNED = ROOT / "controller" / "tuned"


def _cases():
    """(config, law, actuator, rig) of each shipped config, from its header's target line."""
    out = []
    for p in sorted(TUNED.glob("*.yaml")):
        first = p.read_text().splitlines()[0]
        head = p.read_text().split("\n# ")
        target = next(h for h in head if h.startswith("target: "))
        label = target.split("target: ", 1)[1].split(" on rig ")[0]
        if label.startswith("semi-active ("):
            law, act = label[len("semi-active ("):-1], "semi-active"
            rig = ROOT / "sim_plant" / "rigs" / f"tuned-{p.stem}.yaml"
        else:
            law, act = label.split(" --actuator ")
            rig = None
        out.append(pytest.param(p, law, act, rig, id=p.stem))
        assert first.startswith("# Controller config")
    return out


@pytest.mark.parametrize("path, law, actuator, rig_path", _cases())
def test_tuned_law_feasible_and_not_below_the_bound(path, law, actuator, rig_path):
    cfg = load_config(path)
    rig = load_rig(rig_path)
    for sc in (Scenario(0.682, 0.9, 0), Scenario(0.171, 1.1, 1)):
        r = drop_row(rig, sc, law, actuator, cfg)
        if "0.4m" not in path.stem:  # tuned on the envelope: feasible on it
            assert r["feasible"], (sc.label, r["why"])
        if r["feasible"]:
            b = bound(rig, sc, actuator, cfg)
            assert r["first_peak_mq_mps2"] >= b.bound_first_peak_mq_mps2, sc.label


def test_tuned_passive_law_rig_is_feasible_at_the_extremes():
    rig = load_rig(ROOT / "sim_plant" / "rigs" / "tuned-passive-law.yaml")
    assert rig.position_gain > 0.0
    for sc in (Scenario(0.682, 1.1, 0), Scenario(0.682, 0.9, 0), Scenario(0.171, 0.9, 0)):
        r = drop_row(rig, sc, None, "passive")
        assert r["feasible"], (sc.label, r["why"])
