"""Signing in real time on loopback: a signed swarm, injected frames rejected, signed recordings replayed.

Every test binds 127.0.0.1 only, uses its own port offset, is bounded in time and
stops what it started.
"""

from __future__ import annotations

import json
import pathlib
import socket
import subprocess
import sys
import threading
import time
import uuid

import pytest

from firmware import record
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from protocol.signing import SigningConfig
from sitl.app.cli import main
from sitl.sim.world import RunOptions
from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm, api_port, gcs_port
from sitl.sim.scenario import load
from tests.netutil import TINY, bindable, env, port_offset, procs_with

pytestmark = pytest.mark.realtime  # wall clock and real sockets (loopback)

ROOT = pathlib.Path(__file__).resolve().parents[2]
KEY = "real-time swarm key"
OFF = port_offset(21600)
_LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
N_UNSIGNED, N_BAD = 5, 3


class Injector(threading.Thread):
    """A client on robot 3's API port: when it first hears the robot it sends unsigned frames,
    frames signed with another key, and one of the robot's own frames twice (a replay)."""

    def __init__(self, port: int, seconds: float) -> None:
        super().__init__(daemon=True)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.until = time.monotonic() + seconds
        self.stop = threading.Event()
        self.sent = False

    def run(self) -> None:
        reader = FrameReader(wanted=(_LPN,))
        try:
            while time.monotonic() < self.until and not self.stop.is_set() and not self.sent:
                try:
                    data, addr = self.sock.recvfrom(65535)
                except TimeoutError:
                    continue
                own = [f.raw for f in reader.feed(data) if f.msgid == _LPN and f.sysid == 3]
                if not own:
                    continue
                out: list[bytes] = []
                plain = endpoint(7, mavlink.MAV_COMP_ID_AUTOPILOT1, out.append)  # a spoofed neighbour
                for k in range(N_UNSIGNED):
                    plain.local_position_ned_send(k, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0)
                forged = endpoint(8, mavlink.MAV_COMP_ID_AUTOPILOT1, out.append)
                SigningConfig.from_text("not the swarm key", link_id=8).on_wall_clock().attach(forged)
                for k in range(N_BAD):
                    forged.local_position_ned_send(k, 0.1, 0.2, 0.0, 0.0, 0.0, 0.0)
                for frame in [*out, own[0], own[0]]:
                    self.sock.sendto(frame, addr)
                self.sent = True
        finally:
            self.sock.close()


@pytest.fixture(scope="module")
def signed_run(tmp_path_factory):
    # Given `swarmcov gcs` with the key on 14550+K, then a signed 5R1I in real time (in-process),
    # every robot recorded, and an injector on robot 3's API port
    tmp = tmp_path_factory.mktemp("signed")
    out = tmp / "gcs"
    g = subprocess.Popen([sys.executable, "-m", "sitl.app.cli", "gcs", "--listen", f"udpin:127.0.0.1:{gcs_port(OFF)}",
                          "--out", str(out), "--scenario", "5r1i", "--duration", "30", "--no-figures",
                          "--signing-key", KEY], env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         start_new_session=True)  # fmt: skip
    try:
        t_end = time.monotonic() + 20.0
        while bindable(gcs_port(OFF)):  # the ground station is listening before the swarm starts
            assert g.poll() is None and time.monotonic() < t_end, "swarmcov gcs did not start"
            time.sleep(0.05)
        swarm = RealtimeSwarm(load("5r1i"), RunOptions(duration_s=3.0, out_dir=tmp / "run", signing=KEY),
                              RealtimeOptions(port_offset=OFF, record_dir=tmp / "rec"))  # fmt: skip
        inj = Injector(api_port(2, OFF), 20.0)
        inj.start()
        res = swarm.run(3.0)
        inj.stop.set()
        inj.join(5)
        time.sleep(0.3)  # the last datagrams reach the ground station
        g.terminate()
        assert g.wait(10) == 0, g.stderr.read()
    finally:
        if g.poll() is None:
            g.kill()
            g.wait()
    return {"tmp": tmp, "gcs": out, "swarm": swarm, "res": res, "injected": inj.sent, "gcs_stdout": g.stdout.read()}


