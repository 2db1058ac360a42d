"""run.mcap's messages, written without the per-message objects, are byte for byte what the
Foxglove SDK and json.dumps write for the same content: the scene against SceneUpdate.encode()
of the SDK's objects, the robot messages against json.dumps of their decoded fields, and a
run recorded through the compiled receive against one recorded through receive()."""

from __future__ import annotations

import json
import math
from collections import deque

import numpy as np
import pytest
from mcap.reader import make_reader

from groundstation import mcap as gm
from groundstation.coverage import voronoi_cells
from groundstation.scene import SceneWriter, point
from groundstation.station import SITL_EPOCH_US, GroundStation, Mission
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from tests.groundstation.test_hear import _datagrams

fm = pytest.importorskip("foxglove.messages")

SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])
COLOURS = (gm.ROBOT_RGBA, gm.INTRUDER_RGBA, gm.CELL_RGBA, gm.DOMAIN_RGBA, gm.FAULT_RGBA)


class SdkScene:
    """The scene built from the SDK's objects (SceneUpdate, SceneEntity, LinePrimitive, ...),
    each field as SceneWriter documents it: the reference its bytes are compared with."""

    def __init__(self, domain: np.ndarray, trail_s: float) -> None:
        self.domain, self.trail_s = domain, trail_s
        self.trails: dict[tuple[str, int], deque] = {}
        span = float((domain.max(axis=0) - domain.min(axis=0)).max())
        self.size = 0.03 * span

    def _colour(self, rgba):
        r, g, b, a = rgba
        return fm.Color(r=r, g=g, b=b, a=a)

    def _line(self, pts, rgba, thickness, kind):
        if isinstance(pts, np.ndarray):
            pts = [fm.Point3(x=float(x), y=float(y), z=0.0) for x, y in pts.tolist()]
        return fm.LinePrimitive(type=kind, thickness=thickness, scale_invariant=False, points=pts,
                                color=self._colour(rgba))  # fmt: skip

    def _trail(self, key, t_s, xy):
        q = self.trails.setdefault(key, deque())
        q.append((t_s, fm.Point3(x=float(xy[0]), y=float(xy[1]), z=0.0)))
        while q and q[0][0] < t_s - self.trail_s:
            q.popleft()
        return [p for _, p in q]

    def update(self, t_us, robots, intruders, robot_ids, labels, faulty) -> bytes:
        stamp = fm.Timestamp(sec=t_us // 1_000_000, nsec=(t_us % 1_000_000) * 1000)
        t_s, size = t_us * 1e-6, self.size
        strip, loop = fm.LinePrimitiveLineType.LineStrip, fm.LinePrimitiveLineType.LineLoop
        quat = fm.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)

        def sphere(x, y, rgba):
            at = fm.Pose(position=fm.Vector3(x=x, y=y, z=0.0), orientation=quat)
            return fm.SpherePrimitive(pose=at, size=fm.Vector3(x=size, y=size, z=size),
                                      color=self._colour(rgba))  # fmt: skip

        closed = np.vstack([self.domain, self.domain[:1]])
        entities = [fm.SceneEntity(timestamp=stamp, frame_id=gm.FRAME_ID, id="domain",
                                   lines=[self._line(closed, gm.DOMAIN_RGBA, 0.02,
                                                     strip)])]  # fmt: skip
        rob = np.asarray(robots, dtype=float).reshape(-1, 2)
        ok = np.isfinite(rob).all(axis=1)
        cell_of = dict(zip(np.flatnonzero(ok).tolist(), voronoi_cells(rob[ok], self.domain)))
        for i, sysid in enumerate(robot_ids):
            if not ok[i]:
                continue
            x, y = float(rob[i, 0]), float(rob[i, 1])
            lines = [
                self._line(
                    self._trail(("robot", sysid), t_s, rob[i]),
                    (*gm.ROBOT_RGBA[:3], 0.7),
                    0.01,
                    strip,
                )
            ]
            if len(cell_of[i]):
                lines.append(self._line(cell_of[i], gm.CELL_RGBA, 0.015, loop))
            text, pairs = labels(sysid)
            rgba, kinds = gm.ROBOT_RGBA, faulty.get(sysid)
            if kinds:
                rgba, text = gm.FAULT_RGBA, f"{text} [{' '.join(kinds)}]"
                pairs = [*pairs, ("faults", " ".join(kinds))]
            meta = [fm.KeyValuePair(key=k, value=v) for k, v in pairs]
            above = fm.Vector3(x=x, y=y + 1.2 * size, z=0.0)
            label = fm.TextPrimitive(pose=fm.Pose(position=above, orientation=quat),
                                     billboard=True, font_size=14.0, scale_invariant=True,
                                     color=self._colour(rgba), text=text)  # fmt: skip
            entities.append(fm.SceneEntity(timestamp=stamp, frame_id=gm.FRAME_ID,
                                           id=f"robot/{sysid}",
                                           spheres=[sphere(x, y, rgba)], lines=lines, texts=[label],
                                           metadata=meta))  # fmt: skip
        intr = np.asarray(intruders, dtype=float).reshape(-1, 2)
        for j in range(intr.shape[0]):
            if not np.isfinite(intr[j]).all():
                continue
            trail = self._trail(("intruder", j + 1), t_s, intr[j])
            entities.append(fm.SceneEntity(
                timestamp=stamp, frame_id=gm.FRAME_ID, id=f"intruder/{j + 1}",
                spheres=[sphere(float(intr[j, 0]), float(intr[j, 1]), gm.INTRUDER_RGBA)],
                lines=[self._line(trail, (*gm.INTRUDER_RGBA[:3], 0.7), 0.01, strip)]))  # fmt: skip
        return fm.SceneUpdate(entities=entities).encode()


