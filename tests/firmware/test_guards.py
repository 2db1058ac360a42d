"""Never crash, never emit garbage: guards of the filters and laws, property-tested."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from firmware import control as C
from firmware.node import FirmwareNode, Mission
from firmware.params import PARAMS, REAL, param_index
from firmware.state import LAW_STATE_FIELDS
from firmware.tracker import track_detections
from tests.firmware.test_properties import I3, R9, SQUARE

F32 = np.float32
ROBOT = 3


def _node(controller: int, params: dict[str, float], out=None) -> FirmwareNode:
    p = dict(params)
    p["CTL_MODE"] = controller
    return FirmwareNode(ROBOT + 1, Mission(SQUARE), out or (lambda b: None), p)


def _uneven_times_us(seconds: float) -> list[int]:
    """The issue's detection pattern: pairs 10 ms apart, one pair per second."""
    out = []
    for s in range(int(seconds)):
        out += [s * 1_000_000, s * 1_000_000 + 10_000]
    return out


def _run(node: FirmwareNode, ticks: int, detect_at: set[int], det_xy) -> list[tuple[float, float]]:
    sps = []
    for k in range(ticks):
        t = k * node.period_us
        for j, (x, y) in enumerate(R9):
            if j != ROBOT:
                node.hear_position(t, j + 1, float(x), float(y))
                node.hear_centroid(t, j + 1, float(x), float(y))
        node.set_position(t, float(R9[ROBOT, 0]), float(R9[ROBOT, 1]))
        if t in detect_at:
            node.set_detections(t, det_xy(t))
        node.tick(t)
        sps.append(tuple(node.setpoint.tolist()))
    return sps


def test_scat_with_uneven_detections_never_emits_a_non_finite_setpoint():
    # Given SCAT, TRK_BETA = 0.5 and a moving intruder detected at 0, 10 ms, 1.00 s, 1.01 s, ...
    # (before the guard this diverged to NaN after about 19 s and tick() raised)
    sent: list[bytes] = []
    node = _node(C.MODE_SCAT, {"TRK_BETA": 0.5}, sent.append)
    times = set(_uneven_times_us(30))
    sps = _run(node, 3000, times, lambda t: (I3 + np.array([0.3, 0.0]) * (t * 1e-6) % 1.0).astype(F32))
    # Then every setpoint is finite and within the speed limit, and the tracker stays bounded
    vmax = node.params.get("CTL_VMAX")
    assert all(math.isfinite(a) and math.isfinite(b) and math.hypot(a, b) <= vmax * (1 + 1e-6) for a, b in sps)
    assert np.all(np.isfinite(node.trk_v)) and np.all(np.abs(node.trk_v) < 100)
    assert len(sent) > 100


def test_the_tracker_gain_is_bounded_when_a_short_interval_follows_a_long_one():
    # Given one track fed a static target with noise at the uneven pattern
    tx, tv = np.zeros((1, 2), F32), np.zeros((1, 2), F32)
    tt, tdt = np.full(1, -(2**62), dtype=np.int64), np.zeros(1, F32)
    intr, iv = np.zeros((1, 2), F32), np.zeros((1, 2), F32)
    rng = np.random.default_rng(0)
    peak, resets = 0.0, 0
    for t in _uneven_times_us(60):
        det = rng.normal(0.0, 0.05, (1, 2)).astype(F32)
        resets += track_detections(t, det, 1, F32(1e5), F32(0.05), F32(0.05), tx, tv, tt, tdt, intr, iv)[2]
        peak = max(peak, float(np.abs(tv).max()))
    # Then the velocity estimate of a static target stays small: no divergence, no reset
    # needed (beta / dt alone reaches ~100 m/s here and is reset 8 times)
    assert peak < 1.0 and resets == 0


