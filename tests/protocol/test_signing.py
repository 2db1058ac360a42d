"""MAVLink 2 signing: the verification order, rejections and counters, and signed lockstep runs."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as pm

from firmware.state import NBR_TABLE_FIELDS
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import FrameReader, endpoint
from protocol.signing import (
    SITL_EPOCH,
    TICKS_PER_S,
    SigningConfig,
    SigningError,
    key_from_text,
)

KEY = hashlib.sha256(b"swarm key").digest()
WRONG = hashlib.sha256(b"not the swarm key").digest()
T0 = SITL_EPOCH + 1000 * TICKS_PER_S  # a legitimate sender's clock, signing units
HB = mavlink.MAVLINK_MSG_ID_HEARTBEAT
LPN = mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED
# The lock-out as reported: a legitimate stream below 1e12 (about 116 days after 2015), one forged
# frame at 1e12. Against today's clocks the same attack just needs a larger forged timestamp.
T_LEGIT = 10**9
T_FORGED = 10**12


class _Frames:
    def __init__(self) -> None:
        self.out: list[bytes] = []

    def write(self, data: bytes) -> None:
        self.out.append(bytes(data))


def _pm_sender(key: bytes, timestamp: int, sysid: int = 1, link_id: int = 0):
    """A pymavlink endpoint signing with ``key`` from ``timestamp``."""
    buf = _Frames()
    mav = pm.MAVLink(buf, srcSystem=sysid, srcComponent=1)
    mav.signing.secret_key = key
    mav.signing.link_id = link_id
    mav.signing.timestamp = timestamp
    mav.signing.sign_outgoing = True
    return mav, buf


def _heartbeat(mav, buf) -> bytes:
    mav.heartbeat_send(mavlink.MAV_TYPE_GROUND_ROVER, mavlink.MAV_AUTOPILOT_GENERIC, 0, 0, 0)
    return buf.out[-1]


def _our_sender(cfg: SigningConfig, sysid: int = 1):
    out: list[bytes] = []
    mav = endpoint(sysid, mavlink.MAV_COMP_ID_AUTOPILOT1, out.append)
    return mav, cfg.attach(mav), out


# ------------------------------------------------------------------ (a), (b)
def test_pymavlink_locks_a_stream_out_after_one_forged_frame():
    """Documents pymavlink's behaviour (it stores the stream timestamp before it checks
    the signature); the project's receive path does not use this check."""
    rx = pm.MAVLink(None)
    rx.signing.secret_key = KEY

    def accepts(frame: bytes) -> bool:
        try:
            return bool(rx.parse_buffer(frame))
        except pm.MAVError:
            return False

    good, good_buf = _pm_sender(KEY, T_LEGIT)
    forged, forged_buf = _pm_sender(WRONG, T_FORGED)  # same sysid, compid and link_id
    assert accepts(_heartbeat(good, good_buf))
    assert not accepts(_heartbeat(forged, forged_buf))  # "Invalid signature"
    after = accepts(_heartbeat(good, good_buf))
    if after:
        pytest.xfail("this pymavlink no longer locks the stream out; the note in docs is outdated")
    assert not after  # the legitimate stream is locked out
    assert rx.signing.stream_timestamps[(0, 1, 1)] == T_FORGED


@pytest.mark.parametrize("t_legit, t_forged", [(T_LEGIT, T_FORGED), (T0, 2**48 - 1)])
def test_our_verifier_keeps_the_legitimate_stream_after_the_same_forged_frame(t_legit, t_forged):
    v = SigningConfig(KEY).verifier()
    rd = FrameReader(wanted=(HB,), verifier=v)
    good, good_buf = _pm_sender(KEY, t_legit)
    forged, forged_buf = _pm_sender(WRONG, t_forged)
    assert len(rd.feed(_heartbeat(good, good_buf), now=t_legit)) == 1
    assert rd.feed(_heartbeat(forged, forged_buf), now=t_legit) == []
    assert (v.bad_signature, rd.rejected) == (1, 1)
    assert v.streams[(1, 1, 0)] == t_legit  # the forged timestamp never reached the state
    for _ in range(3):
        assert len(rd.feed(_heartbeat(good, good_buf), now=t_legit)) == 1
    assert v.counters() == {"accepted": 4, "unsigned": 0, "bad_signature": 1, "replayed": 0, "allowed_unsigned": 0}


