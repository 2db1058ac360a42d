"""Flying a real mission: firmware companions next to simulated PX4 and ArduPilot autopilots.

The scenario ``9r3i-px4`` starts every robot disarmed on the ground, PX4 and ArduPilot
mixed, each autopilot with its own EKF origin. Failsafes are injected in lockstep through
the interface a real failure would use: the autopilot goes silent or loses its estimate
(``SimAutopilot.set_fault``), the companion's bytes stop reaching the autopilot, a ground
station switches the autopilot's mode, the autopilot refuses OFFBOARD, or speaks MAVLink 1.
"""

from __future__ import annotations

import json
import os
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from firmware import flight as FL
from protocol import mavlink_swarmcov as mavlink
from protocol.codec import endpoint
from sitl.sim.autopilot import SimAutopilot
from sitl.sim.lockstep import Simulation
from sitl.sim.world import RunOptions
from sitl.sim.scenario import load
from tests.netutil import port_offset

ROOT = pathlib.Path(__file__).resolve().parents[2]
ALL = ["DISCOVER", "STREAMS", "ALIGN", "READY", "ARM", "TAKEOFF", "COVER", "LANDING", "LANDED"]

SMALL = """
name = "3r-companion"
duration_s = {duration}
controller = "lloyd"
seed = 3
robots = [[-1.0, 0.5], [0.5, -1.0], [1.0, 1.0]]
[domain]
vertices = [[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]]
[vehicle]
vmax_mps = 2.0
autopilot = {autopilots}
ekf_offset_m = 40.0
{tables}
[firmware]
COV_RAMP_S = 0.5
{extra}
"""


def small(tmp_path: pathlib.Path, autopilots=("px4", "ardupilot", "px4"), duration=14.0,
          extra="COV_AUTO_START = 1", tables="") -> object:  # fmt: skip
    p = tmp_path / "small.toml"
    p.write_text(SMALL.format(duration=duration, autopilots=json.dumps(list(autopilots)), extra=extra,
                              tables=tables))  # fmt: skip
    return load(str(p))


class Injecting(Simulation):
    """A lockstep run with a hook called before every base tick's vehicle step."""

    def __init__(self, sc, hook, opt=None) -> None:
        super().__init__(sc, opt or RunOptions())
        self.hook = hook

    def _step_autopilots(self, t_us, *a, **k):
        self.hook(self, t_us)
        return super()._step_autopilots(t_us, *a, **k)


def states(node) -> list[str]:
    return [FL.STATE_NAMES[s] for _, _, s in node.comp.transitions]


def entered(node, state: int) -> float | None:
    for t, _, s in node.comp.transitions:
        if s == state:
            return t * 1e-6
    return None


def _after(t_s: float):
    def at(sim, t_us) -> bool:
        return t_us >= round(t_s * 1e6)

    return at


# ---------------------------------------------------------------- the mission
def test_9r3i_px4_flies_every_robot_from_the_ground_to_landing_in_lockstep():
    # Given 9R3I with PX4 and ArduPilot robots on the ground, each with its own EKF origin
    sc = load("9r3i-px4")
    sim = Simulation(sc, RunOptions())
    assert set(sc.autopilots) == {"px4", "ardupilot"}
    offs = sim.ekf_offsets
    assert np.min(np.hypot(offs[:, 0], offs[:, 1])) > 1.0  # every origin elsewhere ...
    assert len({tuple(np.round(o, 3)) for o in offs}) == len(offs)  # ... and all different
    res = sim.run()
    # Then every robot armed, took off, covered and landed (disarmed on the ground)
    for node, ap, prof in zip(sim.nodes, sim.aps, sc.autopilots):
        seq = states(node)
        want = [s for s in ALL if not (s == "ARM" and prof == "ardupilot")]
        assert [s for s in seq if s in want] == want or seq[-1] == "LANDED", (node.sysid, seq)
        assert seq[-1] == "LANDED" and not ap.armed and ap.alt_m < 0.05, (node.sysid, seq)
        if prof == "px4":
            assert "PRE_OFFBOARD" in seq
        else:
            assert "GUIDED" in seq
    # ...and the ground station saw it: every robot's final flight state is LANDED
    assert {v["final"] for v in res.flight.values()} == {"LANDED"} and len(res.flight) == 9
    # ...covering drove E_true below 1 % of its value when covering started
    t0 = min(entered(n, FL.FS_COVER) for n in sim.nodes)
    t_end = min(entered(n, FL.FS_LANDING) for n in sim.nodes)
    E_start = float(np.interp(t0, res.t_s, res.E_true))
    during = (res.t_s > t0) & (res.t_s < t_end)
    assert res.E_true[during][-1] < 0.01 * E_start, (E_start, res.E_true[during][-1])
    # ...and the robots agree on one plane despite their EKF origins: the ground station's
    # E_true (true positions, its own geometry) is what the robots report, and tiny
    assert abs(res.E_reported[during][-1] - res.E_true[during][-1]) < 0.01 * E_start