def test_the_scene_bytes_are_the_sdks_encoding_of_the_same_objects():
    # Given robots that move, sit on an axis (a 0.0 or -0.0 coordinate, left out on the wire),
    # leave Q (an empty cell), vanish (NaN) and come back, under faults, with labels and metadata
    # that change (an empty value, a non-ASCII one), and intruders, one of them lost a while
    rng = np.random.default_rng(7)
    mine = SceneWriter(SQUARE, 0.35, gm.FRAME_ID, *COLOURS)
    ref = SdkScene(SQUARE, 0.35)
    ids = [3, 1, 7, 250, 12]
    for k in range(40):
        rob = rng.uniform(-2.4, 2.4, (5, 2))
        rob[0] = (0.0, -0.0) if k % 3 == 0 else (0.0, rob[0, 1])
        if k % 5 == 1:
            rob[1] = (9.0, 9.0)  # outside Q: no cell
        if k % 7 == 2:
            rob[2] = np.nan
        intr = rng.uniform(-3.0, 3.0, (2, 2))
        if 10 <= k < 14:
            intr[1] = np.nan
        faulty = {1: ["radio"], 250: ["death", "gps"]} if k % 4 == 0 else {}

        def labels(sysid, k=k):
            note = "" if k % 2 else "é"
            pairs = [("sysid", str(sysid)), ("note", note), ("error", str(0.1 * k))]
            return (f"{sysid} COVER" if sysid == 7 else str(sysid)), pairs

        t_us = SITL_EPOCH_US + k * 100_000 + (0 if k % 6 else 7)  # a stamp with and without µs
        # When both encode the sample
        # Then the bytes are the same
        assert mine.update(t_us, rob, intr, ids, labels, faulty) == ref.update(
            t_us, rob, intr, ids, labels, faulty
        ), k


def test_a_trail_point_is_a_point3_of_the_repeated_field():
    # Given coordinates with and without zeros, negative zero and large values
    for x, y in ((1.5, -2.25), (0.0, 3.0), (-0.0, 0.0), (1e300, -1e-300), (4.0, 0.0)):
        # When one point of a LinePrimitive is encoded alone
        line = fm.LinePrimitive(points=[fm.Point3(x=x, y=y, z=0.0)]).encode()
        # Then it is the line's points field as the SDK writes it
        assert point(5, x, y) == line, (x, y)


