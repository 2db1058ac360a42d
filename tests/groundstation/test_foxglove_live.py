"""The live Foxglove server: a client speaking the Foxglove WebSocket protocol on loopback watches a swarm.

The protocol is ``foxglove.websocket.v1``; the SDK's server negotiates it under its current
name, ``foxglove.sdk.v1`` (the same messages), so the client offers both names.
"""

from __future__ import annotations

import asyncio
import base64
import csv
import json
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from tornado.websocket import websocket_connect

from groundstation.foxglove_live import Pacer
from groundstation.mcap import TOPIC_ERROR, TOPIC_SCENE, open_channels
from sitl.sim.world import RunOptions
from sitl.sim.realtime import RealtimeOptions, RealtimeSwarm
from sitl.sim.scenario import load
from tests.netutil import TINY, env, port_offset

OFFERED = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
SUBPROTOCOL = "foxglove.sdk.v1"


class Client(threading.Thread):
    """Connects, records serverInfo and advertise, subscribes to ``topics``, then collects
    message data (op 0x01) and time (op 0x02) until the server closes or ``deadline_s``."""

    def __init__(self, port: int, topics: list[str], deadline_s: float = 60.0) -> None:
        super().__init__(daemon=True)
        self.port, self.topics, self.deadline_s = port, topics, deadline_s
        self.subscribed = threading.Event()
        self.server_info: dict = {}
        self.channels: dict[int, dict] = {}  # channel id -> advertised channel
        self.subs: dict[int, int] = {}  # subscription id -> channel id
        self.messages: list[tuple[int, int, bytes]] = []  # (channel id, log time ns, payload)
        self.times: list[int] = []
        self.subprotocol: str | None = None
        self.error: BaseException | None = None
        self._lock = threading.Lock()

    def count(self, topic: str) -> int:
        with self._lock:
            return sum(1 for cid, _, _ in self.messages if self.channels[cid]["topic"] == topic)

    def run(self) -> None:
        try:
            asyncio.run(asyncio.wait_for(self._session(), self.deadline_s))
        except TimeoutError:
            pass
        except BaseException as e:  # noqa: BLE001 -- handed to the test, which asserts on it
            self.error = e

    async def _session(self) -> None:
        conn = await websocket_connect(f"ws://127.0.0.1:{self.port}", subprotocols=OFFERED)
        self.subprotocol = conn.selected_subprotocol
        try:
            while not self.subscribed.is_set():
                msg = await conn.read_message()
                if msg is None:
                    return
                if isinstance(msg, str):
                    op = json.loads(msg)
                    if op["op"] == "serverInfo":
                        self.server_info = op
                    elif op["op"] == "advertise":
                        for c in op["channels"]:
                            self.channels[c["id"]] = c
                if {c["topic"] for c in self.channels.values()} >= set(self.topics):
                    subs = [{"id": k, "channelId": cid} for k, cid in
                            enumerate(c["id"] for c in self.channels.values() if c["topic"] in self.topics)]  # fmt: skip
                    self.subs = {s["id"]: s["channelId"] for s in subs}
                    await conn.write_message(json.dumps({"op": "subscribe", "subscriptions": subs}))
                    self.subscribed.set()
            while True:
                msg = await conn.read_message()
                if msg is None:
                    return
                if isinstance(msg, bytes) and msg[0] == 0x01:
                    sub, ts = struct.unpack_from("<IQ", msg, 1)
                    with self._lock:
                        self.messages.append((self.subs[sub], ts, msg[13:]))
                elif isinstance(msg, bytes) and msg[0] == 0x02:
                    self.times.append(struct.unpack_from("<Q", msg, 1)[0])
        finally:
            conn.close()


def _wait(pred, timeout_s: float) -> bool:
    ev = threading.Event()
    for _ in range(int(timeout_s / 0.05)):
        if pred():
            return True
        ev.wait(0.05)
    return pred()


def _refused(port: int) -> bool:
    s = socket.socket()
    s.settimeout(2.0)
    try:
        return s.connect_ex(("127.0.0.1", port)) != 0
    finally:
        s.close()