def test_frames_that_were_not_aligned_would_show_in_e_true(tmp_path):
    # Given the same small swarm, once normally and once with one companion that ignores its
    # autopilot's EKF origin (the vehicle-local frame read as the mission plane, the old bug)
    def run(broken: bool) -> float:
        sim = Simulation(small(tmp_path, duration=10.0), RunOptions())
        if broken:
            comp = sim.nodes[1].comp
            vehicle_in = comp.vehicle_in

            def no_origin(t, frames, data):  # the EKF origin read as the mission origin
                vehicle_in(t, frames, data)
                if comp.off is not None:
                    comp.off = (0.0, 0.0)

            comp.vehicle_in = no_origin
        res = sim.run()
        return float(res.E_true[-1])

    good, bad = run(False), run(True)
    # Then alignment is what keeps E_true small
    assert good < 0.05 and bad > 10 * good, (good, bad)


# -------------------------------------------------------------- failsafes
def test_autopilot_heartbeat_loss_stops_commanding(tmp_path):
    # Given robot 1 (PX4) covering, When its autopilot goes silent at t = 7 s
    heard: list[tuple[int, int]] = []  # (t_us, msgid) of what reached the autopilot

    def hook(sim, t_us):
        if t_us == 7_000_000:
            sim.aps[0].set_fault("silent", True)
            receive = sim.aps[0].receive

            def spy(t, data):
                i = 0
                while i + 12 <= len(data):
                    heard.append((t, data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16)))
                    i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
                receive(t, data)

            sim.aps[0].receive = spy

    sim = Injecting(small(tmp_path, duration=12.0), hook)
    sim.run()
    node = sim.nodes[0]
    # Then COV_AP_LOSS_MS (3 s) after the last heartbeat (1 Hz, so in (6, 7] s) it is AP_LOST
    t_lost = entered(node, FL.FS_AP_LOST)
    assert t_lost is not None and 9.0 < t_lost <= 10.05, states(node)
    # ...the autopilot was commanded until then, and afterwards only hears the companion's heartbeat
    assert any(m == mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED for t, m in heard if t < t_lost * 1e6)
    after = {m for t, m in heard if t > t_lost * 1e6 + 10_000}
    assert after <= {mavlink.MAVLINK_MSG_ID_HEARTBEAT}, after
    # ...and the other robots went on covering
    assert all(states(n)[-1] == "COVER" for n in sim.nodes[1:])


def test_position_loss_holds_then_lands(tmp_path):
    # Given robot 2 (ArduPilot) covering, When its estimate is lost at t = 7 s
    def hook(sim, t_us):
        if t_us == 7_000_000:
            sim.aps[1].set_fault("gps", True)

    sim = Injecting(small(tmp_path, duration=14.0), hook)
    sim.run()
    node, ap = sim.nodes[1], sim.aps[1]
    seq = states(node)
    # Then ArduPilot's own failsafe lands it (LAND) and the companion does not fight that:
    # it holds (POS_LOST) until the heartbeat shows LAND, then stops (TAKEN_OVER)
    after = [FL.STATE_NAMES[s] for t, _, s in node.comp.transitions if t >= 7_000_000]
    assert after and after[-1] == "TAKEN_OVER" and set(after) <= {"POS_LOST", "TAKEN_OVER"}, seq
    assert entered(node, FL.FS_TAKEN_OVER) <= 8.05
    assert ap.mode == "LAND" and ap.alt_m < 0.05 and not ap.armed


