"""The tlog is standard: pymavlink's own reader and mavlogdump.py read it back."""

from __future__ import annotations

import collections
import os
import struct
import subprocess
import sys

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common

from firmware.params import ParamTable
from groundstation.station import SITL_EPOCH_US
from protocol import mavlink_swarmcov as swarmcov
from protocol.codec import FrameReader
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load


@pytest.fixture(scope="module")
def tlog(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    Simulation(load("5r1i"), RunOptions(duration_s=2.0, out_dir=out)).run()
    return out / "telemetry.tlog"


def _records(path):
    data = path.read_bytes()
    i, recs = 0, []
    while i < len(data):
        (t_us,) = struct.unpack(">Q", data[i : i + 8])
        n = 10 + data[i + 9] + 2 + (13 if data[i + 10] & 1 else 0)
        recs.append((t_us, data[i + 8 : i + 8 + n]))
        i += 8 + n
    return recs


def test_records_are_timestamped_mavlink2_frames_in_order(tlog):
    recs = _records(tlog)
    assert len(recs) > 100
    # Unix-epoch µs as MAVProxy writes them: lockstep's fixed epoch (2025-01-01 UTC) + simulated time
    times = [t - SITL_EPOCH_US for t, _ in recs]
    assert times == sorted(times) and 0 <= times[0] < 20_000 and times[-1] <= 2_000_000
    assert all(t & 3 == 0 for t in times)  # pymavlink reads the low two bits as a link id
    r = FrameReader()
    assert sum(len(r.feed(f)) for _, f in recs) == len(recs) and r.frames_bad == 0


def test_pymavlink_reads_every_record_of_the_tlog(tlog):
    # Given a 2 s run of 5R1I recorded by the ground station
    recs = _records(tlog)
    ids = collections.Counter(f[7] | f[8] << 8 | f[9] << 16 for _, f in recs)
    # When pymavlink's own tlog reader reads it (the swarmcov dialect's ids are UNKNOWN_N to it)
    m = mavutil.mavlink_connection(str(tlog), dialect="common")
    seen: dict[str, set[int]] = {}
    count: collections.Counter = collections.Counter()
    last_t = 0.0
    while (msg := m.recv_match()) is not None:
        seen.setdefault(msg.get_type(), set()).add(msg.get_srcSystem())
        kind = msg.get_type()
        count[int(kind[8:]) if kind.startswith("UNKNOWN_") else msg.get_msgId()] += 1
        last_t = msg._timestamp
    # Then it returns every record, message by message, from every robot
    assert count == ids
    for kind in ("HEARTBEAT", "LOCAL_POSITION_NED", "GLOBAL_POSITION_INT"):
        assert seen[kind] == {1, 2, 3, 4, 5}, kind
    assert 1.5 < last_t - SITL_EPOCH_US * 1e-6 <= 2.0  # Unix seconds: the epoch plus simulated time
    # And the tlog holds each stream at its rate: rate x 2 s x 5 robots, within one per robot
    p = ParamTable(load("5r1i").params)
    for msgid, rate in ((common.MAVLINK_MSG_ID_LOCAL_POSITION_NED, "COM_POS_HZ"),
                        (common.MAVLINK_MSG_ID_GLOBAL_POSITION_INT, "COM_GPOS_HZ"),
                        (common.MAVLINK_MSG_ID_HEARTBEAT, "COM_HB_HZ"),
                        (swarmcov.MAVLINK_MSG_ID_COVERAGE_STATE, "COM_COV_HZ"),
                        (swarmcov.MAVLINK_MSG_ID_COVERAGE_TIMING, "COM_HB_HZ")):  # fmt: skip
        want = int(p.get(rate)) * 2 * 5
        assert abs(ids[msgid] - want) <= 5, (msgid, ids[msgid], want)


def test_mavlogdump_prints_the_positions(tlog):
    import pymavlink

    tool = os.path.join(os.path.dirname(pymavlink.__file__), "tools", "mavlogdump.py")
    if not os.path.exists(tool):
        tool = None
    cmd = [sys.executable, tool] if tool else ["mavlogdump.py"]
    p = subprocess.run([*cmd, "--types", "LOCAL_POSITION_NED", str(tlog)], capture_output=True,
                       text=True, timeout=120)  # fmt: skip
    assert p.returncode == 0, p.stderr[-500:]
    lines = [ln for ln in p.stdout.splitlines() if "LOCAL_POSITION_NED" in ln]
    assert len(lines) >= 5 * 2 * 20 * 0.9  # 5 robots, 2 s, 20 Hz


def test_mavlogdump_dates_the_run_in_2025_not_1970(tlog):
    import pymavlink

    tool = os.path.join(os.path.dirname(pymavlink.__file__), "tools", "mavlogdump.py")
    p = subprocess.run([sys.executable, tool, "--types", "HEARTBEAT", str(tlog)], capture_output=True,
                       text=True, timeout=120, env=dict(os.environ, TZ="UTC"))  # fmt: skip
    lines = [ln for ln in p.stdout.splitlines() if "HEARTBEAT" in ln]
    assert p.returncode == 0 and lines, p.stderr[-500:]
    assert all(ln.startswith("2025-01-01 00:00:0") for ln in lines), lines[:3]


def test_zero_time_flag_gives_the_tlog_counting_from_zero(tmp_path):
    # Given the same run twice, once with tlog_zero_time
    tlogs = {}
    for zero in (False, True):
        out = tmp_path / str(zero)
        Simulation(load("5r1i"), RunOptions(duration_s=0.5, out_dir=out, tlog_zero_time=zero)).run()
        tlogs[zero] = _records(out / "telemetry.tlog")
    # Then the frames are the same and only the stamps differ, by the epoch
    assert [f for _, f in tlogs[True]] == [f for _, f in tlogs[False]]
    assert [t + SITL_EPOCH_US for t, _ in tlogs[True]] == [t for t, _ in tlogs[False]]
    assert tlogs[True][0][0] < 20_000


def test_sequence_statistics_tell_loss_from_reordering_and_duplicates():
    from groundstation.station import SenderStats

    st = SenderStats()
    for seq in [0, 1, 3, 2, 4, 4, 7, 8, 5]:  # 2 late, 4 doubled, 5 late, 6 lost
        st.update(seq)
    assert (st.received, st.lost, st.reordered, st.duplicates) == (9, 1, 2, 1)
    st = SenderStats()
    for k in range(600):  # wrap-around with every tenth frame lost
        if k % 10:
            st.update(k & 0xFF)
    assert st.lost == 59 and st.reordered == 0 and st.duplicates == 0
