"""Lloyd's law, eq. (7): u_i = k M_V (C_V - z_i), checked against numbers worked out by hand."""

from __future__ import annotations

import numpy as np
import pytest

from firmware.control import MODE_NAMES
from firmware.lloyd import lloyd_law
from firmware.node import FirmwareNode, Mission

F32 = np.float32
SQUARE = np.array([[-2.5, -2.5], [2.5, -2.5], [2.5, 2.5], [-2.5, 2.5]])


@pytest.mark.parametrize("gain, mass, c, z", [
    (1.0, 25.0, (0.0, 0.0), (0.02, -0.01)),
    (3.0, 0.5, (1.25, -0.5), (1.0, 0.25)),
    (0.01, 4.0, (-2.0, 2.0), (2.0, -2.0)),
])  # fmt: skip
def test_the_law_is_gain_times_mass_times_the_way_to_the_centroid(gain, mass, c, z):
    # Given a cell's mass and centroid and the robot's position
    u = np.zeros(2, dtype=F32)
    # When the law runs
    lloyd_law(F32(mass), F32(c[0]), F32(c[1]), F32(z[0]), F32(z[1]), F32(gain), u)
    # Then u = k M (C - z), eq. (7), to float32 precision
    want = gain * mass * (np.array(c) - np.array(z))
    assert u == pytest.approx(want, rel=1e-6, abs=1e-7)
    assert u.dtype == np.float32


def test_a_robot_alone_in_q_is_sent_toward_the_middle_at_k_m_c_minus_z():
    # Given one robot in Q = [-2.5, 2.5]^2, no intruders: φ = 1, so M = |Q| = 25 and C = 0
    node = FirmwareNode(1, Mission(SQUARE), lambda b: None, {"CTL_MODE": MODE_NAMES.index("lloyd")})
    # When it is 4 cm right of and 3 cm below the middle, with the default gain k = 1
    node.set_position(0, 0.04, -0.03)
    node.control_now(0)
    # Then it commands 25 * (-0.04, 0.03) = (-1.0, 0.75) m/s (under the 2 m/s limit)
    assert node.setpoint == pytest.approx([-1.0, 0.75], rel=1e-5)


def test_the_gain_parameter_is_k_of_eq_7():
    # Given the same robot with CTL_LLOYD_K = 0.2
    node = FirmwareNode(1, Mission(SQUARE), lambda b: None,
                        {"CTL_MODE": MODE_NAMES.index("lloyd"), "CTL_LLOYD_K": 0.2})  # fmt: skip
    node.set_position(0, 0.04, -0.03)
    node.control_now(0)
    # Then the command is 0.2 * 25 * (C - z)
    assert node.setpoint == pytest.approx([-0.2, 0.15], rel=1e-5)
