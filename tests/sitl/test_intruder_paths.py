"""The intruders' positions in one compiled call are each trajectory's own, bit for bit."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.sim.scenario import load
from sitl.sim.trajectories import Circle, IntruderPaths, Static, Trajectory, Waypoints
from sitl.sim.world import RunOptions, World


def _python(paths: list[Trajectory], t: float) -> list[float]:
    xy: list[float] = []
    for tr in paths:
        xy += tr.position(t)
    return xy


def _times(rng: np.random.Generator) -> list[float]:
    """Lockstep's times (k · 10 ms), negative and far ones, and times at waypoint corners."""
    base = [k * 10_000 * 1e-6 for k in range(0, 600_001, 37)]
    return base + rng.uniform(-1e4, 1e6, 2000).tolist() + [0.0, -0.0, 1e-300, 4.0, 8.0, 12.0]


PATHS = {
    "mixed": [Circle(1.6, 0.0, 0.5, 8.0, math.pi), Static(-5.0, 5.0),
              Waypoints(np.array([(-1.0, -1.5), (1.5, -1.0), (0.5, 1.0)]), 0.5),
              Circle(0.0, 1.5, 0.5, 12.0, -math.pi / 2, clockwise=True),
              Waypoints(np.array([(0.0, 0.0), (2.0, 0.0)]), 0.5)],  # fmt: skip
    **{name: load(name).intruders for name in ("9r3i", "25r4i", "100r2i", "250r4i")},
}


@pytest.mark.parametrize("name", sorted(PATHS))
def test_compiled_positions_are_each_trajectorys_own_bit_for_bit(name: str) -> None:
    # Given static, circular (both ways) and waypoint intruders, and built-in scenarios' own
    paths = PATHS[name]
    compiled = IntruderPaths(paths)
    assert compiled._prog is not None  # every one of them takes the compiled path
    for t in _times(np.random.default_rng(1)):
        # When their positions are taken in one call
        xy, xy32 = compiled.at(t)
        want = _python(paths, t)
        # Then they are position(t)'s floats, and the sensors' float32 of them
        assert xy.ravel().tolist() == want, t
        assert xy32.tobytes() == np.array(want, dtype=np.float32).reshape(1, -1, 2).tobytes(), t


class _Drift(Trajectory):
    def position(self, t: float) -> tuple[float, float]:
        return 0.25 * t, -1.0


def test_a_trajectory_of_another_kind_or_a_degenerate_one_keeps_its_own_position() -> None:
    # Given a trajectory kind the compiled table does not know, and a waypoint loop of length 0
    other = IntruderPaths([Static(1.0, 2.0), _Drift()])
    still = IntruderPaths([Waypoints(np.array([(1.0, 1.0), (1.0, 1.0)]), 0.5)])
    # Then both stay on their own position(): the same values, the same error
    assert other._prog is None and still._prog is None
    xy, xy32 = other.at(2.0)
    assert xy.tolist() == [[1.0, 2.0], [0.5, -1.0]] and xy32.dtype == np.float32
    with pytest.raises(ZeroDivisionError):
        still.at(1.0)
    with pytest.raises(ZeroDivisionError):
        Waypoints(np.array([(1.0, 1.0), (1.0, 1.0)]), 0.5).position(1.0)


def test_no_intruders_give_empty_arrays() -> None:
    # Given no intruders, Then their positions are (0, 2) and (1, 0, 2)
    xy, xy32 = IntruderPaths([]).at(3.0)
    assert xy.shape == (0, 2) and xy32.shape == (1, 0, 2)


@pytest.mark.parametrize("name", ["9r3i", "250r4i"])
def test_a_run_of_ticks_detections_are_the_lists_of_each_tick_in_float32(name: str) -> None:
    # Given a scenario's world, runs of 1 to 12 base ticks from several starts, and a long one
    world = World(load(name), RunOptions())
    period = world.period_us
    runs = [(k0, n) for k0 in (0, 1, 9, 1234, 599_991) for n in (1, 2, 9, 12)] + [(7, 60_000)]
    for k0, n in runs:
        # When their detections are taken in one call
        dets = world.intruder_detections(k0, n)
        # Then they are the float32 of each tick's intruder_list, as the loop stacks them
        rows = [world.intruder_list(k * period * 1e-6) for k in range(k0, k0 + n)]
        want = np.array(rows, dtype=np.float32).reshape(n, 1, len(rows[0]) // 2, 2)
        assert dets.tobytes() == want.tobytes() and dets.shape == want.shape


def test_detections_of_another_kind_of_trajectory_are_its_own() -> None:
    # Given a trajectory the compiled table does not know, Then its run of detections is its own
    dets = IntruderPaths([_Drift(), Static(1.0, 2.0)]).detections(3, 4, 10_000)
    want = [[[(0.25 * k * 10_000 * 1e-6, -1.0), (1.0, 2.0)]] for k in range(3, 7)]
    assert dets.tobytes() == np.array(want, dtype=np.float32).tobytes()
