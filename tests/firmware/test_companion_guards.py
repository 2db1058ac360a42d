"""A companion node under hostile frames on its vehicle link: tick() never raises, and never
sends a non-finite value or a velocity setpoint above CTL_VMAX.

The node first flies a valid handshake with the scripted PX4-like ``WireAutopilot`` of
test_companion.py (discover, streams, align, arm, take-off, OFFBOARD, COVER); then frames
with drawn values (NaN, +-inf, +-1e30, the extremes of every integer field, other system
and component ids) are mixed into the autopilot's stream, and every frame the node itself
sends on the radio and on the vehicle link is parsed with pymavlink and checked.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware import flight as FL
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import endpoint
from tests.firmware.test_companion import Rig

M = mavlink
OWN = M.MAV_COMP_ID_ONBOARD_COMPUTER
HOSTILE_F = st.sampled_from([math.nan, math.inf, -math.inf, 1e30, -1e30, 3.4e38, -3.4e38, 1e6, 0.0, 1.5])
I32 = st.sampled_from([-(2**31), 2**31 - 1, 0, 1, 900_000_000, -1_800_000_000])
U8 = st.integers(0, 255)
U16 = st.sampled_from([0, 1, 22, 176, 400, 511, 65535])
U32 = st.sampled_from([0, 1, 2**32 - 1, 6 << 16, 2**31])


def _frame(draw) -> bytes:
    out: list[bytes] = []
    sysid = draw(st.sampled_from([3, 3, 3, 0, 1, 255]))
    compid = draw(st.sampled_from([1, 1, 1, 0, 191, 250]))
    mav = endpoint(sysid, compid, out.append)
    kind = draw(st.sampled_from(["lpn", "home", "origin", "ess", "ack", "hb"]))
    f = lambda: draw(HOSTILE_F)  # noqa: E731
    if kind == "lpn":
        mav.local_position_ned_send(draw(U32), f(), f(), f(), f(), f(), f())
    elif kind == "home":
        mav.home_position_send(draw(I32), draw(I32), draw(I32), f(), f(), f(), [f(), f(), f(), f()],
                               f(), f(), f())  # fmt: skip
    elif kind == "origin":
        mav.gps_global_origin_send(draw(I32), draw(I32), draw(I32))
    elif kind == "ess":
        mav.extended_sys_state_send(draw(U8), draw(U8))
    elif kind == "ack":
        mav.command_ack_send(draw(U16), draw(U8), draw(U8), draw(I32), draw(U8), draw(U8))
    else:
        mav.heartbeat_send(draw(U8), draw(st.sampled_from([12, 3, 0, 8, 255])), draw(U8), draw(U32), draw(U8))
    return b"".join(out)


frames = st.composite(lambda draw: [_frame(draw) for _ in range(draw(st.integers(1, 6)))])


def _check_sent(rig: Rig, vmax: float) -> None:
    """Every frame the node sent (its own component) has finite values; velocity setpoints
    are within ``vmax``."""
    for chunks in (rig.radio, rig.sent_vehicle):
        parser = M.MAVLink(None)
        parser.robust_parsing = True
        for chunk in chunks:
            for msg in parser.parse_buffer(chunk) or []:
                if msg.get_srcComponent() != OWN or msg.get_type() == "BAD_DATA":
                    continue
                d = msg.to_dict()
                nan_ok = set()
                if d["mavpackettype"] == "COMMAND_LONG" and d["command"] == M.MAV_CMD_NAV_TAKEOFF:
                    nan_ok = {"param4", "param5", "param6"}  # NaN: "current" (PX4, MAV_CMD_NAV_TAKEOFF)
                for k, v in d.items():
                    vals = v if isinstance(v, list) else [v]
                    for x in vals:
                        if isinstance(x, float) and k not in nan_ok:
                            assert math.isfinite(x), (d["mavpackettype"], k, x)
                if d["mavpackettype"] == "SET_POSITION_TARGET_LOCAL_NED":
                    if not d["type_mask"] & M.POSITION_TARGET_TYPEMASK_VX_IGNORE:
                        assert math.hypot(d["vx"], d["vy"]) <= vmax * (1 + 1e-6), d
    rig.radio.clear()
    rig.sent_vehicle.clear()


class _Recording(Rig):
    """A Rig that keeps what the node sent on the vehicle link, and can inject frames."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.sent_vehicle: list[bytes] = []
        self.inject: list[bytes] = []

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            t = self.t
            self.node.vehicle_in(t, self.ap.step(t) + b"".join(self.inject))
            self.inject.clear()
            self.node.tick(t)
            sp = self.node.setpoint
            assert np.all(np.isfinite(sp)) and math.hypot(*sp.tolist()) <= self.vmax * (1 + 1e-6)
            self.sent_vehicle.extend(self.vehicle)
            self.ap.receive(t, b"".join(self.vehicle))
            self.vehicle.clear()
            self.t += 10_000


