"""The node's telemetry on the compiled encoders: pymavlink's bytes, one sequence per identity.

Each test runs two nodes on the same inputs, one sending its hot messages through the
compiled encoders (the default), one through pymavlink (``telemetry.compiled = False``,
the path a signed node takes), and compares every byte both put on the radio and the
vehicle link.
"""

from __future__ import annotations

import numpy as np

from firmware import flight as FL
from firmware.control import MODE_NAMES
from firmware.node import FirmwareNode, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import COVERAGE_COMPID, FrameReader, endpoint
from protocol.signing import SigningConfig
from tests.firmware.test_companion import Rig
from tests.firmware.test_properties import I3, R9, SQUARE

ORIGIN = (47.397742, 8.545594, 488.0)
HOT = {mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED, mavlink.MAVLINK_MSG_ID_GLOBAL_POSITION_INT,
       mavlink.MAVLINK_MSG_ID_COVERAGE_STATE, mavlink.MAVLINK_MSG_ID_HEARTBEAT}  # fmt: skip


def frames(data: list[bytes]) -> list:
    r = FrameReader(wanted=tuple(mavlink.mavlink_map))
    out = [f for d in data for f in r.feed(d)]
    assert r.frames_bad == 0
    return out


def assert_one_sequence_per_identity(fr: list) -> None:
    by_id: dict[tuple[int, int], list[int]] = {}
    for f in fr:
        by_id.setdefault((f.sysid, f.compid), []).append(f.seq)
    for ident, seq in by_id.items():
        assert seq == [(seq[0] + k) % 256 for k in range(len(seq))], ident


class Vehicle:
    """An ideal-vehicle node of 9R3I (robot 4) with a vehicle link, its neighbours heard, and
    a ground station asking for the parameter list now and then."""

    def __init__(self, controller: str, compiled: bool, signing: SigningConfig | None = None) -> None:
        self.radio: list[bytes] = []
        self.vehicle: list[bytes] = []
        self.node = FirmwareNode(4, Mission(SQUARE, origin=ORIGIN), self.radio.append,
                                 {"CTL_MODE": MODE_NAMES.index(controller), "COV_VEHICLE": 0}, signing=signing,
                                 vehicle_out=self.vehicle.append)  # fmt: skip
        self.node.telemetry.compiled = compiled
        self.gcs_out: list[bytes] = []
        self.gcs = endpoint(255, mavlink.MAV_COMP_ID_MISSIONPLANNER, self.gcs_out.append)
        if signing is not None:
            signing.attach(self.gcs)

    def run(self, ticks: int) -> None:
        node = self.node
        for k in range(ticks):
            t = k * node.period_us
            if k % 170 == 5:
                self.gcs.param_request_list_send(4, 0)  # PARAM_VALUEs interleave with telemetry
            for d in self.gcs_out:
                node.radio_in(t, d)
            self.gcs_out.clear()
            for j, (x, y) in enumerate(R9):
                if j != 3:
                    node.nbr.hear_position(t, j + 1, float(x), float(y))
                    node.nbr.hear_centroid(t, j + 1, float(x) + 0.1, float(y))
            # a robot that drifts, loses its fix for 0.5 s and finds it again
            if not 150 <= k < 200:
                node.set_position(t, float(R9[3, 0]) + 3e-4 * k, float(R9[3, 1]) - 1e-4 * k)
            node.set_detections(t, I3 + 1e-3 * k)
            node.tick(t)


def test_an_ideal_vehicles_telemetry_is_byte_for_byte_the_pymavlink_path():
    for controller in ("lloyd", "scat", "rafc"):
        # Given two identical robots, compiled and pymavlink telemetry, for 5 s
        a, b = Vehicle(controller, True), Vehicle(controller, False)
        a.run(500)
        b.run(500)
        # Then they sent the same bytes on the radio and the vehicle link
        assert a.radio == b.radio and a.vehicle == b.vehicle, controller
        fr = frames(a.radio)
        kinds = {f.msgid for f in fr}
        assert HOT | {mavlink.MAVLINK_MSG_ID_PARAM_VALUE, mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING} <= kinds
        assert {f.msgid for f in frames(a.vehicle)} >= {mavlink.MAVLINK_MSG_ID_HEARTBEAT}
        # ...and each (sysid, compid) is one gap-free sequence, compiled and pymavlink frames mixed
        assert {(f.sysid, f.compid) for f in fr} == {(4, 1), (4, COVERAGE_COMPID)}
        assert_one_sequence_per_identity(fr)
        assert_one_sequence_per_identity(frames(a.vehicle))


