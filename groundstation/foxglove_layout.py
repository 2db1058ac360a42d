"""The Foxglove layout of ``docs/foxglove-layout.json``: the swarm's map and E(t) in one view.

Built with the Foxglove SDK's layout types (:mod:`foxglove.layouts`), from the topic names
of :mod:`groundstation.mcap`, so the layout and the channels cannot drift apart:

* left, a 3D panel on ``/scene`` seen from above in the ``map`` frame (Q, robots, Voronoi
  cells, intruders, trails);
* right, a plot of ``/coverage/error.E_true`` and ``.E_reported``; tabs with the link loss
  (``/link/stats.all.loss``) and the flight states of robots 1..9
  (``/robot/coverage_state{sysid==N}.flight_state_name``); a log panel of ``/events``.

``python -m groundstation.foxglove_layout > docs/foxglove-layout.json`` writes the file.
"""

from __future__ import annotations

import json

from protocol import mavlink_swarmcov as mavlink

from .mcap import FRAME_ID, ROBOT_TOPICS, TOPIC_ERROR, TOPIC_EVENTS, TOPIC_LINK, TOPIC_SCENE

FLIGHT_ROBOTS = range(1, 10)  # the flight-state panel's rows: the paper scenarios' robots


def layout():
    """The layout as :class:`foxglove.layouts.Layout`."""
    import foxglove.layouts as fl

    scene = fl.ThreeDeePanel(
        title="swarm",
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME_ID,
            camera_state=fl.ThreeDeeCameraState(
                perspective=False, distance=9.0, phi=0.0, theta_offset=0.0, target=(0.0, 0.0, 0.0)
            ),
            topics={TOPIC_SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    error = fl.PlotPanel(
        title="coverage error E(t)",
        config=fl.PlotConfig(
            paths=[
                fl.PlotSeries(value=f"{TOPIC_ERROR}.E_true", label="E_true", color="#1f77b4"),
                fl.PlotSeries(value=f"{TOPIC_ERROR}.E_reported", label="E_reported", color="#ff7f0e"),
            ],
            show_legend=True,
            x_axis_val="timestamp",
            y_axis_label="E",
        ),
    )
    loss = fl.PlotPanel(
        title="link loss",
        config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"{TOPIC_LINK}.all.loss", label="loss (all senders)")],
            show_legend=True,
            x_axis_val="timestamp",
            min_y_value=0.0,
        ),
    )
    state_topic = ROBOT_TOPICS[mavlink.MAVLINK_MSG_ID_COVERAGE_STATE]
    rows = [
        fl.StateTransitionsSeries(value=f"{state_topic}{{sysid=={i}}}.flight_state_name", label=f"robot {i}")
        for i in FLIGHT_ROBOTS
    ]
    flight = fl.StateTransitionsPanel(title="flight states", config=fl.StateTransitionsConfig(paths=rows))
    events = fl.LogPanel(config=fl.LogConfig(topic_to_render=TOPIC_EVENTS))
    tabs = fl.TabContainer(
        tabs=[fl.TabItem(title="link loss", content=loss), fl.TabItem(title="flight states", content=flight)]
    )
    right = fl.SplitContainer(
        direction="column",
        items=[
            fl.SplitItem(proportion=3, content=error),
            fl.SplitItem(proportion=3, content=tabs),
            fl.SplitItem(proportion=2, content=events),
        ],
    )
    return fl.Layout(
        content=fl.SplitContainer(
            direction="row",
            items=[fl.SplitItem(proportion=3, content=scene), fl.SplitItem(proportion=2, content=right)],
        )
    )


def layout_json() -> str:
    """The layout as the JSON text of ``docs/foxglove-layout.json`` (indented, one trailing newline)."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
