"""run.mcap: what the ground station saw, read back with the mcap reader (not the SDK that wrote it)."""

from __future__ import annotations

import argparse
import csv
import json
import pathlib
import struct
import sys
import time

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from groundstation.station import SITL_EPOCH_US
from protocol import mavlink_swarmcov as mavlink
from sitl.app.runner import run_and_write
from sitl.sim.scenario import load

EPOCH_NS = SITL_EPOCH_US * 1000  # a lockstep tlog's Unix time of t = 0, in ns
EXPECTED = {  # topic -> (schema name, schema encoding, message encoding)
    "/scene": ("foxglove.SceneUpdate", "protobuf", "protobuf"),
    "/coverage/error": ("swarmcov.CoverageError", "jsonschema", "json"),
    "/link/stats": ("swarmcov.LinkStats", "jsonschema", "json"),
    "/robot/coverage_state": ("swarmcov.COVERAGE_STATE", "jsonschema", "json"),
    "/robot/coverage_timing": ("swarmcov.COVERAGE_TIMING", "jsonschema", "json"),
    "/robot/heartbeat": ("swarmcov.HEARTBEAT", "jsonschema", "json"),
    "/events": ("foxglove.Log", "protobuf", "protobuf"),
    "/faults": ("swarmcov.Faults", "jsonschema", "json"),
}


def _args(**kw) -> argparse.Namespace:
    base = dict(controller=None, duration=None, seed=None, noise=None, detect_noise=None,
                disturbance=None, param=[])  # fmt: skip
    base.update(kw)
    return argparse.Namespace(**base)