def test_a_companions_telemetry_of_both_identities_is_the_pymavlink_path():
    # Given two companion rigs (node + PX4-like autopilot), compiled and pymavlink telemetry
    a, b = Rig(), Rig()
    b.node.telemetry.compiled = False
    # When both fly from the ground into coverage and 3 s on
    for rig in (a, b):
        rig.until(FL.FS_COVER)
        rig.step(300)
    # Then both links carried the same bytes
    assert a.t == b.t and a.radio == b.radio and a.vehicle == b.vehicle
    fr = frames(a.radio)
    ours = [f for f in fr if f.compid in (191, COVERAGE_COMPID)]
    assert HOT <= {f.msgid for f in ours}
    assert_one_sequence_per_identity(ours)  # forwarded autopilot frames keep their own
    assert_one_sequence_per_identity(frames(a.vehicle))
    # ...with the vehicle's altitude and measured velocity in LOCAL_POSITION_NED
    lpn = [f for f in ours if f.msgid == mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED]
    assert any(f.fields[3] != 0.0 for f in lpn)


def test_a_signed_robot_signs_its_hot_messages_through_pymavlink():
    # Given a signed robot whose telemetry would otherwise be compiled
    cfg = SigningConfig(key=bytes(range(32)), link_id=4)
    a = Vehicle("lloyd", True, cfg)
    a.run(120)
    fr = frames(a.radio)
    hot = [f for f in fr if f.msgid in HOT | {mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING}]
    # Then every hot frame (and COVERAGE_TIMING) on the radio and the vehicle link carries a
    # signature
    assert len(hot) > 20 and mavlink.MAVLINK_MSG_ID_COVERAGE_TIMING in {f.msgid for f in hot}
    assert all(f.raw[2] & 0x01 and len(f.raw) == 12 + f.raw[1] + 13 for f in hot)
    assert all(f.raw[2] & 0x01 for f in frames(a.vehicle))
    assert_one_sequence_per_identity(fr)
    # ...and unsigned they are the bytes a node without the compiled path sends
    b, c = Vehicle("lloyd", True), Vehicle("lloyd", False)
    b.run(120)
    c.run(120)
    assert b.radio == c.radio and np.any([f.msgid in HOT for f in frames(b.radio)])


def _state_values(rng: np.random.Generator, k: int) -> tuple[tuple[float, float], np.ndarray]:
    """A position and the control step's outputs (OUT_FIELDS) for trial ``k``: ordinary values,
    then NaN, infinities, huge and tiny ones, and integers +- 0.5 cm/s for the rounding rule."""
    special = np.array([np.nan, np.inf, -np.inf, 3e38, -3e38, 1e-40, -0.0, 0.005, -0.005, 0.015,
                        0.125, 0.375, -0.375])  # the last three: x.5 cm/s, rounded half to even
    odd_z = np.concatenate([special, rng.uniform(-1e4, 1e4, 4)])
    odd_out = np.concatenate([special, rng.uniform(-1e6, 1e6, 4)])
    z = rng.uniform(-3, 3, 2) if k % 3 else rng.choice(odd_z, 2)
    out = rng.uniform(-2, 2, 12) if k % 2 else rng.choice(odd_out, 12)
    out[8:10] = rng.integers(0, 256, 2)  # ncell, nused: counts (uint8 on the wire)
    return (float(z[0]), float(z[1])), out.astype(np.float32)


def test_the_compiled_hot_streams_are_the_pymavlink_tasks_for_random_values():
    # Given two robots of one mission, one sending through pymavlink, one the record as the
    # batched tick does (firmware.telemetry.tx_streams)
    from firmware.batch import TxBuffer
    from firmware.telemetry import tx_streams

    rng = np.random.default_rng(11)
    sent: list[bytes] = []
    py = FirmwareNode(4, Mission(SQUARE, origin=ORIGIN), sent.append, {"CTL_MODE": 2})
    py.telemetry.compiled = False
    rec = FirmwareNode(4, Mission(SQUARE, origin=ORIGIN), lambda b: None, {"CTL_MODE": 2})
    tx = TxBuffer(1)
    n_frames = 0
    for k in range(400):
        # When both hold the same position, outputs, mode, flags and counters
        t = 10**6 + k * 10_000
        (x, y), out = _state_values(rng, k)
        flags, rejected = int(rng.integers(0, 64)), int(rng.integers(0, 70_000))
        for node in (py, rec):
            node.z[:] = (x, y)
            node.rec["z_t_us"] = t - 1000 * (k % 300)  # now and then older than the 250-ms timeout
            node.out[:] = out
            node.flags = flags
            node.rejected_inputs = rejected
        rec.rx_counts[:] = py.rx_counts[:] = rng.integers(0, 2**20, len(py.rx_counts))
        # and their hot streams all come due (robot 4: phase 4 of every divider)
        sent.clear()
        for task in ("position", "global_position", "coverage", "heartbeat"):
            py.run_task(task, t)
        off, nf = tx_streams(rec.records, rec.index, t, 4, tx.buf, 0, tx.ends, 0)
        # Then the record's frames are pymavlink's, byte for byte, sequence numbers included
        assert tx.buf[:off].tobytes() == b"".join(sent), (k, x, y, out)
        assert nf == len(sent) and tx.ends[nf - 1] == off
        n_frames += nf
    assert n_frames > 1200  # the position streams too, on most trials
