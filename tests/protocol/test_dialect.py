"""The committed dialect module is exactly what mavgen makes of protocol/swarmcov.xml."""

from __future__ import annotations

import pathlib

from protocol import generate
from protocol import mavlink_swarmcov as mavlink


def test_regenerating_the_dialect_gives_the_committed_module(tmp_path: pathlib.Path):
    out = generate.generate(tmp_path / "mavlink_swarmcov.py")
    assert out.read_bytes() == generate.MODULE.read_bytes()


def test_dialect_is_mavlink2_with_coverage_messages_clear_of_common_ids():
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    ours = [m for m in (mavlink.MAVLINK_MSG_ID_COVERAGE_STATE, mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING)]
    for mid in ours:
        assert mid >= 50000 and not (11000 <= mid <= 11999)
        assert mid in mavlink.mavlink_map
    # COVERAGE_STATE carries what the issue asks: E_i, M_V, C_V, controller id, neighbours
    fields = mavlink.MAVLink_coverage_state_message.fieldnames
    for f in ("error", "mass", "centroid_x", "centroid_y", "controller", "neighbours"):
        assert f in fields
    # and the payload fits a MAVLink 2 frame
    assert mavlink.MAVLink_coverage_state_message.unpacker.size <= 255