def _csv(path: pathlib.Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _tlog(path: pathlib.Path) -> list[tuple[int, int, int]]:
    """(timestamp, Unix-epoch µs, msgid, sysid) of every tlog record (all MAVLink 2 frames)."""
    data = path.read_bytes()
    out, i = [], 0
    while i < len(data):
        (ts,) = struct.unpack_from(">Q", data, i)
        i += 8
        assert data[i] == 0xFD
        plen, iflags = data[i + 1], data[i + 2]
        msgid = data[i + 7] | data[i + 8] << 8 | data[i + 9] << 16
        out.append((ts, msgid, data[i + 5]))
        i += 12 + plen + (13 if iflags & 1 else 0)
    return out


@pytest.fixture(scope="module")
def run_9r3i(tmp_path_factory):
    out = tmp_path_factory.mktemp("mcap9r3i")
    run_and_write(load("9r3i"), out, _args(duration=3.0), figures=False)
    return out


def _messages(path: pathlib.Path, topics: list[str] | None = None):
    """(topic, log time ns, message): JSON as dicts, protobuf decoded from the file's own schema."""
    factory = DecoderFactory()
    decoders = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(topics=topics, log_time_order=True):
            if channel.message_encoding == "json":
                yield channel.topic, message.log_time, json.loads(message.data)
                continue
            dec = decoders.get(channel.id)
            if dec is None:
                dec = decoders[channel.id] = factory.decoder_for(channel.message_encoding, schema)
            yield channel.topic, message.log_time, dec(message.data)


def test_a_9r3i_recording_has_the_expected_channels_and_schemas(run_9r3i):
    # Given a 9R3I run; When its run.mcap is read with the mcap reader
    with open(run_9r3i / "run.mcap", "rb") as f:
        summary = make_reader(f).get_summary()
    # Then every expected topic is there once, with its schema and encoding
    got = {c.topic: (summary.schemas[c.schema_id].name, summary.schemas[c.schema_id].encoding,
                     c.message_encoding) for c in summary.channels.values()}  # fmt: skip
    assert got == EXPECTED
    # and the robot channels' schemas hold every field of the dialect's message
    by_topic = {c.topic: summary.schemas[c.schema_id] for c in summary.channels.values()}
    props = json.loads(by_topic["/robot/coverage_state"].data)["properties"]
    assert set(mavlink.MAVLink_coverage_state_message.fieldnames) <= set(props)


def test_one_scene_per_sample_with_robots_at_the_true_positions(run_9r3i):
    # Given the run's truth.csv and coverage.csv
    cov = _csv(run_9r3i / "coverage.csv")
    truth: dict[str, dict[int, tuple[float, float]]] = {}
    intruders: dict[str, dict[int, tuple[float, float]]] = {}
    for r in _csv(run_9r3i / "truth.csv"):
        into = truth if r["kind"] == "robot" else intruders
        into.setdefault(r["t_s"], {})[int(r["id"])] = (float(r["x_m"]), float(r["y_m"]))
    scenes = list(_messages(run_9r3i / "run.mcap", ["/scene"]))
    # Then there is one scene per sample, stamped with the sample's time
    assert len(scenes) == len(cov) == 31
    sc = load("9r3i")
    area_q = 25.0
    for (_, log_ns, scene), row in zip(scenes, cov):
        t_key = row["t_s"]
        assert log_ns == EPOCH_NS + round(float(t_key) * 1e9)  # the tlog's epoch plus sample time
        ents = {e.id: e for e in scene.entities}
        assert set(ents) == {"domain"} | {f"robot/{i}" for i in range(1, 10)} | {f"intruder/{j}" for j in (1, 2, 3)}
        area = 0.0
        for i, (x, y) in truth[t_key].items():
            e = ents[f"robot/{i}"]
            assert e.timestamp.seconds * 10**9 + e.timestamp.nanos == log_ns
            p = e.spheres[0].pose.position
            # robot positions equal truth.csv (which is written to 1e-6 m)
            assert p.x == pytest.approx(x, abs=1e-6) and p.y == pytest.approx(y, abs=1e-6)
            cell = [ln for ln in e.lines if ln.type == ln.LINE_LOOP]  # the Voronoi cell
            assert len(cell) == 1
            poly = np.array([(q.x, q.y) for q in cell[0].points])
            # the robot lies in its own cell, and the cells tile Q
            d = np.roll(poly, -1, axis=0) - poly
            cross = d[:, 0] * (y - poly[:, 1]) - d[:, 1] * (x - poly[:, 0])
            assert (cross >= -1e-9).all()
            area += 0.5 * float(np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]))
        assert area == pytest.approx(area_q, rel=1e-9)
        for j, (x, y) in intruders[t_key].items():
            p = ents[f"intruder/{j}"].spheres[0].pose.position
            assert p.x == pytest.approx(x, abs=1e-6) and p.y == pytest.approx(y, abs=1e-6)
        dom = ents["domain"].lines[0].points
        assert [(q.x, q.y) for q in dom][:-1] == [tuple(v) for v in sc.domain.tolist()]


def test_e_series_equal_coverage_csv(run_9r3i):
    cov = _csv(run_9r3i / "coverage.csv")
    errs = list(_messages(run_9r3i / "run.mcap", ["/coverage/error"]))
    assert len(errs) == len(cov)
    for (_, log_ns, e), row in zip(errs, cov):
        assert log_ns == EPOCH_NS + round(float(row["t_s"]) * 1e9)
        # coverage.csv holds 9 significant digits
        assert e["E_true"] == pytest.approx(float(row["E_true"]), rel=1e-8)
        assert e["E_reported"] == pytest.approx(float(row["E_reported"]), rel=1e-8)
        assert e["robots_reporting"] == int(row["robots_reporting"])
    assert errs[-1][2]["E_true"] < errs[0][2]["E_true"]  # the run did cover


