"""The Foxglove layout of ``docs/foxglove-layout.json``: the swarm's map and E(t) in one view.

Built with the Foxglove SDK's layout types (:mod:`foxglove.layouts`), from the topic names
of :mod:`groundstation.mcap`, so the layout and the channels cannot drift apart:

* left, a 3D panel on ``/scene`` seen from above in the ``map`` frame (Q, robots, Voronoi
  cells, intruders, trails);
* right, a plot of ``/coverage/error.E_true`` and ``.E_reported``, a plot of the link loss
  (``/link/stats.all.loss``) and a log panel of ``/events``.

``python -m groundstation.foxglove_layout > docs/foxglove-layout.json`` writes the file.
"""

from __future__ import annotations

import json

from .mcap import FRAME_ID, TOPIC_ERROR, TOPIC_EVENTS, TOPIC_LINK, TOPIC_SCENE


def layout():
    """The layout as :class:`foxglove.layouts.Layout`."""
    import foxglove.layouts as fl

    scene = fl.ThreeDeePanel(
        title="swarm",
        config=fl.ThreeDeeConfig(
            follow_tf=FRAME_ID,
            camera_state=fl.ThreeDeeCameraState(perspective=False, distance=9.0, phi=0.0,
                                                theta_offset=0.0, target=(0.0, 0.0, 0.0)),  # fmt: skip
            topics={TOPIC_SCENE: fl.BaseRendererSceneUpdateTopicSettings(visible=True)},
        ),
    )
    error = fl.PlotPanel(
        title="coverage error E(t)",
        config=fl.PlotConfig(
            paths=[fl.PlotSeries(value=f"{TOPIC_ERROR}.E_true", label="E_true", color="#1f77b4"),
                   fl.PlotSeries(value=f"{TOPIC_ERROR}.E_reported", label="E_reported",
                                 color="#ff7f0e")],  # fmt: skip
            show_legend=True,
            x_axis_val="timestamp",
            y_axis_label="E",
        ),
    )
    loss = fl.PlotPanel(
        title="link loss",
        config=fl.PlotConfig(paths=[fl.PlotSeries(value=f"{TOPIC_LINK}.all.loss", label="loss (all senders)")],
                             show_legend=True, x_axis_val="timestamp", min_y_value=0.0),  # fmt: skip
    )
    events = fl.LogPanel(config=fl.LogConfig(topic_to_render=TOPIC_EVENTS))
    right = fl.SplitContainer(direction="column", items=[
        fl.SplitItem(proportion=3, content=error),
        fl.SplitItem(proportion=2, content=loss),
        fl.SplitItem(proportion=2, content=events),
    ])  # fmt: skip
    return fl.Layout(content=fl.SplitContainer(direction="row", items=[
        fl.SplitItem(proportion=3, content=scene),
        fl.SplitItem(proportion=2, content=right),
    ]))  # fmt: skip


def layout_json() -> str:
    """The layout as the JSON text of ``docs/foxglove-layout.json`` (indented, one trailing newline)."""
    return json.dumps(json.loads(layout().to_json()), indent=2) + "\n"


if __name__ == "__main__":
    print(layout_json(), end="")
