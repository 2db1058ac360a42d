"""The flight manager as a pure block: scripted autopilot inputs in, commands and setpoints out.

A small scripted autopilot (``Script``) plays PX4 or ArduPilot at the level the block
sees: it writes what a HEARTBEAT, LOCAL_POSITION_NED, EXTENDED_SYS_STATE and
COMMAND_ACK would say into the input arrays and reacts to the block's commands.
Time is passed in (integer microseconds, 10 ms steps).
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from firmware import flight as F

DT = 10_000
PX4_POSCTL = 3 << 16
PX4_OFFBOARD = 6 << 16
PX4_TAKEOFF = (4 << 16) | (2 << 24)
PX4_LOITER = (4 << 16) | (3 << 24)
PX4_LAND = (4 << 16) | (6 << 24)
APM_STABILIZE = 0


def config(ci: np.ndarray, cf: np.ndarray, **over) -> None:
    c = dict(auto=1, end=0, ap_loss=3_000_000, pos_loss=250_000, posloss=2_000_000, gcs_loss=5_000_000,
             gcs_act=0, nbr_act=0, cover=3_000_000, retry=500_000, tries=3, preoff=500_000,
             takeoff=20_000_000)  # fmt: skip
    c.update(over)
    for k, idx in (("auto", F.CI_AUTO_START), ("end", F.CI_END_ACT), ("ap_loss", F.CI_AP_LOSS_US),
                   ("pos_loss", F.CI_POS_LOSS_US), ("posloss", F.CI_POSLOSS_US),
                   ("gcs_loss", F.CI_GCS_LOSS_US), ("gcs_act", F.CI_GCS_ACT), ("nbr_act", F.CI_NBR_ACT),
                   ("cover", F.CI_COVER_US), ("retry", F.CI_RETRY_US), ("tries", F.CI_TRIES),
                   ("preoff", F.CI_PREOFF_US), ("takeoff", F.CI_TAKEOFF_US)):  # fmt: skip
        ci[idx] = c[k]
    cf[F.CF_ALT_M] = over.get("alt", 2.0)
    cf[F.CF_RAMP_S] = over.get("ramp", 1.0)
    cf[F.CF_ALT_KP] = 1.0
    cf[F.CF_VZ_MAX] = 1.0


class Script:
    """A scripted autopilot: PX4 or ArduPilot mode logic at the block's interface."""

    def __init__(self, profile: str = "px4", airborne: bool = False, mavlink1: bool = False,
                 autopilot: int | None = None, refuse_offboard: bool = False) -> None:  # fmt: skip
        self.profile = profile
        self.armed = airborne
        self.alt = 2.0 if airborne else 0.0
        if profile == "px4":
            self.mode = PX4_OFFBOARD if airborne else PX4_POSCTL
            self.ap = F.MAV_AUTOPILOT_PX4
        else:
            self.mode = F.APM_GUIDED if airborne else APM_STABILIZE
            self.ap = F.MAV_AUTOPILOT_ARDUPILOTMEGA
        if autopilot is not None:
            self.ap = autopilot
        self.mavlink1 = mavlink1
        self.refuse_offboard = refuse_offboard
        self.silent = False  # no heartbeat at all
        self.no_position = False
        self.streams = False
        self.last_sp_t = -(10**12)
        self.sp_count = 0
        self.acks = 0
        self.cmds: list[tuple[int, int]] = []  # (t, command)
        self.ack_log: list[tuple[int, int]] = []
        self.setpoints: list[tuple[int, int, int]] = []  # (t, kind, mode when sent)
        self.n = self.e = 0.0

    def in_control(self) -> bool:
        return self.mode == (PX4_OFFBOARD if self.profile == "px4" else F.APM_GUIDED)

    def _ack(self, fi, cmd: int, result: int) -> None:
        self.acks += 1
        fi[F.FI_ACK_N] = self.acks
        fi[F.FI_ACK_CMD] = cmd
        fi[F.FI_ACK_RESULT] = result
        self.ack_log.append((cmd, result))

    def react(self, t: int, b) -> None:
        """What the autopilot does with the block's outputs of this step."""
        fi, ff, ci, cf, st, sf, oi, of = b
        if oi[F.OI_REQ_STREAMS]:
            self.streams = True
        if oi[F.OI_SP] != F.SP_NONE:
            self.setpoints.append((t, int(oi[F.OI_SP]), self.mode))
            if t - self.last_sp_t < 500_000:
                self.sp_count += 1
            else:
                self.sp_count = 1
            self.last_sp_t = t
            if self.in_control() and oi[F.OI_SP] == F.SP_VEL:
                self.n += float(of[F.OF_VN]) * DT * 1e-6
                self.e += float(of[F.OF_VE]) * DT * 1e-6
        cmd = int(oi[F.OI_CMD])
        if not cmd:
            return
        self.cmds.append((t, cmd))
        if cmd == F.CMD_ARM_DISARM:
            ok = not self.no_position and (self.profile == "px4" or self.mode == F.APM_GUIDED)
            self.armed = self.armed or ok
            self._ack(fi, cmd, 0 if ok else 4)
        elif cmd == F.CMD_NAV_TAKEOFF:
            ok = self.armed and (self.profile == "px4" or self.mode == F.APM_GUIDED)
            if ok and self.profile == "px4":
                self.mode = PX4_TAKEOFF
            self._ack(fi, cmd, 0 if ok else 4)
        elif cmd == F.CMD_DO_SET_MODE:
            want = int(of[F.OF_P1 + 1])
            if self.profile == "px4":
                ok = want == 6 and self.sp_count > 10 and not self.refuse_offboard
                if ok:
                    self.mode = PX4_OFFBOARD
            else:
                ok = True
                self.mode = want
            self._ack(fi, cmd, 0 if ok else 2)
        elif cmd == F.CMD_NAV_LAND:
            self.mode = PX4_LAND if self.profile == "px4" else F.APM_LAND
            self._ack(fi, cmd, 0)

    def physics(self, t: int, b) -> None:
        fi, ff = b[0], b[1]
        if self.profile == "px4" and self.mode == PX4_TAKEOFF:
            self.alt = min(2.0, self.alt + 1.0 * DT * 1e-6)
            if self.alt >= 2.0:
                self.mode = PX4_LOITER
        if self.profile == "ardupilot" and self.mode == F.APM_GUIDED and self.armed and self.alt < 2.0:
            if any(c == F.CMD_NAV_TAKEOFF for _, c in self.cmds):
                self.alt = min(2.0, self.alt + 1.0 * DT * 1e-6)
        if self.mode in (PX4_LAND, F.APM_LAND):
            self.alt = max(0.0, self.alt - 1.0 * DT * 1e-6)
            if self.alt == 0.0:
                self.armed = False
        # What the vehicle link carries this step.
        if self.silent:
            return
        if self.mavlink1:
            fi[F.FI_MAVLINK1] = 1
            return
        fi[F.FI_HB_T] = t
        fi[F.FI_AUTOPILOT] = self.ap
        fi[F.FI_BASE_MODE] = (F.MODE_FLAG_ARMED if self.armed else 0) | F.MODE_FLAG_CUSTOM
        fi[F.FI_CUSTOM_MODE] = self.mode
        fi[F.FI_LANDED] = F.LANDED_ON_GROUND if self.alt <= 0.05 else 2
        if (self.profile == "px4" or self.streams) and not self.no_position:
            fi[F.FI_POS_T] = t
            ff[F.FF_N], ff[F.FF_E], ff[F.FF_D] = self.n, self.e, -self.alt
            if self.streams:
                fi[F.FI_ALIGNED] = 1