def test_the_same_attack_inside_one_datagram_with_the_legitimate_frames():
    v = SigningConfig(KEY).verifier()
    rd = FrameReader(wanted=(HB,), verifier=v)
    good, good_buf = _pm_sender(KEY, T0)
    forged, forged_buf = _pm_sender(WRONG, 2**48 - 1)
    data = _heartbeat(good, good_buf) + _heartbeat(forged, forged_buf) + _heartbeat(good, good_buf)
    frames = rd.feed(data, now=T0)
    assert [f.msgid for f in frames] == [HB, HB] and v.bad_signature == 1


# ----------------------------------------------------------------------- (c)
def test_unsigned_frames_are_rejected_and_counted_when_signing_is_required():
    v = SigningConfig(KEY).verifier()
    rd = FrameReader(wanted=(HB,), verifier=v)
    plain = pm.MAVLink(_Frames(), srcSystem=3, srcComponent=1)
    plain.heartbeat_send(0, 0, 0, 0, 0)
    frame = plain.file.out[-1]
    assert frame[2] == 0
    assert rd.feed(frame, now=T0) == [] and rd.feed(frame * 2, now=T0) == []
    assert (v.unsigned, v.accepted, rd.rejected, rd.frames_ok) == (3, 0, 3, 0)


def test_unsigned_frames_of_allow_listed_ids_pass():
    v = SigningConfig(KEY, allow_unsigned=frozenset({"RADIO_STATUS"})).verifier()
    plain = pm.MAVLink(_Frames(), srcSystem=3, srcComponent=68)
    plain.radio_status_send(200, 190, 90, 80, 10, 0, 0)
    plain.heartbeat_send(0, 0, 0, 0, 0)
    radio, hb = plain.file.out
    assert v.check(radio, T0) and not v.check(hb, T0)
    assert (v.allowed_unsigned, v.unsigned) == (1, 1)
    assert SigningConfig(KEY, require=False).verifier().check(hb, T0)


def test_badly_signed_frames_are_rejected():
    v = SigningConfig(KEY).verifier()
    wrong, wbuf = _pm_sender(WRONG, T0)
    assert not v.check(_heartbeat(wrong, wbuf), T0)
    good, gbuf = _pm_sender(KEY, T0)
    frame = bytearray(_heartbeat(good, gbuf))
    for pos in (-1, -6, -8, -13):  # signature bytes, timestamp, link id (the CRC does not cover them)
        bad = bytearray(frame)
        bad[pos] ^= 0x01
        rd = FrameReader(wanted=(HB,), verifier=v)
        assert rd.feed(bytes(bad), now=T0) == [] and rd.frames_bad == 0 and rd.rejected == 1
    assert v.bad_signature == 5 and v.accepted == 0
    assert v.check(bytes(frame), T0)  # the untouched frame is fine


def test_a_replayed_frame_is_rejected_the_second_time():
    v = SigningConfig(KEY).verifier()
    rd = FrameReader(wanted=(HB,), verifier=v)
    good, gbuf = _pm_sender(KEY, T0)
    first, second = _heartbeat(good, gbuf), _heartbeat(good, gbuf)
    assert len(rd.feed(first, now=T0)) == 1
    assert rd.feed(first, now=T0) == []  # same bytes again
    assert len(rd.feed(second, now=T0)) == 1
    assert rd.feed(first, now=T0) == []  # older than the stream's last
    assert (v.accepted, v.replayed) == (2, 2)


def test_old_timestamps_are_rejected():
    cfg = SigningConfig(KEY)  # window: one minute
    v = cfg.verifier()
    now = T0 + 61 * TICKS_PER_S
    old, obuf = _pm_sender(KEY, T0)
    assert not v.check(_heartbeat(old, obuf), now)  # a new stream more than a minute behind
    recent, rbuf = _pm_sender(KEY, T0 + 2 * TICKS_PER_S, sysid=2)
    assert v.check(_heartbeat(recent, rbuf), now)  # 59 s behind: accepted
    assert (v.replayed, v.accepted, v.streams) == (1, 1, {(2, 1, 0): T0 + 2 * TICKS_PER_S})


def test_streams_are_sysid_compid_link_id():
    v = SigningConfig(KEY).verifier()
    frames = [_heartbeat(*_pm_sender(KEY, T0, sysid=1, link_id=k)) for k in (0, 1, 2)]
    assert all(v.check(f, T0) for f in frames)
    assert sorted(v.streams) == [(1, 1, 0), (1, 1, 1), (1, 1, 2)]