def _robot_frames(seed: int) -> list:
    """COVERAGE_STATE, COVERAGE_TIMING and HEARTBEAT frames with random and odd values (NaN,
    infinities, a trimmed payload, unknown enum values), as FrameReader returns them."""
    rng = np.random.default_rng(seed)
    raw: list[bytes] = []
    mav = endpoint(4, 191, raw.append)
    odd = (0.0, -0.0, float("nan"), float("inf"), -float("inf"), 3.4e38, 1e-45, 0.1)
    for _ in range(300):
        f = [float(odd[rng.integers(len(odd))]) if rng.random() < 0.2 else float(rng.normal() * 10)
             for _ in range(10)]  # fmt: skip
        small = [int(v) for v in rng.integers(0, 9, 6)]
        zeros = rng.random() < 0.2
        mav.coverage_state_send(int(rng.integers(0, 2**32)), *f, small[0], small[1] % 4, small[2],
                                small[3], 0 if zeros else small[4],
                                0 if zeros else small[5])  # fmt: skip
        mav.coverage_timing_send(*[int(v) for v in rng.integers(0, 2**16, 6)])
        mav.heartbeat_send(int(rng.integers(0, 50)), int(rng.integers(0, 20)),
                           int(rng.integers(0, 256)),
                           int(rng.integers(0, 2**32)), int(rng.integers(0, 10)))  # fmt: skip
    reader = FrameReader(wanted=(mavlink.MAVLINK_MSG_ID_COVERAGE_STATE,), datagram=True)
    return [fr for data in raw for fr in reader.feed(data)]


def test_a_robot_message_is_json_dumps_of_its_fields():
    # Given frames of the three robot messages with random and odd field values
    frames = _robot_frames(3)
    for fr in frames:
        dec = gm._Decoder(mavlink.mavlink_map[fr.msgid])
        vals = dec.values(fr)
        # When one is encoded for its channel
        text = dec.encode(fr, vals)
        # Then it is json.dumps of the fields (NaN and infinities as null), and its values are
        # those pymavlink decodes from the frame
        assert text == json.dumps(dec.fields(fr)).encode()
        msg = mavlink.MAVLink(None).decode(bytearray(fr.raw))
        for name, v in json.loads(text).items():
            if name in ("sysid", "compid") or name.endswith("_name"):
                continue
            want = getattr(msg, name)
            assert v == want or (v is None and not math.isfinite(want)), name


class _Tap:
    """A sink that keeps what it is handed."""

    def __init__(self, wanted=None) -> None:
        self.wanted = wanted
        self.got: list[tuple[int, list]] = []

    def frames(self, t_us, frames):
        # the unpacked fields by repr: a NaN equals itself there
        self.got.append((t_us, [(*fr[:4], repr(fr.fields), fr.raw) for fr in frames]))

    def sample(self, *a):
        pass

    def close(self):
        pass


@pytest.mark.parametrize("wanted", [None, frozenset(gm.ROBOT_TOPICS)])
def test_hear_hands_a_sink_the_frames_receive_would(wanted):
    # Given two stations with a sink, fed the same damaged datagrams, one through hear (the
    # compiled receive) and one through receive (the frame reader)
    by_hear, by_receive = _Tap(wanted), _Tap()
    a = GroundStation(Mission(SQUARE), sink=by_hear)
    b = GroundStation(Mission(SQUARE), sink=by_receive)
    data = _datagrams(11, 300)
    for k, d in enumerate(data):
        a.hear(10_000 * k, d)
        b.receive(10_000 * k, d)
    # Then the first sink got the frames of the ids it wants, as the second got them, at the
    # same times, and both stations counted the same
    keep = [
        (t, [fr for fr in frs if wanted is None or fr[0] in wanted]) for t, frs in by_receive.got
    ]
    assert by_hear.got == [(t, frs) for t, frs in keep if frs]
    assert sum(len(f) for _, f in by_hear.got) > 100
    assert a.link_summary() == b.link_summary() and a.stats == b.stats