class Bench:
    def __init__(self, script: Script, **cfg) -> None:
        self.b = F.new_buffers()
        F.reset(self.b[4], self.b[5])
        config(self.b[2], self.b[3], **cfg)
        self.ap = script
        self.u = np.array([0.3, -0.4], dtype=np.float32)  # the law's velocity, plane (east, north)
        self.t = 0
        self.states: list[int] = []
        self.events: list[tuple[int, int, int]] = []  # (t, event, state)

    @property
    def state(self) -> int:
        return int(self.b[4][F.ST_STATE])

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            self.ap.physics(self.t, self.b)
            s = F.flight_step(self.t, self.u, *self.b)
            oi = self.b[6]
            if oi[F.OI_EVENT]:
                self.events.append((self.t, int(oi[F.OI_EVENT]), int(s)))
            if not self.states or self.states[-1] != s:
                self.states.append(int(s))
            self.ap.react(self.t, self.b)
            self.t += DT

    def run_until(self, state: int, limit_s: float = 30.0) -> None:
        end = self.t + int(limit_s * 1e6)
        while self.state != state and self.t < end:
            self.step()
        assert self.state == state, (F.STATE_NAMES[self.state], [F.STATE_NAMES[s] for s in self.states])


def names(states: list[int]) -> list[str]:
    return [F.STATE_NAMES[s] for s in states]