def test_signed_sends_use_the_callers_clock_and_interoperate_with_pymavlink():
    cfg = SigningConfig(KEY, link_id=7)
    mav, signer, out = _our_sender(cfg)
    signer.at(2_000_000)  # t = 2 s
    mav.heartbeat_send(0, 0, 0, 0, 0)
    mav.heartbeat_send(0, 0, 0, 0, 0)  # same tick: strictly later timestamp
    signer.at(1_000_000)  # the clock never moves a stream backwards
    mav.heartbeat_send(0, 0, 0, 0, 0)
    ts = [int.from_bytes(f[-12:-6], "little") for f in out]
    assert ts == [SITL_EPOCH + 200_000, SITL_EPOCH + 200_001, SITL_EPOCH + 200_002]
    assert all(f[2] == 0x01 and f[-13] == 7 for f in out)
    rx = pm.MAVLink(None)
    rx.signing.secret_key = KEY
    rx.signing.timestamp = SITL_EPOCH
    assert [m.get_type() for f in out for m in rx.parse_buffer(f)] == ["HEARTBEAT"] * 3
    v = cfg.verifier()
    assert all(v.check(f, SITL_EPOCH) for f in out)


def test_keys_from_hex_or_passphrase():
    hexkey = "00112233445566778899aabbccddeeff" * 2
    assert key_from_text(hexkey) == bytes.fromhex(hexkey)
    assert key_from_text("swarm key") == KEY  # SHA-256 of the passphrase, as MAVProxy does
    for bad in ("", "   "):
        with pytest.raises(SigningError):
            key_from_text(bad)
    with pytest.raises(SigningError):
        SigningConfig(b"short")
    with pytest.raises(SigningError):
        SigningConfig(KEY, link_id=256)
    with pytest.raises(SigningError, match="NO_SUCH"):
        SigningConfig(KEY, allow_unsigned=frozenset({"NO_SUCH"}))


# ------------------------------------------------------------------ (d), (e)
def _tlog_frames(data: bytes) -> list[bytes]:
    frames, i = [], 0
    while i < len(data):
        i += 8
        n = 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
        frames.append(data[i : i + n])
        i += n
    return frames


def _lpn(mav, t_ms: int, x: float, y: float) -> None:
    mav.local_position_ned_send(t_ms, y, x, 0.0, 0.0, 0.0, 0.0)  # plane -> NED


def test_a_signed_run_converges_like_the_unsigned_one_and_shrugs_off_injected_frames(tmp_path):
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions
    from sitl.sim.scenario import load

    plain = Simulation(load("5r1i"), RunOptions(duration_s=5.0)).run()
    sim = Simulation(load("5r1i"), RunOptions(duration_s=5.0, signing="swarm key", out_dir=tmp_path))
    res = sim.run()
    assert res.E_true[-1] < 0.01 * res.E0
    assert np.abs(res.E_true - plain.E_true).max() <= 1e-3 * plain.E0
    gcs = res.signing
    assert gcs["accepted"] == res.link["all"]["received"] > 500
    assert gcs["unsigned"] == gcs["bad_signature"] == gcs["replayed"] == 0
    frames = _tlog_frames((tmp_path / "telemetry.tlog").read_bytes())
    assert len(frames) == gcs["accepted"] and all(f[2] == 0x01 for f in frames)
    assert {f[-13] for f in frames} == {1, 2, 3, 4, 5}  # each robot its own link id

    node = res.nodes[0]
    assert node.n_nbr == 4 and node.verifier.rejected == 0
    before = [node.rec[f].copy() for f in NBR_TABLE_FIELDS]
    t = int(res.duration_s * 1e6) + 10_000
    cfg = sim.signing
    # unsigned, from robot 2's sysid
    out: list[bytes] = []
    _lpn(endpoint(2, 1, out.append), 0, 2.0, 2.0)
    # signed with the wrong key, robot 3's sysid and link id, a far-future timestamp
    wrong, _, w_out = _our_sender(SigningConfig(WRONG, link_id=3), sysid=3)
    wrong.signing.timestamp = 2**48 - 1
    _lpn(wrong, 0, -2.0, 2.0)
    out += w_out
    # robot 2's own frame from earlier in the run, replayed
    replay = next(f for f in frames if f[5] == 2 and f[7] == LPN)
    out.append(replay)
    # a fresh correctly signed frame with one signature byte flipped
    m4, s4, o4 = _our_sender(cfg.for_link(4), sysid=4)
    s4.at(t)
    _lpn(m4, 0, 0.0, -2.0)
    out.append(o4[-1][:-1] + bytes([o4[-1][-1] ^ 0xFF]))
    for f in out:
        node.radio_in(t, f)
    node.radio_in(t, b"".join(out))
    after = [node.rec[f] for f in NBR_TABLE_FIELDS]
    assert len(before) > 10
    assert all(np.array_equal(a, b) for a, b in zip(before, after, strict=True))
    assert node.verifier.counters() | {"accepted": 0} == {
        "accepted": 0, "unsigned": 2, "bad_signature": 4, "replayed": 2, "allowed_unsigned": 0}  # fmt: skip
    # the signed path is live: a correctly signed fresh frame does move the table
    _lpn(m4, 0, 0.5, -1.5)
    node.radio_in(t, o4[-1])
    s = node.slot_of(4)
    assert (*node.nbr_xy[s], node.nbr_t_pos[s]) == (0.5, -1.5, t)