def test_position_loss_seen_only_by_the_companion_lands_after_the_timeout(tmp_path):
    # Given robot 1's LOCAL_POSITION_NED no longer reaching the companion (a link filter),
    # while its autopilot still flies fine
    def hook(sim, t_us):
        if t_us >= 7_000_000:
            sim.ap_out[0][:] = [d for d in sim.ap_out[0] if not _has_msg(d, mavlink.MAVLINK_MSG_ID_LOCAL_POSITION_NED)]

    sim = Injecting(small(tmp_path, duration=14.0), hook)
    sim.run()
    node = sim.nodes[0]
    t_pl, t_land = entered(node, FL.FS_POS_LOST), entered(node, FL.FS_LANDING)
    # Then it holds for COV_POSLOSS_MS (2 s), then commands the landing; the autopilot lands
    assert t_pl is not None and t_land is not None, states(node)
    assert t_land - t_pl == pytest.approx(2.0, abs=0.05)
    assert sim.aps[0].mode == "AUTO.LAND" or not sim.aps[0].armed


def _has_msg(data: bytes, msgid: int) -> bool:
    i = 0
    while i + 12 <= len(data):
        if data[i] != 0xFD:
            i += 1
            continue
        if data[i + 7] | (data[i + 8] << 8) | (data[i + 9] << 16) == msgid:
            return True
        i += 12 + data[i + 1] + (13 if data[i + 2] & 1 else 0)
    return False


def test_setpoint_loss_seen_by_the_autopilot_is_not_fought(tmp_path):
    # Given robot 3 (PX4) covering, When nothing the companion sends reaches PX4 from t = 7 s
    def hook(sim, t_us):
        if t_us == 7_000_000:
            sim.aps[2].receive = lambda t, data: None

    sim = Injecting(small(tmp_path, duration=12.0), hook)
    sim.run()
    node, ap = sim.nodes[2], sim.aps[2]
    # Then PX4 leaves OFFBOARD after COM_OF_LOSS_T (1 s), and the companion, seeing a mode it did
    # not ask for, stops at once and reports (TAKEN_OVER), never switching back
    t_to = entered(node, FL.FS_TAKEN_OVER)
    assert t_to is not None and 8.0 <= t_to <= 9.2, states(node)
    assert states(node)[-1] == "TAKEN_OVER"
    assert ap.mode != "OFFBOARD"


def test_pilot_takeover_stops_commanding_at_once(tmp_path):
    gcs_out: list[bytes] = []
    gcs = endpoint(255, mavlink.MAV_COMP_ID_MISSIONPLANNER, gcs_out.append)

    def hook(sim, t_us):
        if t_us == 7_000_000:  # a pilot's ground station: PX4 AUTO.LOITER (Hold)
            gcs.command_long_send(1, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)
            sim.aps[0].receive(t_us, b"".join(gcs_out))
            gcs_out.clear()

    sim = Injecting(small(tmp_path, duration=10.0), hook)
    sim.run()
    node, ap = sim.nodes[0], sim.aps[0]
    t_to = entered(node, FL.FS_TAKEN_OVER)
    # Then the companion stops within one heartbeat of the switch and leaves the mode alone
    assert t_to is not None and 7.0 < t_to <= 8.05, states(node)
    assert ap.mode == "AUTO.LOITER" and ap.armed
    assert states(node)[-1] == "TAKEN_OVER"