def setpoints_outside_asked_mode(ap: Script, states_at: dict[int, int]) -> list:
    """Setpoints sent while the autopilot did not report the mode asked for, outside PRE_OFFBOARD."""
    bad = []
    for t, _kind, mode in ap.setpoints:
        in_mode = mode == (PX4_OFFBOARD if ap.profile == "px4" else F.APM_GUIDED)
        if not in_mode and states_at.get(t) != F.FS_PRE_OFFBOARD:
            bad.append((t, mode, states_at.get(t)))
    return bad


def full_run(profile: str) -> tuple[Bench, dict[int, int]]:
    bench = Bench(Script(profile))
    states_at = {}
    while bench.state != F.FS_LANDED and bench.t < 40_000_000:
        bench.step()
        states_at[bench.t - DT] = bench.state
    return bench, states_at


def test_px4_flies_from_the_ground_to_landing_in_order():
    # Given a PX4 autopilot disarmed on the ground and COV_AUTO_START = 1
    bench, states_at = full_run("px4")
    # Then the block goes through the whole sequence, in order, and lands
    assert names(bench.states) == ["DISCOVER", "STREAMS", "ALIGN", "READY", "ARM", "TAKEOFF",
                                   "PRE_OFFBOARD", "COVER", "LANDING", "LANDED"]  # fmt: skip
    # ...commanding arm, take-off (param7 AMSL), OFFBOARD and land, each acknowledged
    cmds = [c for _, c in bench.ap.cmds]
    assert cmds == [F.CMD_ARM_DISARM, F.CMD_NAV_TAKEOFF, F.CMD_DO_SET_MODE, F.CMD_NAV_LAND]
    assert [r for _, r in bench.ap.ack_log] == [0, 0, 0, 0]
    # ...and never a setpoint outside OFFBOARD except the pre-offboard stream
    assert setpoints_outside_asked_mode(bench.ap, states_at) == []
    assert any(states_at[t] == F.FS_PRE_OFFBOARD for t, _, _ in bench.ap.setpoints)


def test_ardupilot_switches_to_guided_before_arming_and_sends_no_setpoint_outside_guided():
    # Given an ArduPilot autopilot on the ground
    bench, states_at = full_run("ardupilot")
    # Then GUIDED comes first (ArduPilot takes off in GUIDED), no pre-offboard stream
    assert names(bench.states) == ["DISCOVER", "STREAMS", "ALIGN", "READY", "GUIDED", "ARM", "TAKEOFF",
                                   "COVER", "LANDING", "LANDED"]  # fmt: skip
    cmds = [c for _, c in bench.ap.cmds]
    assert cmds == [F.CMD_DO_SET_MODE, F.CMD_ARM_DISARM, F.CMD_NAV_TAKEOFF, F.CMD_NAV_LAND]
    assert setpoints_outside_asked_mode(bench.ap, states_at) == []
    assert bench.ap.setpoints  # it did cover


def test_the_gate_checker_sees_a_setpoint_sent_in_the_wrong_mode():
    # Given a log with one velocity setpoint sent while PX4 reported POSCTL, in COVER
    ap = Script("px4")
    ap.setpoints = [(0, F.SP_VEL, PX4_POSCTL)]
    # Then the checker of the two tests above reports it
    assert setpoints_outside_asked_mode(ap, {0: F.FS_COVER}) == [(0, PX4_POSCTL, F.FS_COVER)]