def _link_summary_reference(gs: GroundStation) -> dict:
    """link_summary by its documented rules, from the public per-component SenderStats."""
    stats, comp, cov = gs.stats, mavlink.MAV_COMP_ID_ONBOARD_COMPUTER, 25
    merged: dict[tuple[int, int], list] = {}
    for sysid, compid in sorted(stats, key=lambda k: (k[0], k[1] == cov, k[1])):
        if compid == cov:
            own = [k for k in merged if k[0] == sysid]
            host = (sysid, comp) if (sysid, comp) in merged else (own[0] if own else None)
            if host is not None:
                merged[host].append(stats[sysid, compid])
                continue
        merged[sysid, compid] = [stats[sysid, compid]]
    out, rx, lost = {}, 0, 0
    for sysid, compid in sorted(merged):
        parts = merged[sysid, compid]
        r, n, d, o = (
            sum(getattr(p, f) for p in parts)
            for f in ("received", "lost", "duplicates", "reordered")
        )
        name = str(sysid) if sum(k[0] == sysid for k in merged) == 1 else f"{sysid}:{compid}"
        if compid != comp and (sysid, comp) in stats:
            out[name] = {"received": r, "lost": None, "duplicates": d, "reordered": None,
                         "loss": None,
                         "forwarded": True}  # fmt: skip
            continue
        rx, lost = rx + r, lost + n
        out[name] = {
            "received": r,
            "lost": n,
            "duplicates": d,
            "reordered": o,
            "loss": n / (r + n) if r + n else 0.0,
        }
    out["all"] = {"received": rx, "lost": lost, "loss": lost / (rx + lost) if rx + lost else 0.0,
                  "crc_bad": gs.reader.frames_bad, "unknown": gs.reader.unknown,
                  "rejected_reports": gs.rejected_reports}  # fmt: skip
    return out


def test_link_summary_merges_components_by_its_rules():
    # Given a station that heard systems 0..255 as components 1, 25 (coverage) and 191
    # (companion), with gaps, duplicates and damage, and systems with some of them only: 1 and
    # 25 (an ideal robot), 25 alone, 191 and 25, 2 and 25 (no companion)
    gs = GroundStation(Mission(SQUARE))
    for k, d in enumerate(_datagrams(5, 400)):
        gs.hear(10_000 * k, d)
    out: list[bytes] = []
    for sysid, comps in (
        (20, (1, 25)),
        (21, (25,)),
        (22, (191, 25)),
        (23, (2, 25)),
        (24, (2, 1, 25)),
    ):
        for c in comps:
            mav = endpoint(sysid, c, out.append)
            for _ in range(3):
                mav.heartbeat_send(18, 8, 0, 0, 4)
            mav.seq += 2  # two lost
            mav.heartbeat_send(18, 8, 0, 0, 4)
    for k, d in enumerate(out):
        gs.hear(5_000_000 + 10_000 * k, d)
    # Then its link summary is the one the per-component counts give by the merge rules
    summary = gs.link_summary()
    assert summary == _link_summary_reference(gs)
    assert summary["20"]["received"] == 8 and summary["21"]["lost"] == 2
    assert "24:1" in summary and "24:2" in summary and "23" in summary
    assert any(v.get("forwarded") for v in summary.values())


def test_a_recording_through_the_compiled_receive_is_the_one_receive_writes(tmp_path):
    # Given two stations recording run.mcap, fed the same datagrams and samples, one through
    # hear and one through receive
    data = _datagrams(2, 200)
    paths = []
    for how in ("hear", "receive"):
        path = tmp_path / f"{how}.mcap"
        gs = GroundStation(Mission(SQUARE), sink=gm.open_channels(SQUARE, path))
        for k, d in enumerate(data):
            getattr(gs, how)(10_000 * k, d)
            if k % 10 == 0:
                rob = np.array([[0.1 * (k % 7), -1.0], [1.0, 0.5 + 0.01 * k]])
                gs.sample(k * 0.01, rob, np.array([[0.0, 0.2]]), [1, 2])
        gs.close()
        paths.append(path)

    # Then the recordings hold the same messages: topics, log times and bytes
    def messages(path):
        with open(path, "rb") as f:
            return [(c.topic, m.log_time, m.data) for _, c, m in make_reader(f).iter_messages()]

    a, b = messages(paths[0]), messages(paths[1])
    assert a == b and len(a) > 100