def test_two_signed_runs_with_one_seed_give_byte_identical_tlogs(tmp_path):
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions
    from sitl.sim.scenario import load

    kw = {"duration_s": 1.5, "noise_m": 0.01, "detect_noise_m": 0.02, "disturbance_mps": 0.1, "seed": 7,
          "signing": "swarm key"}
    tlogs = []
    for name in ("a", "b"):
        Simulation(load("5r2i"), RunOptions(out_dir=tmp_path / name, **kw)).run()
        tlogs.append((tmp_path / name / "telemetry.tlog").read_bytes())
    assert tlogs[0] == tlogs[1] and len(tlogs[0]) > 10_000
    assert all(f[2] == 0x01 for f in _tlog_frames(tlogs[0]))


# --------------------------------------------------------- scenario and CLI
SCEN = """
name = "tiny"
robots = [[-1.0, 0.0], [1.0, 0.0]]
duration_s = 0.5
[domain]
vertices = [[-2.0, -2.0], [2.0, -2.0], [2.0, 2.0], [-2.0, 2.0]]
"""


def test_the_scenario_signing_table():
    from sitl.sim.scenario import loads
    from sitl.sim.trajectories import ScenarioError

    sc = loads(SCEN + '[signing]\nkey = "swarm key"\nallow_unsigned = ["RADIO_STATUS"]\n')
    assert sc.signing.key == KEY and sc.signing.allow_unsigned == {mavlink.MAVLINK_MSG_ID_RADIO_STATUS}
    assert loads(SCEN).signing is None
    for extra, where in (
        ("[signing]\nkey = 12\n", "signing.key"),
        ('[signing]\nkey = ""\n', "signing"),
        ("[signing]\nwindow_s = 5\n", "missing required key 'key'"),
        ('[signing]\nkey = "k"\nallow_unsigned = ["NO_SUCH"]\n', "NO_SUCH"),
        ('[signing]\nkey = "k"\nallow_unsigned = "RADIO_STATUS"\n', "allow_unsigned"),
        ('[signing]\nkey = "k"\nwindow_s = -1\n', "window_s"),
        ('[signing]\nkey = "k"\nbogus = 1\n', "unknown key 'bogus'"),
    ):
        with pytest.raises(ScenarioError, match=where) as e:
            loads(SCEN + extra, "tiny.toml")
        assert "\n" not in str(e.value)


def test_the_cli_signing_key(capsys, tmp_path):
    import json

    from sitl.app.cli import main

    p = tmp_path / "tiny.toml"
    p.write_text(SCEN)
    out = tmp_path / "out"
    assert main(["run", str(p), "--signing-key", "ab" * 32, "--no-figures", "--out", str(out)]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["signing"]["accepted"] == s["link"]["all"]["received"] > 0 and s["signing"]["unsigned"] == 0
    capsys.readouterr()
    assert main(["run", str(p), "--signing-key", " ", "--no-figures", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("swarmcov: error:") and "signing" in err[0]


def test_a_signed_reader_skips_unwanted_ids_before_verifying():
    v = SigningConfig(KEY).verifier()
    rd = FrameReader(wanted=(LPN,), skip_unwanted=True, verifier=v)
    mav, signer, out = _our_sender(SigningConfig(KEY, link_id=2), sysid=2)
    signer.at(0)
    mav.heartbeat_send(0, 0, 0, 0, 0)
    _lpn(mav, 0, 1.0, 2.0)
    mav.heartbeat_send(0, 0, 0, 0, 0)
    (fr,) = rd.feed(b"".join(out), now=SITL_EPOCH)
    assert fr.msgid == LPN and rd.skipped == 2 and v.accepted == 1


def test_a_signed_scat_run_fills_centroids_through_the_verified_path():
    from sitl.sim.lockstep import Simulation
    from sitl.sim.world import RunOptions
    from sitl.sim.scenario import load

    res = Simulation(load("5r1i"), RunOptions(controller="scat", duration_s=1.0, signing="swarm key")).run()
    node = res.nodes[0]
    assert node.n_nbr == 4 and (node.nbr_t_cen[:4] > 0).all()
    assert np.isfinite(node.nbr_cen[:4, 0]).all() and node.verifier.rejected == 0