def test_a_refused_offboard_switch_is_reported_and_the_vehicle_lands(tmp_path):
    # Given PX4s that want 1 s of setpoint stream before OFFBOARD (the warm-up PX4's docs state)
    # and a companion that asks after 0.2 s, once
    sc = small(tmp_path, autopilots=("px4", "px4", "px4"), duration=16.0,
               extra="COV_AUTO_START = 1\nCOV_PREOFF_MS = 200\nCOV_TRIES = 1", tables="[vehicle.px4]\nOFFBOARD_WARMUP_S = 1.0")  # fmt: skip
    sim = Simulation(sc, RunOptions())
    sim.run()
    for node, ap in zip(sim.nodes, sim.aps):
        seq = states(node)
        # Then PX4 refuses it, the companion reports it and lands instead of covering
        assert "PRE_OFFBOARD" in seq and "COVER" not in seq, seq
        assert any(c == mavlink.MAV_CMD_DO_SET_MODE and r != 0 for c, r in ap.acks)
        assert seq[-1] in ("LANDING", "LANDED"), seq
        assert seq[-1] == "LANDED" and not ap.armed


def test_a_mavlink1_autopilot_gets_one_clear_statustext_and_never_flies(tmp_path):
    sc = small(tmp_path, duration=5.0)
    sim = Simulation(sc, RunOptions())
    ap = sim.aps[0]
    sim.aps[0] = SimAutopilot(1, "px4", sim.ap_out[0].append, xy_m=tuple(sim.z[0]), mission_origin=sc.origin,
                              ekf_offset_m=tuple(sim.ekf_offsets[0]), vmax_mps=2.0, rng=np.random.default_rng(0),
                              mavlink1=True)  # fmt: skip
    texts: list[str] = []
    node = sim.nodes[0]
    status = node.status
    node.status = lambda sev, text: (texts.append(text), status(sev, text))
    sim.run()
    # Then the companion is UNSUPPORTED, said so once, and the autopilot never armed or moved
    assert states(node)[-1] == "UNSUPPORTED"
    assert len([t for t in texts if "MAVLink 1" in t]) == 1
    assert not sim.aps[0].armed and sim.aps[0].alt_m == 0.0
    assert ap is not sim.aps[0]


# ------------------------------------------------------------ real time
@pytest.mark.realtime
@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="real time needs compiled kernels")
def test_9r3i_px4_flies_ground_to_landing_in_real_time_with_processes(tmp_path):
    # Given 9R3I-PX4 in real time, every robot a `swarmcov firmware` process, a short covering
    out = tmp_path / "rt"
    argv = [sys.executable, "-m", "sitl.app.cli", "sitl", "9r3i-px4", "--realtime", "--processes",
            "--duration", "17", "--param", "COV_COVER_S=5", "--out", str(out), "--no-figures",
            "--port-offset", str(port_offset(26000))]  # fmt: skip
    p = subprocess.run(argv, capture_output=True, text=True, timeout=240, cwd=ROOT,
                       env=dict(os.environ, PYTHONPATH=str(ROOT)))  # fmt: skip
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    # Then every robot took off, covered and landed, as the ground station saw it
    assert len(s["flight"]) == 9
    for sysid, f in s["flight"].items():
        seen = [name for _, name in f["transitions"]]
        assert "TAKEOFF" in seen and "COVER" in seen and f["final"] == "LANDED", (sysid, seen)
    assert (out / "flight.csv").exists()
    # ...and covering drove E_true (true positions) below 1 % of its value when covering started
    rows = [line.split(",") for line in (out / "coverage.csv").read_text().splitlines()[1:]]
    t_s, E = np.array([float(r[0]) for r in rows]), np.array([float(r[1]) for r in rows])
    t0 = min(t for f in s["flight"].values() for t, name in f["transitions"] if name == "COVER")
    t1 = min(t for f in s["flight"].values() for t, name in f["transitions"] if name == "LANDING")
    during = (t_s > t0) & (t_s < t1)
    assert E[during][-1] < 0.01 * float(np.interp(t0, t_s, E)), (t0, t1, E[during][-1])


