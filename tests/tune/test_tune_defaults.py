"""The shipped defaults (controller/defaults.yaml) on the whole envelope, both actuators: no law
bounces or reaches the end stop anywhere, and each meets the tuning's other hard constraints
(issue 15's goal for the defaults; the gains are the envelope-tuned ones of controller/tuned/)."""
import pytest

from bench.tune.objective import drop_row
from bench.tune.scenarios import default_scenarios
from controller.registry import validate_config
from sim_plant.rig import load_rig

RIG = load_rig()


@pytest.mark.parametrize("actuator", ["active", "semi-active"])
@pytest.mark.parametrize("law", ["pid-ms", "pid-mq", "smc"])
def test_default_gains_feasible_on_the_envelope(law, actuator):
    cfg = validate_config(None)
    bad = []
    for sc in default_scenarios():
        r = drop_row(RIG, sc, law, actuator, cfg)
        assert r["first_peak_mq_mps2"] is not None, sc.label
        if r["bounce"] or r["endstop_hit"] or not r["feasible"]:
            bad.append(f"{sc.label}: {r['why']}")
    assert not bad, bad