def test_a_non_finite_law_output_is_zeroed_counted_and_flagged():
    # Given a RAFC node whose adaptive state has been poisoned with NaN
    node = _node(C.MODE_RAFC, {})
    _run(node, 5, set(), lambda t: I3)
    for f in LAW_STATE_FIELDS:
        node.ctl[f] = np.nan
    node.tick(5 * node.period_us)
    # Then the command is zero, the weights restart from zero, the reset is counted and flagged
    assert node.setpoint.tolist() == [0.0, 0.0]
    assert np.all(node.ctl["theta_f"] == 0.0) and np.all(node.ctl["theta_g"] == 0.0)
    assert node.guard_resets == 1 and node.flags & C.FLAG_GUARD_RESET
    # ... the law recovers (a non-zero command again), the flag stays up for a second, then clears
    _run(node, 50, set(), lambda t: I3)
    assert node.setpoint.tolist() != [0.0, 0.0]
    assert node.flags & C.FLAG_GUARD_RESET
    _run(node, 120, set(), lambda t: I3)
    assert not node.flags & C.FLAG_GUARD_RESET


def test_global_position_of_a_nan_setpoint_does_not_raise():
    # Given a node whose setpoint is NaN when the telemetry task runs
    sent: list[bytes] = []
    node = _node(C.MODE_LLOYD, {}, sent.append)
    node.set_position(0, 1.0, 1.0)
    node.setpoint[0] = np.nan
    # Then GLOBAL_POSITION_INT is still sent, with a zero velocity field
    node.run_task("global_position", 0)
    assert sent


_REAL = [p for p in PARAMS if p.kind == REAL and p.name not in ("RAFC_R",)]


@st.composite
def _params(draw):
    p = {}
    for d in draw(st.lists(st.sampled_from(_REAL), max_size=6, unique_by=lambda d: d.name)):
        p[d.name] = draw(st.floats(d.lo, d.hi, allow_nan=False, allow_infinity=False))
    rho = p.get("RAFC_RHO", PARAMS[param_index("RAFC_RHO")].default)
    r_lo = PARAMS[param_index("RAFC_R")].lo
    if 2 * rho * rho < r_lo:  # no RAFC_R in range meets Remark 1: a table the firmware refuses
        rho = p["RAFC_RHO"] = math.sqrt(r_lo / 2) * (1 + 1e-6)
    p["RAFC_R"] = draw(st.floats(r_lo, min(100.0, 2 * rho * rho)))  # Remark 1: r <= 2 rho^2
    return p


_COORD = st.one_of(st.floats(-3.0, 3.0), st.just(float("nan")), st.just(float("inf")), st.floats(-1e6, 1e6))


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(
    controller=st.integers(0, 2),
    params=_params(),
    gaps_ms=st.lists(st.integers(0, 1500), min_size=1, max_size=40),
    coords=st.lists(st.tuples(_COORD, _COORD), min_size=1, max_size=40),
)
def test_no_parameters_and_detection_pattern_make_tick_raise_or_emit_garbage(controller, params, gaps_ms, coords):
    # Given any in-range parameters, any law, and detections at arbitrary intervals with
    # arbitrary (also non-finite and absurd) coordinates
    node = _node(controller, params)
    vmax = node.params.get("CTL_VMAX")
    t_det, times = 0, {}
    for g, xy in zip(gaps_ms, coords * (len(gaps_ms) // len(coords) + 1), strict=False):
        t_det += (g // 10) * 10_000
        times[t_det] = xy
    ticks = min(t_det // node.period_us + 20, 1200)
    for k in range(ticks):
        t = k * node.period_us
        for j, (x, y) in enumerate(R9):
            if j != ROBOT:
                node.hear_position(t, j + 1, float(x), float(y))
                node.hear_centroid(t, j + 1, float(x), float(y))
        node.set_position(t, float(R9[ROBOT, 0]), float(R9[ROBOT, 1]))
        if t in times:
            node.set_detections(t, np.array([times[t], I3[1]], dtype=np.float64))
        node.tick(t)  # Then tick never raises ...
        ux, uy = node.setpoint.tolist()
        # ... and the setpoint is finite and within the speed limit
        assert math.isfinite(ux) and math.isfinite(uy) and math.hypot(ux, uy) <= vmax * (1 + 1e-5)
