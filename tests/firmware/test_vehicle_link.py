"""The vehicle link: positions and detections in as MAVLink, velocity setpoints out."""

from __future__ import annotations

import numpy as np

from firmware.node import SETPOINT_VELOCITY_MASK, FirmwareNode, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint

Q = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
_SPT = mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED
IDEAL = {"COV_VEHICLE": 0}  # an ideal vehicle on the link: mission-plane positions, no autopilot


def _autopilot(sysid: int):
    out: list[bytes] = []
    return endpoint(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, out.append), out


def test_setpoint_is_velocity_only_local_ned_with_plane_axes_swapped():
    # Given a robot east of the density peak, told its position over the vehicle link
    vout: list[bytes] = []
    node = FirmwareNode(1, Mission(Q), lambda b: None, IDEAL, vehicle_out=vout.append)
    ap, sent = _autopilot(1)
    ap.local_position_ned_send(0, 0.5, -1.0, 0.0, 0.0, 0.0, 0.0)  # north 0.5, east -1.0
    node.vehicle_in(0, b"".join(sent))
    # When it ticks
    node.tick(0)
    # Then it streams one SET_POSITION_TARGET_LOCAL_NED per tick: velocity only, NED axes
    assert np.allclose(node.z, [-1.0, 0.5])
    (fr,) = FrameReader(wanted=(_SPT,)).feed(vout[0])
    f = dict(zip(mavlink.MAVLink_set_position_target_local_ned_message.ordered_fieldnames, fr.fields))
    assert f["coordinate_frame"] == mavlink.MAV_FRAME_LOCAL_NED
    assert f["type_mask"] == SETPOINT_VELOCITY_MASK == 0x0DC7  # PX4's velocity-only mask
    assert (f["target_system"], f["target_component"]) == (1, mavlink.MAV_COMP_ID_AUTOPILOT1)
    ux, uy = node.setpoint
    assert np.float32(f["vx"]) == uy and np.float32(f["vy"]) == ux and f["vz"] == 0.0
    assert fr.compid == mavlink.MAV_COMP_ID_ONBOARD_COMPUTER


def test_vehicle_link_and_direct_inputs_give_identical_setpoint_bytes():
    # Given two robots, one fed through the vehicle interface calls (as lockstep does) and
    # one through MAVLink bytes on its vehicle link, with the same float32 values
    outs = {"direct": [], "link": []}
    nodes = {k: FirmwareNode(3, Mission(Q), lambda b: None, IDEAL, vehicle_out=outs[k].append) for k in outs}
    ap, sent = _autopilot(3)
    cam, cam_sent = _autopilot(3)
    rng = np.random.default_rng(5)
    for k in range(200):
        t = k * 10_000
        z = np.float32(rng.uniform(-2, 2, 2))
        det = np.float32(rng.uniform(-2, 2, (3, 2)))
        nodes["direct"].set_position(t, float(z[0]), float(z[1]))
        nodes["direct"].set_detections(t, det)
        ap.local_position_ned_send(t // 1000, float(z[1]), float(z[0]), 0.0, 0.0, 0.0, 0.0)
        xs, ys = [0.0] * 16, [0.0] * 16
        xs[:3], ys[:3] = det[:, 0].tolist(), det[:, 1].tolist()
        cam.coverage_detection_send(t, xs, ys, 3)
        nodes["link"].vehicle_in(t, b"".join(sent + cam_sent))
        sent.clear()
        cam_sent.clear()
        for n in nodes.values():
            n.tick(t)
    # Then every setpoint frame is the same, byte for byte
    assert len(outs["direct"]) >= 200 and outs["direct"] == outs["link"]


def test_vehicle_frames_of_another_system_are_ignored():
    node = FirmwareNode(2, Mission(Q), lambda b: None)
    ap, sent = _autopilot(7)
    ap.local_position_ned_send(0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0)
    node.vehicle_in(0, b"".join(sent))
    assert np.all(node.z == 0.0)