def test_takeoff_asks_px4_for_an_amsl_altitude_and_ardupilot_for_a_relative_one():
    for profile, amsl in (("px4", 488.0), ("ardupilot", 0.0)):
        # Given home at 488 m AMSL
        bench = Bench(Script(profile))
        bench.b[1][F.FF_HOME_AMSL] = 488.0
        bench.run_until(F.FS_TAKEOFF)
        bench.step()
        # Then NAV_TAKEOFF's param7 is home + COV_ALT_M on PX4, COV_ALT_M on ArduPilot
        assert bench.ap.cmds[-1][1] == F.CMD_NAV_TAKEOFF
        assert float(bench.b[7][F.OF_P1 + 6]) == pytest.approx(amsl + 2.0)


def test_without_auto_start_it_waits_for_a_start_command():
    # Given COV_AUTO_START = 0 (the default on real vehicles)
    bench = Bench(Script("px4"), auto=0)
    bench.run_until(F.FS_READY)
    # When 20 s pass without a start command, Then it stays READY and commands nothing
    bench.step(2000)
    assert bench.state == F.FS_READY and bench.ap.cmds == [] and bench.ap.setpoints == []
    # When a start command arrives, Then it arms
    bench.b[0][F.FI_START_N] += 1
    bench.step()
    assert bench.state == F.FS_ARM
    bench.step()
    assert bench.ap.cmds[-1][1] == F.CMD_ARM_DISARM


def test_covering_ramps_the_speed_and_holds_altitude_with_vz():
    # Given a PX4 vehicle that has just entered COVER, law velocity (0.3 E, -0.4 N), ramp 1 s
    bench = Bench(Script("px4"))
    bench.run_until(F.FS_COVER)
    of = bench.b[7]
    bench.step()
    first = (float(of[F.OF_VN]), float(of[F.OF_VE]))
    bench.step(150)
    full = (float(of[F.OF_VN]), float(of[F.OF_VE]))
    # Then the first setpoint is a small fraction of the law's, and after the ramp it is the law's
    assert abs(first[0]) < 0.05 and abs(first[1]) < 0.05
    assert full == pytest.approx((-0.4, 0.3), abs=1e-6)
    # ...and vz pulls the vehicle back to COV_ALT_M when it is low
    bench.ap.alt = 1.5
    bench.step(2)
    assert float(of[F.OF_VD]) == pytest.approx(-0.5, abs=1e-6)  # NED: up is negative


def test_mavlink1_or_unknown_autopilot_is_reported_once_and_never_flies():
    for script, event in ((Script("px4", mavlink1=True), F.EV_MAVLINK1),
                          (Script("px4", autopilot=8), F.EV_UNKNOWN_AP)):  # fmt: skip
        # Given an autopilot that speaks MAVLink 1, or one that is neither PX4 nor ArduPilot
        bench = Bench(script)
        bench.step(3000)
        # Then the block is UNSUPPORTED, reported once, and sends nothing at all
        assert bench.state == F.FS_UNSUPPORTED
        assert [e for _, e, _ in bench.events] == [F.EV_BOOT, event]
        assert bench.ap.cmds == [] and bench.ap.setpoints == [] and not bench.ap.streams


def test_autopilot_heartbeat_loss_stops_all_commanding():
    # Given a PX4 vehicle covering
    bench = Bench(Script("px4"), cover=0)
    bench.run_until(F.FS_COVER)
    # When its heartbeat (and everything else) stops
    bench.ap.silent = True
    t_lost = bench.t
    bench.run_until(F.FS_AP_LOST, 5.0)
    # Then after COV_AP_LOSS_MS the block reports AP_LOST and sends nothing more
    assert 3_000_000 <= bench.t - t_lost <= 3_000_000 + 2 * DT
    n_sp, n_cmd = len(bench.ap.setpoints), len(bench.ap.cmds)
    bench.step(500)
    assert bench.state == F.FS_AP_LOST
    assert len(bench.ap.setpoints) == n_sp and len(bench.ap.cmds) == n_cmd
    # When the heartbeat comes back, Then it discovers again and waits for a start (no auto re-engage)
    bench.ap.silent = False
    bench.ap.mode = PX4_LOITER  # PX4 left OFFBOARD when the setpoints stopped
    bench.run_until(F.FS_READY, 2.0)
    bench.step(300)
    assert bench.state == F.FS_READY


