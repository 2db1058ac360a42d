"""The ground station sums only what a cell of Q can hold."""

from __future__ import annotations

import numpy as np

from groundstation.station import GroundStation, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import endpoint

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
VALID = mavlink.COVERAGE_STATE_FLAGS_VALID


def _cov(sysid: int, e: float) -> bytes:
    out: list[bytes] = []
    endpoint(sysid, 1, out.append).coverage_state_send(1, 0, 0, 0, 0, 3.0, e, 0, 0, 0, 0, 0, 1, 0, 1, VALID)
    return out[0]


def test_negative_absurd_and_non_robot_reports_are_not_summed_and_are_counted():
    # Given reports of E_i: two plausible, one negative, one 3.4e38, one NaN, and one from sysid 255
    gcs = GroundStation(Mission(SQUARE))
    for k, (s, e) in enumerate(((1, 0.5), (2, 0.25), (3, -1.0), (4, 3.4e38), (5, float("nan")), (255, 0.1))):
        gcs.receive(k, _cov(s, e))
    # Then E_reported is the sum of the plausible two, and the other four are counted
    assert gcs.E_reported() == 0.75 and gcs.rejected_reports == 4
    assert gcs.link_summary()["all"]["rejected_reports"] == 4


def test_an_absurd_report_replaces_the_senders_last_plausible_one():
    # Given a robot that reported 0.5, then a value no cell of Q can hold
    gcs = GroundStation(Mission(SQUARE))
    gcs.receive(0, _cov(1, 0.5))
    gcs.receive(1, _cov(1, 1e30))
    # Then its stale value is not summed either
    assert gcs.E_reported() == 0.0 and gcs.rejected_reports == 1


def test_a_datagram_ending_in_a_cut_frame_does_not_delay_the_next_one():
    # Given a datagram whose last frame is cut, then a datagram with one valid report
    gcs = GroundStation(Mission(SQUARE))
    gcs.receive(0, _cov(1, 0.5) + _cov(2, 0.5)[:20])
    gcs.receive(1, _cov(3, 0.25))
    # Then the second datagram's report is taken at once, and nothing is held back
    assert gcs.reported_E == {1: 0.5, 3: 0.25} and not gcs.reader._buf
