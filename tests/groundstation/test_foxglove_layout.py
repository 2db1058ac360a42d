"""docs/foxglove-layout.json: generated from the channels it shows, and only topics a recording has."""

from __future__ import annotations

import argparse
import json
import pathlib

from mcap.reader import make_reader

from groundstation.foxglove_layout import layout_json
from sitl.app.runner import run_and_write
from sitl.sim.scenario import load

DOC = pathlib.Path(__file__).resolve().parents[2] / "docs" / "foxglove-layout.json"


def _topics_in(node, out: set[str]) -> set[str]:
    """Every topic a layout names: 3D topic keys, plot series paths, a log panel's topic."""
    if isinstance(node, dict):
        for k, v in node.items():
            if k == "topics" and isinstance(v, dict):
                out.update(v)
            elif k in ("value", "topicToRender") and isinstance(v, str) and v.startswith("/"):
                out.add(v.split(".", 1)[0].split("{", 1)[0])
            else:
                _topics_in(v, out)
    elif isinstance(node, list):
        for v in node:
            _topics_in(v, out)
    return out


def test_the_committed_layout_is_the_generated_one():
    assert DOC.read_text() == layout_json()


def test_the_layout_shows_the_map_and_e_of_t_from_topics_a_recording_has(tmp_path):
    # Given a short run's run.mcap
    args = argparse.Namespace(controller=None, duration=0.3, seed=None, noise=None, detect_noise=None,
                              disturbance=None, param=[])  # fmt: skip
    run_and_write(load("5r1i"), tmp_path, args, figures=False)
    with open(tmp_path / "run.mcap", "rb") as f:
        recorded = {c.topic for c in make_reader(f).get_summary().channels.values()}
    doc = json.loads(DOC.read_text())
    # Then every topic of the layout is recorded, and the scene and both E series are shown
    named = _topics_in(doc, set())
    assert named <= recorded
    text = DOC.read_text()
    assert '"panelType": "ThreeDee"' in text and '"/scene"' in text
    assert "/coverage/error.E_true" in text and "/coverage/error.E_reported" in text
    # and the flight-state rows read a field the recording's COVERAGE_STATE schema has
    with open(tmp_path / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    schema = next(summary.schemas[c.schema_id] for c in summary.channels.values() if c.topic == "/robot/coverage_state")
    assert "flight_state_name" in json.loads(schema.data)["properties"]
    assert '"/robot/coverage_state{sysid==1}.flight_state_name"' in text