def test_signed_swarm_ground_station_rejects_nothing_and_logs_only_signed_frames(signed_run):
    s = json.loads((signed_run["gcs"] / "summary.json").read_text())
    # Then `swarmcov gcs` heard every robot, accepted everything and rejected nothing
    assert s["robots"] == [1, 2, 3, 4, 5]
    sig = s["signing"]
    assert sig["accepted"] > 100 and sig["unsigned"] == sig["bad_signature"] == sig["replayed"] == 0, sig
    assert b"rejected" in signed_run["gcs_stdout"]
    # and every frame in its tlog is a signed MAVLink 2 frame
    data = (signed_run["gcs"] / "telemetry.tlog").read_bytes()
    i = frames = 0
    while i < len(data):
        i += 8  # tlog timestamp
        assert data[i] == 0xFD and data[i + 2] & 0x01, f"unsigned frame at byte {i}"
        i += 10 + data[i + 1] + 2 + 13
        frames += 1
    assert i == len(data) and frames == sig["accepted"]
    # and inside the swarm the ground station, the autopilots and both links of every firmware
    # rejected nothing except what the injector sent to robot 3
    summ = signed_run["swarm"].realtime_summary()["signing"]
    assert summ["gcs"]["accepted"] > 100 and summ["gcs"]["accepted"] == signed_run["res"].signing["accepted"]
    for counters in [summ["gcs"], *summ["autopilots"].values()]:
        assert counters["accepted"] > 100 and counters["unsigned"] + counters["bad_signature"] + counters["replayed"] == 0
    assert set(summ["firmware"]) == {"1", "2", "3", "4", "5"}
    for sysid, links in summ["firmware"].items():
        assert links["vehicle"]["accepted"] > 100 and links["radio"]["accepted"] > 100
        assert sum(links["vehicle"][k] for k in ("unsigned", "bad_signature", "replayed")) == 0
        if sysid != "3":
            assert sum(links["radio"][k] for k in ("unsigned", "bad_signature", "replayed")) == 0


def test_unsigned_and_forged_frames_sent_to_a_robot_port_are_rejected_and_counted(signed_run):
    assert signed_run["injected"]
    radio = signed_run["swarm"].realtime_summary()["signing"]["firmware"]["3"]["radio"]
    # Then robot 3 counted each unsigned, badly signed and replayed frame, and used none
    assert radio["unsigned"] == N_UNSIGNED and radio["bad_signature"] == N_BAD and radio["replayed"] == 1, radio
    node = signed_run["res"].nodes[2]
    assert 7 not in node.nbr_id and 8 not in node.nbr_id
    assert set(node.nbr_id[node.nbr_id > 0].tolist()) == {1, 2, 4, 5}