def test_position_loss_holds_the_last_good_position_then_lands():
    # Given a PX4 vehicle covering
    bench = Bench(Script("px4"), cover=0)
    bench.run_until(F.FS_COVER)
    bench.step(50)
    last = (bench.ap.n, bench.ap.e)
    # When the position stream stops
    bench.ap.no_position = True
    bench.run_until(F.FS_POS_LOST, 1.0)
    of = bench.b[7]
    # Then it streams a position setpoint at the last good position (never zero velocity)...
    bench.step()
    assert bench.b[6][F.OI_SP] == F.SP_POS
    assert (float(of[F.OF_PN]), float(of[F.OF_PE])) == pytest.approx(last, abs=0.02)
    assert float(of[F.OF_PD]) == pytest.approx(-2.0)
    # ...and after COV_POSLOSS_MS (2 s) it lands
    t0 = bench.t
    bench.run_until(F.FS_LANDING, 3.0)
    assert bench.t - t0 == pytest.approx(2_000_000, abs=3 * DT)
    bench.step()
    assert bench.ap.cmds[-1][1] == F.CMD_NAV_LAND and bench.b[6][F.OI_SP] == F.SP_NONE


def test_position_back_before_the_timeout_resumes_covering():
    bench = Bench(Script("px4"), cover=0)
    bench.run_until(F.FS_COVER)
    bench.ap.no_position = True
    bench.run_until(F.FS_POS_LOST, 1.0)
    bench.step(50)
    # When the position returns within COV_POSLOSS_MS, Then it covers again
    bench.ap.no_position = False
    bench.step(2)
    assert bench.state == F.FS_COVER


def test_pilot_takeover_stops_commanding_at_once_and_never_fights():
    for profile, other in (("px4", PX4_POSCTL), ("ardupilot", 5)):  # POSCTL / LOITER
        # Given a vehicle covering
        bench = Bench(Script(profile), cover=0)
        bench.run_until(F.FS_COVER)
        bench.step(10)
        n_cmd = len(bench.ap.cmds)
        # When a pilot switches the mode
        bench.ap.mode = other
        bench.step()
        # Then the same step is TAKEN_OVER with no setpoint, and nothing more is sent
        assert bench.state == F.FS_TAKEN_OVER and bench.b[6][F.OI_SP] == F.SP_NONE
        n_sp = len(bench.ap.setpoints)
        bench.step(1000)
        assert len(bench.ap.setpoints) == n_sp and len(bench.ap.cmds) == n_cmd
        assert bench.ap.mode == other
        # When the ground station sends a start command, Then it re-engages
        bench.b[0][F.FI_START_N] += 1
        bench.step()
        assert bench.state in (F.FS_PRE_OFFBOARD, F.FS_GUIDED)


def test_setpoint_loss_seen_by_px4_is_a_mode_change_the_block_does_not_fight():
    # Given PX4 in OFFBOARD, When PX4's offboard-loss failsafe switches it to AUTO.LOITER
    bench = Bench(Script("px4"), cover=0)
    bench.run_until(F.FS_COVER)
    bench.ap.mode = PX4_LOITER
    bench.step()
    # Then the block stops and reports TAKEN_OVER
    assert bench.state == F.FS_TAKEN_OVER
    assert bench.events[-1][1] == F.EV_TAKEN_OVER


def test_refused_offboard_is_retried_then_the_vehicle_lands():
    # Given PX4 that refuses every OFFBOARD switch
    bench = Bench(Script("px4", refuse_offboard=True))
    bench.run_until(F.FS_PRE_OFFBOARD)
    bench.run_until(F.FS_LANDING, 5.0)
    # Then OFFBOARD was asked COV_CMD_TRIES (3) times, each refused, then a landing
    modes = [c for _, c in bench.ap.cmds if c == F.CMD_DO_SET_MODE]
    assert len(modes) == 3
    assert [r for c, r in bench.ap.ack_log if c == F.CMD_DO_SET_MODE] == [2, 2, 2]
    assert F.EV_REFUSED in [e for _, e, _ in bench.events]
    bench.run_until(F.FS_LANDED, 10.0)


