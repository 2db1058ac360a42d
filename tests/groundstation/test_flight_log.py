"""The ground station's view of flight managers and of systems with two components."""

from __future__ import annotations

import numpy as np

from groundstation.station import FLIGHT_STATES, GroundStation, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import endpoint

Q = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])


def _cov(mav, state: int) -> None:
    mav.coverage_state_send(0, 0, 0, 0, 0, 1, 0.5, 0, 0, 0, 0, 0, 0, 0, 4, 1, state)


def test_flight_states_are_logged_written_and_summarised(tmp_path):
    # Given a ground station hearing robot 3's companion go READY -> ARM -> COVER
    gs = GroundStation(Mission(Q), out_dir=tmp_path)
    out: list[bytes] = []
    co = endpoint(3, 191, out.append)
    for t, state in ((0, 4), (100_000, 4), (200_000, 6), (1_500_000, 9)):
        _cov(co, state)
        gs.receive(t, out.pop())
    gs.close()
    # Then each change is in flight.csv and the summary, by name
    rows = (tmp_path / "flight.csv").read_text().splitlines()
    assert rows == ["t_s,sysid,state", "0.000,3,READY", "0.200,3,ARM", "1.500,3,COVER"]
    assert gs.flight_summary() == {"3": {"final": "COVER", "transitions": [[0.0, "READY"], [0.2, "ARM"],
                                                                         [1.5, "COVER"]]}}  # fmt: skip
    assert FLIGHT_STATES[0] == "NONE" and FLIGHT_STATES[9] == "COVER"


def test_ideal_robots_write_no_flight_log(tmp_path):
    gs = GroundStation(Mission(Q), out_dir=tmp_path)
    out: list[bytes] = []
    _cov(endpoint(2, 1, out.append), 0)
    gs.receive(0, out.pop())
    gs.close()
    assert gs.flight_summary() is None and not (tmp_path / "flight.csv").exists()


def test_link_statistics_are_per_component_when_a_system_has_two():
    # Given robot 3's companion (191) and its forwarded autopilot (1), each numbering its own
    # frames, and robot 4 alone
    gs = GroundStation(Mission(Q))
    out: list[bytes] = []
    co, ap, r4 = endpoint(3, 191, out.append), endpoint(3, 1, out.append), endpoint(4, 1, out.append)
    for _ in range(10):
        for mav in (co, ap, r4):
            mav.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
    for d in out:
        gs.receive(0, d)
    link = gs.link_summary()
    # Then no loss is counted from the interleaving, and the keys say which component
    assert set(link) == {"3:1", "3:191", "4", "all"}
    assert link["all"]["lost"] == 0 and link["3:191"]["received"] == 10
    assert link["all"]["received"] == 20  # the forwarded autopilot is not in the total


def test_a_forwarded_autopilots_sequence_gaps_are_not_loss_but_the_companions_are():
    # Given a companion that forwards one in three of its autopilot's frames, and loses one of its own
    gs = GroundStation(Mission(Q))
    out: list[bytes] = []
    co, ap = endpoint(3, 191, out.append), endpoint(3, 1, out.append)
    for k in range(30):
        ap.heartbeat_send(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, 0, 0, 0)
        if k % 3:
            out.pop()  # filtered by the companion, never meant for the radio
        co.heartbeat_send(mavlink.MAV_TYPE_ONBOARD_CONTROLLER, mavlink.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        if k == 7:
            out.pop()  # lost on the radio
    for d in out:
        gs.receive(0, d)
    link = gs.link_summary()
    # Then the companion's loss is measured, the forwarded autopilot's is "not measurable"
    assert link["3:191"]["lost"] == 1 and link["all"]["lost"] == 1
    assert link["3:1"]["received"] == 10 and link["3:1"]["lost"] is None and link["3:1"]["forwarded"]
