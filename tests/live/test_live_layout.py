"""The Foxglove layout shipped in deploy/foxglove/: generated from bench.foxglove_layout (no
drift), and every message path in it names a field the log declares, of a type its panel can
show (a plot: numbers or booleans; the state panel: the run states)."""
import json
from pathlib import Path

import pytest

from bench.foxglove_layout import LAYOUT_FILE, layout, message_paths
from bench.log_schema import TOPICS

ROOT = Path(__file__).resolve().parents[2]


def _field(path: str) -> dict:
    topic, _, rest = path.partition(".")
    s = TOPICS[topic][1]
    for key in rest.split(".") if rest else []:
        s = s["properties"][key]  # KeyError: a path to nothing
    return s


def _panels(node):
    if node.get("type") == "panel":
        yield node
    for it in node.get("items", []):
        yield from _panels(it["content"])


def test_the_shipped_layout_is_the_generated_one():
    assert json.loads((ROOT / LAYOUT_FILE).read_text()) == layout()


def test_every_path_names_a_declared_field_of_a_showable_type():
    lay = layout()
    paths = message_paths(lay)
    assert len(paths) >= 10
    for panel in _panels(lay["content"]):
        for p in message_paths(panel):
            f = _field(p)
            t = f.get("type")
            types = set(t) if isinstance(t, list) else {t}
            if panel["panelType"] == "Plot":
                assert types & {"number", "integer", "boolean"}, p
            elif panel["panelType"] == "StateTransitions":
                assert f.get("enum") and "IMPACT/CONTROL" in f["enum"], p
            else:
                assert t == "object", p  # a whole message (the events)


@pytest.mark.parametrize("needs", [
    {"/sensors.acc_mq", "/sensors.acc_ms", "/controller.internals.impact"},  # impact marked
    {"/sensors.stroke"}, {"/sensors.force"},
    {"/controller.current_mA", "/valve_status.current_mA"},  # commanded vs measured
    {"/state.to"}])
def test_the_lab_panels_are_there(needs):
    # each need is met by one panel (the series belong together)
    assert any(needs <= set(message_paths(p)) for p in _panels(layout()["content"]))