def _link_json_reference(gs: GroundStation, t_s) -> bytes:
    """/link/stats as json.dumps of the link summary, each sender's sysid (and compid) in front."""
    link = gs.link_summary()
    senders = [{"sysid": int(k.split(":")[0]), **({"compid": int(k.split(":")[1])} if ":" in k else {}),
                **v} for k, v in link.items() if k != "all"]  # fmt: skip
    return json.dumps({"t_s": t_s, "senders": senders, "all": link["all"]}).encode()


def test_the_link_stats_message_is_json_dumps_of_the_link_summary():
    # Given a station that heard damaged datagrams, then systems with every mix of components
    # (a companion and its autopilot: forwarded; coverage components merged) and lost frames
    gs = GroundStation(Mission(SQUARE))
    assert gm._link_json(gs, 0.0, True) == _link_json_reference(gs, 0.0)  # nothing heard yet
    for k, d in enumerate(_datagrams(9, 300)):
        gs.hear(10_000 * k, d)
    out: list[bytes] = []
    for sysid, comps in ((20, (1, 25)), (21, (25,)), (22, (191, 25)), (23, (2, 25)), (24, (191, 1))):
        for c in comps:
            mav = endpoint(sysid, c, out.append)
            for _ in range(3):
                mav.heartbeat_send(18, 8, 0, 0, 4)
            mav.seq += 3
            mav.heartbeat_send(18, 8, 0, 0, 4)
    for k, d in enumerate(out):
        gs.hear(5_000_000 + 10_000 * k, d)
        # When /link/stats is written after each datagram, at a float time and at a numpy one
        # (which takes json.dumps itself)
        for t_s in (0.1 * k, 1e-7 * k, np.float64(0.3)):
            exact = type(t_s) is float
            # Then it is json.dumps of the summary's dict, byte for byte
            assert gm._link_json(gs, t_s, exact) == _link_json_reference(gs, t_s), (k, t_s)
    summary = gs.link_summary()
    assert summary["24:1"]["forwarded"] and summary["21"]["lost"] == 3 and summary["all"]["crc_bad"] > 0


def test_the_coverage_error_message_is_json_dumps_of_the_sample():
    # Given samples with finite, NaN and infinite errors, at float and numpy times
    from groundstation.station import Sample

    cases = [Sample(0.1, 8.082506150006393, 0.0, 0), Sample(10.0, float("nan"), 1e-300, 9),
             Sample(0.3, 2.5, float("inf"), 2), Sample(np.float64(0.2), 1.0, 2.0, 3),
             Sample(1.25, np.float64(0.5), 0.25, 1)]  # fmt: skip
    for s in cases:
        exact = type(s.t_s) is float and math.isfinite(s.t_s)
        # When /coverage/error is written
        ref = {"t_s": s.t_s, "E_true": gm._finite(s.E_true), "E_reported": s.E_reported,
               "robots_reporting": s.robots_reporting}  # fmt: skip
        # Then it is json.dumps of its fields (a non-finite E_true as null)
        assert gm._error_json(s, exact) == json.dumps(ref).encode(), s


def _label_reference(ch: gm.SwarmChannels, sysid: int) -> tuple[str, list[tuple[str, str]]]:
    """A robot's label text and metadata pairs, by the rules of SwarmChannels._robot_label."""
    pairs = [("sysid", str(sysid))]
    st = ch._state.get(sysid)
    if st is None:
        return str(sysid), pairs
    dec, text = ch._cov, str(sysid)
    if ch._flight_at is not None:
        name = dec.name_of("flight_state", st)
        pairs.append(("flight_state", name))
        if st[ch._flight_at] != 0:
            text = f"{sysid} {name}"
    pairs.append(("controller", dec.name_of("controller", st)))
    for key in ("error", "mass", "neighbours", "flags"):
        v = st[dec.index[key]]
        pairs.append((key, str(gm._finite(float(v))) if key in dec.floats else str(v)))
    return text, pairs