def test_robot_messages_carry_the_tlog_timestamps(run_9r3i):
    # Given the tlog's COVERAGE_STATE and HEARTBEAT records
    tlog = _tlog(run_9r3i / "telemetry.tlog")
    for topic, mid in (("/robot/coverage_state", mavlink.MAVLINK_MSG_ID_COVERAGE_STATE),
                       ("/robot/heartbeat", mavlink.MAVLINK_MSG_ID_HEARTBEAT)):  # fmt: skip
        want = [(ts, sysid) for ts, m, sysid in tlog if m == mid]
        msgs = list(_messages(run_9r3i / "run.mcap", [topic]))
        # Then the MCAP has exactly those messages, at exactly the tlog's times (µs in ns)
        assert all(log_ns % 1000 == 0 for _, log_ns, _ in msgs)
        got = [(log_ns // 1000, msg["sysid"]) for _, log_ns, msg in msgs]
        assert sorted(got) == sorted(want) and len(want) > 0


def test_coverage_state_fields_match_the_reported_error(run_9r3i):
    states = [m for _, _, m in _messages(run_9r3i / "run.mcap", ["/robot/coverage_state"])]
    assert {m["sysid"] for m in states} == set(range(1, 10))
    for m in states:
        assert set(mavlink.MAVLink_coverage_state_message.fieldnames) <= set(m)
        assert m["error"] is None or m["error"] >= 0.0
    # the last E_reported sample is the sum of each robot's last error reported before it
    cov = _csv(run_9r3i / "coverage.csv")
    last = {}
    t_end_ns = EPOCH_NS + round(float(cov[-1]["t_s"]) * 1e9)
    for _, log_ns, m in _messages(run_9r3i / "run.mcap", ["/robot/coverage_state"]):
        if log_ns <= t_end_ns and m["flags"] & mavlink.COVERAGE_STATE_FLAGS_VALID:
            last[m["sysid"]] = m["error"]
    assert sum(last.values()) == pytest.approx(float(cov[-1]["E_reported"]), rel=1e-6)


def test_link_stats_count_what_the_tlog_holds(run_9r3i):
    stats = [m for _, _, m in _messages(run_9r3i / "run.mcap", ["/link/stats"])]
    final = stats[-1]
    tlog = _tlog(run_9r3i / "telemetry.tlog")
    t_end = SITL_EPOCH_US + round(float(final["t_s"]) * 1e6)
    heard = [r for r in tlog if r[0] <= t_end]
    assert final["all"]["received"] == len(heard)
    assert {s["sysid"] for s in final["senders"]} == set(range(1, 10))


def test_no_mcap_writes_none(tmp_path):
    run_and_write(load("5r1i"), tmp_path, _args(duration=0.3, no_mcap=True), figures=False)
    assert (tmp_path / "coverage.csv").exists() and not (tmp_path / "run.mcap").exists()


def test_without_the_sdk_the_run_works_and_says_how_to_get_it(tmp_path, monkeypatch, capsys):
    # Given a Python where `import foxglove` fails
    monkeypatch.setitem(sys.modules, "foxglove", None)
    monkeypatch.setitem(sys.modules, "foxglove.messages", None)
    # When a run is made
    run_and_write(load("5r1i"), tmp_path, _args(duration=0.3), figures=False)
    # Then it writes its outputs, no run.mcap, and one line saying how to install the SDK
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "pip install" in err[0] and "foxglove-sdk" in err[0]
    assert (tmp_path / "summary.json").exists() and not (tmp_path / "run.mcap").exists()


@pytest.mark.realtime
def test_gcs_records_the_robots_it_hears_by_sysid(tmp_path):
    # Given `swarmcov gcs`'s loop on a loopback port, recording run.mcap
    import socket
    import threading
    import time

    from groundstation.live import run_gcs
    from groundstation.mcap import open_channels
    from groundstation.station import Mission
    from protocol.codec import endpoint
    from tests.netutil import port_offset

    port = 14550 + port_offset(21600)
    sc = load("9r3i")
    out = tmp_path / "gcs"
    out.mkdir()
    sink = open_channels(sc.domain, out / "run.mcap")
    done: dict = {}
    g = threading.Thread(target=lambda: done.update(run_gcs(
        f"udpin:127.0.0.1:{port}", out, Mission(sc.domain), duration_s=1.5, figures=False, sink=sink)))  # fmt: skip
    g.start()
    # When robots 3 and 7 (only) report their positions in COVERAGE_STATE at 20 Hz
    where = {3: (-1.0, 0.5), 7: (1.25, -0.75)}
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sent: list[bytes] = []
        eps = {i: endpoint(i, 1, sent.append) for i in where}
        t_end = time.monotonic() + 1.3
        while time.monotonic() < t_end:
            for i, (x, y) in where.items():
                eps[i].coverage_state_send(0, x, y, x, y, 1.0, 0.01, 0.0, 0.0, 0.0, 0.0, 0, 0, 1, 4,
                                           mavlink.COVERAGE_STATE_FLAGS_VALID)  # fmt: skip
            for d in sent:
                s.sendto(d, ("127.0.0.1", port))
            sent.clear()
            time.sleep(0.05)
    finally:
        s.close()
        g.join(30)
    assert not g.is_alive() and done
    # Then its scenes hold robot/3 and robot/7, at the positions they reported
    scenes = [m for _, _, m in _messages(out / "run.mcap", ["/scene"])]
    assert len(scenes) >= 5
    last = {e.id: e for e in scenes[-1].entities}
    assert {k for k in last if k.startswith("robot/")} == {"robot/3", "robot/7"}
    for i, (x, y) in where.items():
        p = last[f"robot/{i}"].spheres[0].pose.position
        assert (p.x, p.y) == pytest.approx((x, y))
    states = [m for _, _, m in _messages(out / "run.mcap", ["/robot/coverage_state"])]
    assert {m["sysid"] for m in states} == {3, 7}


@pytest.mark.realtime
def test_sitl_realtime_writes_run_mcap_beside_its_tlog(tmp_path):
    from sitl.app.cli import main
    from tests.netutil import TINY, port_offset

    scen = tmp_path / "tiny.toml"
    scen.write_text(TINY)
    out = tmp_path / "rt"
    started = time.time()
    rc = main(["sitl", str(scen), "--realtime", "--duration", "1", "--out", str(out), "--no-figures",
               "--port-offset", str(port_offset(21700))])  # fmt: skip
    assert rc == 0
    cov = _csv(out / "coverage.csv")
    scenes = list(_messages(out / "run.mcap", ["/scene"]))
    assert len(scenes) == len(cov) == 11
    # stamped like the tlog: its wall-clock epoch (Unix time of t = 0) plus the sample time
    ns = [n for _, n, _ in scenes]
    assert [n - ns[0] for n in ns] == [round(float(r["t_s"]) * 1e9) for r in cov]
    assert abs(ns[0] * 1e-9 - started) < 120
    tlog = _tlog(out / "telemetry.tlog")
    assert ns[0] <= tlog[0][0] * 1000 and tlog[-1][0] * 1000 <= ns[-1] + 500_000_000


def test_a_robots_entity_carries_its_last_reported_state(tmp_path):
    # Given the channels fed one COVERAGE_STATE of robot 4 (a flight state when the dialect has one)
    from groundstation.mcap import open_channels
    from groundstation.station import GroundStation, Mission
    from protocol.codec import endpoint

    sc = load("9r3i")
    gs = GroundStation(Mission(sc.domain), sink=open_channels(sc.domain, tmp_path / "run.mcap"))
    cls = mavlink.MAVLink_coverage_state_message
    values = dict.fromkeys(cls.fieldnames, 0)
    values.update(pos_x=0.5, pos_y=-0.25, error=0.125, mass=2.0, neighbours=3,
                  flags=mavlink.COVERAGE_STATE_FLAGS_VALID, controller=mavlink.COVERAGE_CONTROLLER_RAFC)  # fmt: skip
    has_flight = "flight_state" in values
    if has_flight:
        values["flight_state"] = mavlink.COVERAGE_FLIGHT_STATE_COVER
    out: list[bytes] = []
    endpoint(4, 191, out.append).send(cls(*[values[f] for f in cls.fieldnames]))
    gs.receive(40_000, out[0])
    # When the station samples
    gs.sample(0.1, np.array([[0.5, -0.25]]), np.zeros((0, 2)), [4])
    gs.close()
    (_, _, scene), = _messages(tmp_path / "run.mcap", ["/scene"])
    e = {x.id: x for x in scene.entities}["robot/4"]
    meta = {kv.key: kv.value for kv in e.metadata}
    # Then its metadata has the reported state, and its label the flight state when there is one
    assert meta["sysid"] == "4" and meta["controller"] == "RAFC"
    assert float(meta["error"]) == 0.125 and meta["neighbours"] == "3"
    if has_flight:
        assert meta["flight_state"] == "COVER" and e.texts[0].text == "4 COVER"
    else:
        assert "flight_state" not in meta and e.texts[0].text == "4"


def test_scheduled_faults_are_logged_drawn_and_announced(tmp_path):
    # Given a run whose channels know of two faults: robot 2's radio from 0.2 to 0.4 s, robot 3
    # dead from 0.3 s
    from groundstation.mcap import open_channels
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions

    sc = load("5r1i")
    sim = Simulation(sc, RunOptions(duration_s=0.6, out_dir=tmp_path))
    ch = open_channels(sc.domain, tmp_path / "run.mcap")
    ch.schedule_faults([{"spec": "radio:2@0.2+0.2", "kind": "radio", "sysid": 2, "start_s": 0.2, "end_s": 0.4},
                        {"spec": "death:3@0.3", "kind": "death", "sysid": 3, "start_s": 0.3, "end_s": None}])  # fmt: skip
    sim.gcs.sink = ch
    sim.run()
    # Then /faults lists the active ones at each sample
    faults = [(round(m["t_s"], 3), [f["spec"] for f in m["active"]])
              for _, _, m in _messages(tmp_path / "run.mcap", ["/faults"])]  # fmt: skip
    assert faults == [(0.0, []), (0.1, []), (0.2, ["radio:2@0.2+0.2"]),
                      (0.3, ["radio:2@0.2+0.2", "death:3@0.3"]), (0.4, ["death:3@0.3"]),
                      (0.5, ["death:3@0.3"]), (0.6, ["death:3@0.3"])]  # fmt: skip
    # and /events has each start and end at its own time
    events = [(ns, m.message) for _, ns, m in _messages(tmp_path / "run.mcap", ["/events"])
              if m.message.startswith("fault")]  # fmt: skip
    assert events == [(EPOCH_NS + 200_000_000, "fault radio:2@0.2+0.2 begins"),
                      (EPOCH_NS + 300_000_000, "fault death:3@0.3 begins"),
                      (EPOCH_NS + 400_000_000, "fault radio:2@0.2+0.2 ends")]  # fmt: skip
    # and a robot under a fault is grey with the fault's kind in its label
    scenes = {round((ns - EPOCH_NS) / 1e9, 3): s for _, ns, s in _messages(tmp_path / "run.mcap", ["/scene"])}
    at = {e.id: e for e in scenes[0.3].entities}
    assert at["robot/2"].texts[0].text.endswith("[radio]") and at["robot/3"].texts[0].text.endswith("[death]")
    assert at["robot/2"].spheres[0].color.b == pytest.approx(0.55)
    assert at["robot/1"].texts[0].text == "1" and at["robot/1"].spheres[0].color.b > 0.7
    assert {e.id: e for e in scenes[0.5].entities}["robot/2"].texts[0].text == "2"


def test_flight_states_are_named_and_their_changes_announced(tmp_path):
    # Given robots next to simulated autopilots (9r3i-px4), from the ground up
    run_and_write(load("9r3i-px4"), tmp_path, _args(duration=8.0), figures=False)
    states = [m for _, _, m in _messages(tmp_path / "run.mcap", ["/robot/coverage_state"])]
    # Then every COVERAGE_STATE carries its flight state by name, as the dialect names it
    enum = mavlink.enums["COVERAGE_FLIGHT_STATE"]
    assert all(enum[m["flight_state"]].name == "COVERAGE_FLIGHT_STATE_" + m["flight_state_name"] for m in states)
    # and /events has each robot's changes, in the order its reports show them, up to COVER
    events = [m.message for _, _, m in _messages(tmp_path / "run.mcap", ["/events"])]
    for sysid in range(1, 10):
        seen = []
        for m in states:
            if m["sysid"] == sysid and (not seen or seen[-1] != m["flight_state_name"]):
                seen.append(m["flight_state_name"])
        announced = [e.rsplit(" ", 1)[-1] for e in events if e.startswith(f"robot {sysid} flight state")]
        assert announced == seen and "COVER" in seen
    hb = [m for _, _, m in _messages(tmp_path / "run.mcap", ["/robot/heartbeat"])]
    assert {m["compid"] for m in hb} == {1, 191} and all(m["system_status_name"] for m in hb)


def test_a_fault_plan_becomes_the_recorded_schedule():
    # Given faults as the simulator describes them (kind, sysid, t_s, duration_s, spec())
    from dataclasses import dataclass

    from sitl.app.viz_cli import fault_schedule

    @dataclass
    class F:
        kind: str
        sysid: int | None
        t_s: float
        duration_s: float | None = None

        def spec(self) -> str:
            return f"{self.kind}:{self.sysid}@{self.t_s:g}" + ("" if self.duration_s is None else f"+{self.duration_s:g}")

    class Plan:
        faults = [F("radio", 2, 1.0, 0.5), F("death", 3, 2.0), F("join", 4, 1.5), F("gcs", None, 3.0, 1.0)]

    # Then each is in force from its start to its end (a death for good, a join until it boots)
    assert fault_schedule(Plan()) == [
        {"spec": "radio:2@1+0.5", "kind": "radio", "sysid": 2, "start_s": 1.0, "end_s": 1.5},
        {"spec": "death:3@2", "kind": "death", "sysid": 3, "start_s": 2.0, "end_s": None},
        {"spec": "join:4@1.5", "kind": "join", "sysid": 4, "start_s": 0.0, "end_s": 1.5},
        {"spec": "gcs:None@3+1", "kind": "gcs", "sysid": None, "start_s": 3.0, "end_s": 4.0},
    ]
    assert fault_schedule(None) == []


def test_a_resumed_ground_station_keeps_the_earlier_recordings(tmp_path):
    from sitl.app.viz_cli import mcap_path

    assert mcap_path(tmp_path) == tmp_path / "run.mcap"
    (tmp_path / "run.mcap").write_bytes(b"first")
    assert mcap_path(tmp_path) == tmp_path / "run.mcap"  # a new run overwrites
    assert mcap_path(tmp_path, resume=True) == tmp_path / "run-2.mcap"
    (tmp_path / "run-2.mcap").write_bytes(b"second")
    assert mcap_path(tmp_path, resume=True) == tmp_path / "run-3.mcap"


def test_swarmcov_run_records_its_faults(tmp_path):
    # Given a run with a radio fault on robot 2 and robot 3's death (--fault, sitl/sim/faults.py)
    from sitl.app.cli import main

    rc = main(["run", "5r1i", "--duration", "1", "--out", str(tmp_path), "--no-figures",
               "--fault", "radio:2@0.2+0.3", "--fault", "death:3@0.5"])  # fmt: skip
    assert rc == 0
    # Then /faults has them in force exactly over their windows, at every sample
    faults = {round(m["t_s"], 3): sorted(f["spec"] for f in m["active"])
              for _, _, m in _messages(tmp_path / "run.mcap", ["/faults"])}  # fmt: skip
    for t, active in faults.items():
        want = (["death:3@0.5"] if t >= 0.5 else []) + (["radio:2@0.2+0.3"] if 0.2 <= t < 0.5 else [])
        assert active == sorted(want), t
    assert len(faults) == 11
    # and /events announces each, at its own time on the tlog's clock
    events = [(ns - EPOCH_NS, m.message) for _, ns, m in _messages(tmp_path / "run.mcap", ["/events"])
              if m.message.startswith("fault")]  # fmt: skip
    assert events == [(200_000_000, "fault radio:2@0.2+0.3 begins"), (500_000_000, "fault radio:2@0.2+0.3 ends"),
                      (500_000_000, "fault death:3@0.5 begins")]  # fmt: skip
