"""swarmcov fuzz: a short run of every target, and checks that can fail."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from sitl.app.fuzz import TARGETS, Report, _check_node, run_fuzz
from tests.firmware.test_neighbours import _lpn, _node


def test_a_short_fuzz_of_every_target_finds_no_exception_and_no_violation():
    # Given 3000 valid, mutated and random frames at each input
    reports = run_fuzz(3000, seed=7)
    # Then every target saw its frames, nothing raised and every invariant held
    assert [r.target for r in reports] == list(TARGETS)
    for r in reports:
        assert r.frames == 3000 and r.datagrams > 300, r
        assert r.exceptions == 0 and r.violations == 0, r.first


def test_the_table_check_fails_on_an_entry_from_a_sender_that_sent_no_valid_position():
    # Given a node that holds robot 2, and a check that knows only robot 3 sent a position
    node = _node()
    node.radio_in(0, _lpn(2, 1.0, 1.0))
    rep = Report("negative-control")
    _check_node(rep, 0, node, {3})
    # Then the check reports it; with robot 2 known it passes
    assert rep.violations == 1 and "sysid 2" in rep.first[0]
    ok = Report("control")
    _check_node(ok, 0, node, {2})
    assert ok.violations == 0


def test_the_setpoint_and_value_checks_fail_on_garbage():
    node = _node()
    node.radio_in(0, _lpn(2, 1.0, 1.0))
    node.setpoint[0] = np.nan
    node.nbr_xy[0, 0] = 1e9
    rep = Report("negative-control")
    _check_node(rep, 0, node, {2})
    assert rep.violations == 2


def test_fuzz_command_prints_a_summary_and_refuses_unknown_targets():
    p = subprocess.run([sys.executable, "-m", "sitl.app.cli", "fuzz", "--frames", "1000", "--target", "gcs,params"],
                       capture_output=True, text=True, timeout=300)  # fmt: skip
    assert p.returncode == 0, p.stderr
    assert "fuzz: 2000 frames over 2 targets" in p.stdout and "0 exceptions, 0 violations" in p.stdout
    bad = subprocess.run([sys.executable, "-m", "sitl.app.cli", "fuzz", "--target", "toaster"],
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1


def test_message_interval_commands_with_non_finite_parameters_are_refused_not_raised():
    # Given SET/GET_MESSAGE_INTERVAL and REQUEST_MESSAGE(MESSAGE_INTERVAL) with NaN and inf
    # parameters (the fuzz found int(NaN) raising in the command handler)
    from protocol import mavlink_swarmcov as mavlink
    from protocol.codec import endpoint

    node = _node()
    out: list[bytes] = []
    g = endpoint(255, 190, out.append)
    nan, inf = float("nan"), float("inf")
    for cmd, p1, p2 in ((mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, nan, 0.0),
                        (mavlink.MAV_CMD_SET_MESSAGE_INTERVAL, 32.0, inf),
                        (mavlink.MAV_CMD_GET_MESSAGE_INTERVAL, inf, 0.0),
                        (mavlink.MAV_CMD_REQUEST_MESSAGE, nan, 0.0),
                        (mavlink.MAV_CMD_REQUEST_MESSAGE, float(mavlink.MAVLINK_MSG_ID_MESSAGE_INTERVAL), nan)):  # fmt: skip
        g.command_long_send(1, 1, cmd, 0, p1, p2, 0, 0, 0, 0, 0)
    # Then the robot answers every one (no exception), and goes on ticking
    for k, f in enumerate(out):
        node.radio_in(k * 10_000, f)
        node.tick(k * 10_000)


def _frames_from(sysid: int, comp: int, send) -> bytes:
    from protocol.codec import endpoint

    out: list[bytes] = []
    send(endpoint(sysid, comp, out.append))
    return b"".join(out)


def test_the_companion_output_check_fails_on_a_frame_the_routing_rules_do_not_let_through():
    # Given the autopilot's vehicle-local LOCAL_POSITION_NED (never for the radio) and its HEARTBEAT (status)
    from protocol.codec import FrameReader
    from sitl.app.fuzz import _check_companion_out, _may_reach_radio

    lpn = _frames_from(1, 1, lambda m: m.local_position_ned_send(0, 1.0, 2.0, -3.0, 0.0, 0.0, 0.0))
    hb = _frames_from(1, 1, lambda m: m.heartbeat_send(2, 12, 0x89, 6 << 16, 4))
    rd = FrameReader(wanted=(32, 0), datagram=True)
    (f_lpn,), (f_hb,) = rd.feed(lpn), rd.feed(hb)
    # Then the independent rules let the heartbeat through and not the position
    assert _may_reach_radio(f_hb) and not _may_reach_radio(f_lpn)
    # When the companion's radio output holds the position anyway, the check reports it
    rep = Report("negative-control")
    _check_companion_out(rep, 0, hb + lpn, {hb}, 2.0, "radio")
    assert rep.violations == 1 and "LOCAL_POSITION_NED" in rep.first[0]
    ok = Report("control")
    _check_companion_out(ok, 0, hb, {hb}, 2.0, "radio")
    assert ok.violations == 0


def test_the_companion_output_check_fails_on_its_own_garbage_and_a_fast_setpoint():
    # Given frames of the companion itself (component 191): a NaN and a setpoint above CTL_VMAX
    from sitl.app.fuzz import _check_companion_out

    nan = _frames_from(1, 191, lambda m: m.local_position_ned_send(0, float("nan"), 0.0, 0.0, 0.0, 0.0, 0.0))
    fast = _frames_from(1, 191, lambda m: m.set_position_target_local_ned_send(
        0, 1, 1, 1, 0b110111000111, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    slow = _frames_from(1, 191, lambda m: m.set_position_target_local_ned_send(
        0, 1, 1, 1, 0b110111000111, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
    rep = Report("negative-control")
    _check_companion_out(rep, 0, nan + fast + slow[:-3], set(), 2.0, "vehicle")
    # Then the NaN, the speed and the damaged frame are each reported; the slow setpoint passes
    assert rep.violations == 3, rep.first
    ok = Report("control")
    _check_companion_out(ok, 0, slow, set(), 2.0, "vehicle")
    assert ok.violations == 0