def _flying() -> _Recording:
    """A companion flying COVER next to a valid autopilot (no mission end)."""
    rig = _Recording(params={"COV_COVER_S": 0.0})
    rig.vmax = rig.node.params.get("CTL_VMAX")
    rig.until(FL.FS_COVER)
    rig.step(20)
    _check_sent(rig, rig.vmax)
    return rig


@pytest.fixture(scope="module")
def flying() -> _Recording:
    return _flying()  # the hostile sequence runs on, example after example


@pytest.fixture(scope="module")
def steady() -> _Recording:
    return _flying()  # only rejected frames: it stays in COVER


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(batch=frames())
def test_hostile_vehicle_frames_never_raise_nor_reach_the_wire_as_garbage(flying, batch):
    # When hostile frames arrive mixed with the autopilot's stream, then tick() does not raise
    # (checked in step), the setpoint is finite within CTL_VMAX, and what the node sends is finite
    rig = flying
    for b in batch:
        rig.inject.append(b)
        rig.step(1)
    rig.step(12)  # a heartbeat, positions and the 10 Hz telemetry go out after them
    _check_sent(rig, rig.vmax)


@pytest.mark.parametrize("frame", [
    "home_z_nan", "home_z_huge", "lpn_v_nan", "lpn_v_huge", "lpn_d_huge", "origin_absurd",
])  # fmt: skip
def test_each_absurd_vehicle_value_is_rejected_and_counted(steady, frame):
    # Given a companion flying COVER; when one frame with an absurd value arrives from its autopilot
    rig = steady
    out: list[bytes] = []
    ap = endpoint(3, 1, out.append)
    nan = math.nan
    if frame == "home_z_nan":
        ap.home_position_send(0, 0, 488_000, 0.0, 0.0, nan, [1, 0, 0, 0], 0, 0, 0)
    elif frame == "home_z_huge":
        ap.home_position_send(0, 0, 488_000, 0.0, 0.0, 1e30, [1, 0, 0, 0], 0, 0, 0)
    elif frame == "lpn_v_nan":
        ap.local_position_ned_send(0, 0.0, 0.0, -2.0, nan, 0.0, math.inf)
    elif frame == "lpn_v_huge":
        ap.local_position_ned_send(0, 0.0, 0.0, -2.0, 1e30, 0.0, -1e30)
    elif frame == "lpn_d_huge":
        ap.local_position_ned_send(0, 0.0, 0.0, -3e38, 0.0, 0.0, 0.0)
    else:
        ap.gps_global_origin_send(2**31 - 1, -(2**31), 2**31 - 1)
    before = rig.node.rejected_inputs
    ff = rig.node.comp.ff.copy()
    rig.inject.append(b"".join(out))
    rig.step(1)
    # Then it is counted as rejected, the flight manager's inputs are unchanged by it...
    assert rig.node.rejected_inputs == before + 1
    assert rig.node.comp.ff[FL.FF_HOME_D] == ff[FL.FF_HOME_D]
    assert np.all(np.abs(rig.node.comp.ff) < 1e5)
    # ...and the node keeps flying and sending finite frames
    rig.step(12)
    assert rig.node.comp.state == FL.FS_COVER
    _check_sent(rig, rig.vmax)