@pytest.mark.realtime
def test_a_client_watches_a_real_time_swarm_live(tmp_path):
    # Given a two-robot real-time swarm whose ground station serves Foxglove on a free port
    scen = tmp_path / "tiny.toml"
    scen.write_text(TINY)
    sc = load(str(scen))
    out = tmp_path / "out"
    started = time.time()
    swarm = RealtimeSwarm(sc, RunOptions(duration_s=2.0, out_dir=out), RealtimeOptions(port_offset=port_offset(21500)))
    ch = open_channels(sc.domain, out / "run.mcap", live_port=0)
    swarm.world.gcs.sink = ch
    port = ch.live.port
    client = Client(port, [TOPIC_SCENE, TOPIC_ERROR])
    try:
        client.start()
        # When a client has subscribed to the scene and E(t), and the swarm runs
        assert client.subscribed.wait(30), client.error
        res = swarm.run(2.0)
        n = len(res.t_s)
        # Then (waiting for what is still in flight) it receives every sample's scene and E
        assert _wait(lambda: client.count(TOPIC_SCENE) >= n and client.count(TOPIC_ERROR) >= n, 30)
    finally:
        ch.close()
        client.join(30)
    assert client.error is None and not client.is_alive()
    assert client.subprotocol == SUBPROTOCOL
    assert client.server_info["name"] == "swarmcov" and "time" in client.server_info["capabilities"]
    topics = {c["topic"]: c for c in client.channels.values()}
    assert topics[TOPIC_SCENE]["schemaName"] == "foxglove.SceneUpdate"
    assert topics[TOPIC_SCENE]["encoding"] == "protobuf"
    assert {"/robot/coverage_state", "/link/stats", "/coverage/error"} <= set(topics)
    # The E messages are coverage.csv's rows, at the samples' times
    with open(out / "coverage.csv", newline="") as f:
        cov = list(csv.DictReader(f))
    assert len(cov) == n
    by_topic = {t: [(ts, p) for cid, ts, p in client.messages if client.channels[cid]["topic"] == t]
                for t in (TOPIC_SCENE, TOPIC_ERROR)}  # fmt: skip
    t0_ns = by_topic[TOPIC_ERROR][0][0]  # the tlog's epoch: the wall clock at t = 0
    assert abs(t0_ns * 1e-9 - started) < 120
    for (ts, payload), row in zip(by_topic[TOPIC_ERROR], cov):
        e = json.loads(payload)
        assert ts - t0_ns == round(float(row["t_s"]) * 1e9)
        assert e["E_true"] == pytest.approx(float(row["E_true"]), rel=1e-8)
    # and each scene, decoded with the advertised schema, has both robots inside Q
    c = topics[TOPIC_SCENE]
    dec = DecoderFactory().decoder_for("protobuf", Schema(id=1, name=c["schemaName"], encoding="protobuf",
                                                          data=base64.b64decode(c["schema"])))  # fmt: skip
    for ts, payload in by_topic[TOPIC_SCENE]:
        ids = {e.id: e for e in dec(payload).entities}
        assert {"domain", "robot/1", "robot/2", "intruder/1"} <= set(ids)
        for r in ("robot/1", "robot/2"):
            p = ids[r].spheres[0].pose.position
            assert -2.0 <= p.x <= 2.0 and -2.0 <= p.y <= 2.0
    # the server told the client the run's time, and it is gone once the run is over
    assert client.times and client.times[-1] == by_topic[TOPIC_SCENE][-1][0]
    assert _refused(port)


def test_pacer_holds_a_lockstep_run_to_the_wall_clock():
    # Given a fake clock that advances only when the pacer sleeps
    now = [100.0]
    slept = []

    def sleep(s: float) -> None:
        slept.append(s)
        now[0] += s

    p = Pacer(1.0, clock=lambda: now[0], sleep=sleep)
    for k in range(11):  # samples at 0.0 .. 1.0 s, computed instantly
        p(k * 0.1)
    # Then the ten samples after the first wait 0.1 s each: 1 s of wall clock for 1 s of run
    assert len(slept) == 10 and sum(slept) == pytest.approx(1.0) and now[0] == pytest.approx(101.0)
    fast = Pacer(4.0, clock=lambda: now[0], sleep=sleep)
    slept.clear()
    for k in range(11):
        fast(k * 0.1)
    assert sum(slept) == pytest.approx(0.25)
    free = Pacer(0.0, clock=lambda: now[0], sleep=sleep)
    slept.clear()
    for k in range(11):
        free(k * 0.1)
    assert slept == []
    with pytest.raises(ValueError):
        Pacer(-1.0)


@pytest.mark.realtime
def test_live_on_a_taken_port_is_one_line_and_status_2(tmp_path):
    # Given a port some other program is listening on
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    try:
        port = s.getsockname()[1]
        r = subprocess.run([sys.executable, "-m", "sitl.app.cli", "run", "5r1i", "--duration", "0.2",
                            "--out", str(tmp_path), "--live", str(port), "--no-figures"],
                           env=env(), capture_output=True, text=True, timeout=120, check=False)  # fmt: skip
    finally:
        s.close()
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("swarmcov: error:")
    assert str(port) in lines[0] and "Traceback" not in r.stderr


@pytest.mark.realtime
def test_a_lockstep_run_streams_live_paced_to_the_wall_clock(tmp_path):
    # Given a lockstep run's channels opened as `swarmcov run --live 0` opens them (real-time pace)
    import argparse

    from sitl.sim.world import RunOptions as LockstepOptions
    from sitl.sim.lockstep import Simulation
    from sitl.app.viz_cli import open_viz

    sc = load("5r1i")
    a = argparse.Namespace(no_mcap=False, live=0, live_pace=1.0)
    ch = open_viz(sc.domain, tmp_path, a, lockstep=True)
    sim = Simulation(sc, LockstepOptions(duration_s=1.0, out_dir=tmp_path))
    sim.gcs.sink = ch
    client = Client(ch.live.port, [TOPIC_SCENE, TOPIC_ERROR])
    try:
        client.start()
        assert client.subscribed.wait(30), client.error
        # When the run goes (it computes 1 s in well under 1 s of wall clock unpaced)
        t0 = time.monotonic()
        res = sim.run()
        wall = time.monotonic() - t0
        n = len(res.t_s)
        assert _wait(lambda: client.count(TOPIC_SCENE) >= n and client.count(TOPIC_ERROR) >= n, 30)
    finally:
        ch.close()
        client.join(30)
    # Then the client got every sample, and the run took at least its simulated second
    assert client.error is None and n == 11
    assert wall >= 1.0  # the last sample (t = 1 s) is held until 1 s after the first
    assert ch.pacer.waited_s > 0.5
    assert (tmp_path / "run.mcap").stat().st_size > 0