def test_an_airborne_start_goes_straight_to_covering_once_aligned():
    for profile in ("px4", "ardupilot"):
        # Given a vehicle already armed, at altitude, in OFFBOARD / GUIDED
        bench = Bench(Script(profile, airborne=True), auto=0)
        bench.run_until(F.FS_COVER, 1.0)
        # Then it covers without arming, taking off or a start command
        assert names(bench.states) == ["DISCOVER", "STREAMS", "ALIGN", "COVER"]
        assert bench.ap.cmds == []
        assert bench.t <= 100_000


def test_no_neighbour_holds_and_a_neighbour_resumes():
    bench = Bench(Script("px4"), cover=0, nbr_act=1)
    bench.b[0][F.FI_NBR] = 3
    bench.run_until(F.FS_COVER)
    # When the cell has no neighbour, Then it holds its position
    bench.b[0][F.FI_NBR] = 0
    bench.step()
    assert bench.state == F.FS_HOLD and bench.b[6][F.OI_SP] == F.SP_POS
    bench.b[0][F.FI_NBR] = 2
    bench.step()
    assert bench.state == F.FS_COVER


def test_ground_station_loss_lands_when_told_to():
    bench = Bench(Script("px4"), cover=0, gcs_act=2, gcs_loss=1_000_000)
    bench.b[0][F.FI_GCS_T] = 0
    bench.run_until(F.FS_COVER)
    # Given a ground station last heard at t = 0 and COV_GCS_ACT = 2 (land): it lands
    bench.run_until(F.FS_LANDING, 2.0)
    assert bench.events[-1][1] == F.EV_GCS_LOST


def test_a_land_command_lands_and_rtl_is_a_parameter():
    for end, cmd in ((0, F.CMD_NAV_LAND), (1, F.CMD_NAV_RTL)):
        bench = Bench(Script("px4"), end=end)
        bench.run_until(F.FS_LANDING)  # end of the covering time (3 s)
        bench.step()
        assert bench.ap.cmds[-1][1] == cmd
    bench = Bench(Script("px4"), cover=0)
    bench.run_until(F.FS_COVER)
    bench.b[0][F.FI_LAND_N] += 1
    bench.step()
    assert bench.state == F.FS_LANDING and bench.events[-1][1] == F.EV_LAND_CMD


def test_same_inputs_give_the_same_outputs():
    a, _ = full_run("px4")
    b, _ = full_run("px4")
    assert a.ap.setpoints == b.ap.setpoints and a.ap.cmds == b.ap.cmds and a.events == b.events


@pytest.mark.skipif(os.environ.get("NUMBA_DISABLE_JIT") == "1", reason="needs compiled kernels")
def test_the_flight_step_has_no_float64():
    from tests.firmware.test_properties import float64_leaks

    full_run("px4")
    assert F.flight_step.signatures
    assert float64_leaks(F.flight_step) == []


def test_no_autopilot_at_all_is_said_once_and_it_keeps_listening():
    # Given nothing on the vehicle link (e.g. a MAVLink 1 autopilot behind a MAVLink 2 serial framer)
    ap = Script("px4")
    ap.silent = True
    bench = Bench(ap)
    bench.step(1000)
    # Then one EV_NO_AP after COV_AP_LOSS_MS, still DISCOVER, nothing sent
    assert [e for _, e, _ in bench.events] == [F.EV_BOOT, F.EV_NO_AP]
    assert 3_000_000 < bench.events[-1][0] <= 3_000_000 + 2 * DT
    assert bench.state == F.FS_DISCOVER and bench.ap.cmds == [] and bench.ap.setpoints == []
    # When the autopilot appears, Then it is found as usual
    ap.silent = False
    bench.step(1)
    assert bench.state == F.FS_STREAMS