def test_a_signed_real_time_recording_replays_bit_for_bit_and_a_wrong_key_is_refused(signed_run, capsys):
    rec_dir = signed_run["tmp"] / "rec"
    path = rec_dir / "robot-3.swcrec"
    raw = path.read_bytes()
    # The key is not in the recording, neither as bytes nor as text
    cfg = SigningConfig.from_text(KEY)
    assert cfg.key not in raw and cfg.key.hex().encode() not in raw and KEY.encode() not in raw
    rec = record.load(path)
    assert rec.header["signing"]["link_id"] == 3
    # Then with the key it replays bit for bit (robot 3 also got the injected frames)
    res = record.replay(rec, cfg.key)
    assert res.match and res.ticks >= 299, res.message
    assert main(["replay", str(rec_dir / "robot-1.swcrec"), "--signing-key", KEY]) == 0
    assert "match:" in capsys.readouterr().out
    # and a wrong or a missing key is refused with one line, status 2
    for extra in (["--signing-key", "another key"], []):
        assert main(["replay", str(path), *extra]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("swarmcov: error:") and "key" in err, err


def test_a_signed_lockstep_recording_replays_with_its_key(tmp_path, capsys):
    # Given `swarmcov run --record --signing-key`
    d = tmp_path / "rec"
    assert main(["run", "5r1i", "--duration", "1", "--out", str(tmp_path / "out"), "--no-figures",
                 "--record", str(d), "--signing-key", KEY]) == 0  # fmt: skip
    capsys.readouterr()
    # Then every robot replays bit for bit with the key, and not without it
    for sysid in (1, 4):
        rec = record.load(d / f"robot-{sysid}.swcrec")
        res = record.replay(rec, SigningConfig.from_text(KEY).key)
        assert res.match, res.message
        with pytest.raises(record.RecordingError, match="signing key"):
            record.replay(rec)
    assert main(["replay", str(d / "robot-2.swcrec"), "--signing-key", "wrong"]) == 2
    assert "is not the recording's" in capsys.readouterr().err


def test_signed_processes_swarm_verifies_every_link(tmp_path):
    # Given the tiny scenario signed, every robot a `swarmcov firmware` process
    sc = tmp_path / "tiny.toml"
    sc.write_text(TINY)
    mark = uuid.uuid4().hex
    argv = [sys.executable, "-m", "sitl.app.cli", "sitl", str(sc), "--realtime", "--processes", "--duration", "1.5",
            "--port-offset", str(OFF + 100), "--out", str(tmp_path / "out"), "--no-figures",
            "--signing-key", KEY]  # fmt: skip
    p = subprocess.run(argv, env=env(mark), check=False, capture_output=True, text=True, timeout=60)
    assert p.returncode == 0, p.stderr
    # Then both firmware processes verified frames on both links and rejected none, and so did
    # the world's ground station and autopilots
    sig = json.loads((tmp_path / "out" / "summary.json").read_text())["realtime"]["signing"]
    assert set(sig["firmware"]) == {"1", "2"}
    for links in sig["firmware"].values():
        for c in links.values():
            assert c["accepted"] > 10 and c["unsigned"] + c["bad_signature"] + c["replayed"] == 0, links
    for c in [sig["gcs"], *sig["autopilots"].values()]:
        assert c["accepted"] > 50 and c["unsigned"] + c["bad_signature"] + c["replayed"] == 0, c
    # and nothing it started is still running
    time.sleep(0.2)
    assert procs_with(mark) == []


def test_key_files_give_the_key_and_the_scenario_options(tmp_path):
    import argparse

    from sitl.app.cli_realtime import signing_from_args

    plain = tmp_path / "key"
    plain.write_text(KEY + "\n")
    table = tmp_path / "signing.toml"
    table.write_text(f'[signing]\nkey = "{KEY}"\nwindow_s = 5.0\nallow_unsigned = ["RADIO_STATUS"]\n')
    want = SigningConfig.from_text(KEY)
    got = signing_from_args(argparse.Namespace(signing_key=None, signing_key_file=plain))
    assert got.key == want.key
    got = signing_from_args(argparse.Namespace(signing_key=None, signing_key_file=table))
    assert got.key == want.key and got.window_s == 5.0
    assert got.allow_unsigned == {mavlink.MAVLINK_MSG_ID_RADIO_STATUS}
    # A key file that is not there, or a table without a key, is bad input: one line, status 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[signing]\nwindow_s = 5.0\n")
    for f in (tmp_path / "missing", bad):
        assert main(["firmware", "--sysid", "1", "--mission", "5r1i", "--vehicle", "udpout:127.0.0.1:9",
                     "--radio", "udpout:127.0.0.1:9", "--duration", "0.1", "--signing-key-file", str(f)]) == 2  # fmt: skip
