"""The Foxglove layout the lab uses for a drop (live or from a log), built with the SDK's layout
types (`foxglove.layouts`) from the log's own topics:

    python -m bench.foxglove_layout > deploy/foxglove/dropbench-layout.json

Panels: mq and ms acceleration with the impact marked (the controller's impact flag, a step on
the right axis), stroke, damper force (measured and the law's target), valve current commanded vs
measured, the run state (transitions, and the state of each controller step), the events (faults).
Every message path in it names a field declared in bench/log_schema.py (tests/live/test_live_layout.py).
"""
from __future__ import annotations

import json
import sys

LAYOUT_FILE = "deploy/foxglove/dropbench-layout.json"


def _plot(title: str, series: list, y_label: str, right: list = (), right_label: str = ""):
    import foxglove.layouts as fl
    paths = [fl.PlotSeries(value=v, label=lbl, timestamp_method="receiveTime", enabled=True)
             for v, lbl in series]
    paths += [fl.PlotSeries(value=v, label=lbl, timestamp_method="receiveTime", enabled=True,
                            use_right_y_axis=True, line_interpolation="step")
              for v, lbl in right]
    cfg = fl.PlotConfig(paths=paths, show_legend=True, legend_display="top", is_synced=True,
                        x_axis_val="timestamp", y_axis_label=y_label,
                        show_x_axis_labels=True, show_y_axis_labels=True)
    if right:
        cfg.right_y_axis = fl.PlotRightAxis(label=right_label, min=-0.1, max=1.1)
    return fl.PlotPanel(title=title, config=cfg)


def layout() -> dict:
    import foxglove.layouts as fl
    acc = _plot("Acceleration mq / ms (specific force), impact marked",
                [("/sensors.acc_mq", "acc_mq [m/s^2]"), ("/sensors.acc_ms", "acc_ms [m/s^2]")],
                "m/s^2", right=[("/controller.internals.impact", "impact detected")],
                right_label="impact")
    stroke = _plot("Stroke (positive in compression)",
                   [("/sensors.stroke", "stroke LVDT [m]"),
                    ("/estimator.stroke_hat", "stroke estimated [m]")], "m")
    force = _plot("Damper force",
                  [("/sensors.force", "force transducer [N]"),
                   ("/controller.target_force_N", "target [N]")], "N")
    valve = _plot("Valve current: commanded vs measured",
                  [("/controller.current_mA", "commanded [mA]"),
                   ("/valve_status.current_mA", "measured [mA]")], "mA")
    state = fl.StateTransitionsPanel(title="Run state", config=fl.StateTransitionsConfig(
        paths=[fl.StateTransitionsSeries(value="/state.to", label="transition to",
                                         timestamp_method="receiveTime"),
               fl.StateTransitionsSeries(value="/controller.state", label="at each step",
                                         timestamp_method="receiveTime")],
        is_synced=True, show_points=True))
    events = fl.RawMessagesPanel(title="Events (faults, warnings)",
                                 config=fl.RawMessagesConfig(topic_path="/events"))

    def split(direction, *items):
        return fl.SplitContainer(direction=direction, items=[
            fl.SplitItem(proportion=p, content=c) for p, c in items])
    content = split("row",
                    (2, split("column", (2, acc), (1, stroke), (1, force))),
                    (1, split("column", (1, valve), (1, state), (1, events))))
    return json.loads(fl.Layout(content=content).to_json())


def message_paths(obj) -> list[str]:
    """Every message path (`/topic.field...`) a layout's panels name."""
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            if k in ("value", "topicPath") and isinstance(v, str) and v.startswith("/"):
                out.append(v)
            else:
                out += message_paths(v)
    elif isinstance(obj, list):
        for v in obj:
            out += message_paths(v)
    return out


if __name__ == "__main__":  # (the generator of the shipped file, not a console script)
    json.dump(layout(), sys.stdout, indent=2)
    sys.stdout.write("\n")