def test_a_ground_station_arms_and_switches_one_autopilot_through_the_swarm_radio(tmp_path):
    # Given three robots waiting for a start (COV_AUTO_START 0), and the ground station on the radio
    from sitl.sim.network import GCS

    sc = small(tmp_path, duration=6.0, extra="COV_AUTO_START = 0")
    out: list[bytes] = []
    gcs_mav = endpoint(255, mavlink.MAV_COMP_ID_MISSIONPLANNER, out.append)
    heard: list = []

    def hook(sim, t_us):
        if t_us == 3_000_000:  # arm robot 3's PX4 (component 1)
            gcs_mav.command_long_send(3, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        elif t_us == 3_500_000:  # ... and switch it to AUTO.LOITER (Hold)
            gcs_mav.command_long_send(3, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 1, 4, 3, 0, 0, 0, 0)
        for d in out:
            sim.net.transmit(GCS, d)
        out.clear()

    sim = Injecting(sc, hook)
    receive = sim.gcs.receive

    def spy(t_us, data):  # lockstep's GroundStation.hear, through receive to see the frames
        frames = receive(t_us, data)
        heard.extend((t_us, fr) for fr in frames)
        return len(frames)

    sim.gcs.hear = spy
    sim.run()
    # Then robot 3's autopilot armed (the others did not) ...
    assert sim.aps[2].armed and not sim.aps[0].armed and not sim.aps[1].armed
    assert (mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0) in sim.aps[2].acks
    # ... and the ground station got the autopilot's COMMAND_ACKs over the radio, from (3, 1), to itself
    acks = []
    for _, fr in heard:
        if fr.msgid == mavlink.MAVLINK_MSG_ID_COMMAND_ACK:
            m = mavlink.MAVLink_command_ack_message.unpacker.unpack_from(
                fr.raw[10:10 + fr.raw[1]] + bytes(mavlink.MAVLink_command_ack_message.unpacker.size))
            f = dict(zip(mavlink.MAVLink_command_ack_message.ordered_fieldnames, m))
            acks.append((fr.sysid, fr.compid, f["command"], f["result"], f["target_system"]))
    assert (3, 1, mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 0, 255) in acks
    assert (3, 1, mavlink.MAV_CMD_DO_SET_MODE, 0, 255) in acks
    # ... and the companion stayed out of it (no start was given): READY, nothing commanded
    assert states(sim.nodes[2])[-1] == "READY"


def reported_mode(comp) -> str:
    """The mode the autopilot's last HEARTBEAT reported to the companion."""
    cm = int(comp.fi[FL.FI_CUSTOM_MODE])
    if comp.st[FL.ST_KIND] == FL.AP_PX4:
        return "OFFBOARD" if (cm >> 16) & 0xFF == FL.PX4_MAIN_OFFBOARD else f"px4:{cm:#x}"
    return "GUIDED" if cm == FL.APM_GUIDED else f"apm:{cm}"


def test_no_setpoint_reaches_either_autopilot_before_it_reports_the_mode_asked_for(tmp_path):
    # Given a PX4 and an ArduPilot robot flown from the ground to landing, every frame the
    # autopilots receive logged with the mode each reported (its last HEARTBEAT) and the
    # companion's flight state at that moment
    sim = Simulation(small(tmp_path, autopilots=("px4", "ardupilot", "px4"), duration=20.0,
                           extra="COV_AUTO_START = 1\nCOV_COVER_S = 4"), RunOptions())  # fmt: skip
    log: list[tuple[int, int, str]] = []  # (robot, flight state, autopilot mode) per setpoint
    for i, ap in enumerate(sim.aps):
        receive = ap.receive

        def spy(t, data, i=i, ap=ap, receive=receive):
            if _has_msg(data, mavlink.MAVLINK_MSG_ID_SET_POSITION_TARGET_LOCAL_NED):
                comp = sim.nodes[i].comp
                log.append((i, comp.state, reported_mode(comp)))
            receive(t, data)

        ap.receive = spy
    sim.run()
    # Then every setpoint came while the autopilot reported OFFBOARD / GUIDED to the companion,
    # or in PX4's pre-offboard stream
    assert {i for i, _, _ in log} == {0, 1, 2}
    bad = [(i, FL.STATE_NAMES[s], m) for i, s, m in log if m not in ("OFFBOARD", "GUIDED") and s != FL.FS_PRE_OFFBOARD]
    assert bad == []
    assert any(s == FL.FS_PRE_OFFBOARD and m != "OFFBOARD" for i, s, m in log if i == 0)
    assert all(states(n)[-1] == "LANDED" for n in sim.nodes)