def test_a_robots_label_and_metadata_bytes_are_those_of_its_pairs(tmp_path):
    # Given channels that heard COVERAGE_STATEs with random and odd values (NaN, infinities,
    # unknown controllers and flight states) from several robots, and a robot not heard
    ch = gm.open_channels(SQUARE, tmp_path / "run.mcap")
    frames = [fr for fr in _robot_frames(5) if fr.msgid == mavlink.MAVLINK_MSG_ID_COVERAGE_STATE]
    for k, fr in enumerate(frames):
        fr = fr._replace(sysid=1 + k % 7)
        ch.frames(1000 * k, [fr])
        for sysid in (1 + k % 7, 99):
            # When its label is made
            text, meta = ch._robot_label(sysid)
            # Then its text is the reference's and its metadata the bytes of the reference's pairs
            want_text, pairs = _label_reference(ch, sysid)
            assert (text, meta) == (want_text, ch._scene.meta(pairs)), (k, pairs)
    ch.close()


def test_trails_longer_than_the_writers_first_room_are_the_sdks_encoding():
    # Given a scene with a long trail (more points than the writer first keeps room for: it
    # grows), robots that come and go, and labels given as metadata bytes
    rng = np.random.default_rng(11)
    mine = SceneWriter(SQUARE, 2.0, gm.FRAME_ID, *COLOURS)
    ref = SdkScene(SQUARE, 2.0)
    for k in range(400):
        n = 3 + (k // 50) % 3
        rob = rng.uniform(-2.4, 2.4, (n, 2))
        ids = list(range(1, n + 1))
        intr = rng.uniform(-3.0, 3.0, (1 + k % 2, 2))

        def pairs(sysid, k=k):
            return str(sysid), [("sysid", str(sysid)), ("k", "x" * (k % 200))]

        def as_bytes(sysid, pairs=pairs):
            text, p = pairs(sysid)
            return text, mine.meta(p)

        t_us = SITL_EPOCH_US + k * 10_000
        if k == 100:
            mine._out = mine._out[:64]  # and its output buffer too short: it grows and writes again
        # When both encode the sample
        got = mine.update(t_us, rob, intr, ids, as_bytes, {2: ["gps"]} if k % 9 == 0 else {})
        # Then the bytes are the same
        assert got == ref.update(t_us, rob, intr, ids, pairs, {2: ["gps"]} if k % 9 == 0 else {}), k
    assert mine._tt.shape[1] > 128 and mine._out.shape[0] > 64  # the trails' room grew


def test_the_faults_and_error_messages_of_a_recording_are_json_dumps_of_their_fields(tmp_path):
    # Given channels recording samples at float times, with no fault, then with one in force
    path = tmp_path / "run.mcap"
    gs = GroundStation(Mission(SQUARE), sink=gm.open_channels(SQUARE, path))
    rob, intr = np.array([[0.5, -1.0], [1.0, 0.5]]), np.array([[0.0, 0.2]])
    for k in range(6):
        if k == 3:
            gs.sink.schedule_faults([{"spec": "radio:2@0.3", "kind": "radio", "sysid": 2,
                                      "start_s": 0.3, "end_s": None}])  # fmt: skip
        # When each sample is recorded
        gs.sample(0.1 * k, rob, intr, [1, 2])
    gs.close()
    with open(path, "rb") as f:
        got = {(c.topic, m.log_time): m.data for _, c, m in make_reader(f).iter_messages()}
    # Then /faults and /coverage/error hold json.dumps of their fields, byte for byte
    for k, s in enumerate(gs.samples):
        ns = gs.tlog_time_us(round(s.t_s * 1e6)) * 1000
        active = [{"spec": "radio:2@0.3", "kind": "radio", "sysid": 2}] if k >= 3 else []
        faults = {"t_s": s.t_s, "n_active": len(active), "active": active}
        assert got["/faults", ns] == json.dumps(faults).encode(), k
        err = {"t_s": s.t_s, "E_true": gm._finite(s.E_true), "E_reported": s.E_reported,
               "robots_reporting": s.robots_reporting}  # fmt: skip
        assert got["/coverage/error", ns] == json.dumps(err).encode(), k
