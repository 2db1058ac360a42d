"""The committed dialect module is exactly what mavgen makes of protocol/swarmcov.xml."""

from __future__ import annotations

import pathlib
import re
import xml.etree.ElementTree as ET

import pymavlink
from pymavlink.dialects.v20 import common

from firmware.comms import MAX_MSGID
from protocol import generate
from protocol import mavlink_swarmcov as mavlink


def test_regenerating_the_dialect_gives_the_committed_module(tmp_path: pathlib.Path):
    out = generate.generate(tmp_path / "mavlink_swarmcov.py")
    assert out.read_bytes() == generate.MODULE.read_bytes()


def _shipped_ids() -> dict[int, set[str]]:
    """Message id -> the pymavlink 2.4.50 dialect files (XML definitions and generated
    modules, MAVLink 1 and 2) that define a message with it."""
    root = pathlib.Path(pymavlink.__file__).resolve().parent / "dialects"
    ids: dict[int, set[str]] = {}
    # (not swarmcov.xml/.py themselves, which `swarmcov dialect install` may have put there)
    xmls = sorted(p for p in root.rglob("*.xml") if p.stem != "swarmcov")
    mods = sorted(p for p in root.rglob("*.py") if p.name != "__init__.py" and p.stem != "swarmcov")
    for x in xmls:
        for m in ET.parse(x).getroot().iter("message"):
            ids.setdefault(int(m.get("id")), set()).add(str(x.relative_to(root)))
    for py in mods:
        for m in re.finditer(r"^MAVLINK_MSG_ID_\w+ = (\d+)$", py.read_text(), re.M):
            ids.setdefault(int(m.group(1)), set()).add(str(py.relative_to(root)))
    # the walk really saw the dialects the standard tools default to
    names = {p.name for p in xmls} | {p.name for p in mods}
    assert {"ardupilotmega.xml", "all.xml", "ardupilotmega.py", "all.py", "cubepilot.xml"} <= names
    assert len(xmls) >= 30 and len(mods) >= 30
    return ids


def _ours() -> list[int]:
    common_ids = set(common.mavlink_map)
    return sorted(mid for mid in mavlink.mavlink_map if mid not in common_ids)


def test_dialect_ids_collide_with_no_message_of_any_dialect_pymavlink_ships():
    ours = _ours()
    assert ours == [mavlink.MAVLINK_MSG_ID_COVERAGE_STATE, mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING,
                    mavlink.MAVLINK_MSG_ID_COVERAGE_DETECTION]  # fmt: skip
    shipped = _shipped_ids()
    assert 50001 in shipped and "v20/cubepilot.xml" in shipped[50001]  # the old ids' Herelink owners
    clashes = {mid: sorted(shipped[mid]) for mid in ours if mid in shipped}
    assert clashes == {}
    assert all(mid < MAX_MSGID for mid in ours)  # the compiled receive task's tables reach them


def test_dialect_is_mavlink2_with_the_coverage_fields():
    assert mavlink.WIRE_PROTOCOL_VERSION == "2.0"
    # COVERAGE_STATE carries what the issue asks: E_i, M_V, C_V, controller id, neighbours
    fields = mavlink.MAVLink_coverage_state_message.fieldnames
    for f in ("error", "mass", "centroid_x", "centroid_y", "controller", "neighbours"):
        assert f in fields
    # and the payload fits a MAVLink 2 frame
    assert mavlink.MAVLink_coverage_state_message.unpacker.size <= 255
