"""The link interface: how a frame travels from one MAVLink endpoint to another.

A link model is a directed channel (one sender, one receiver). The network
hands it every frame the sender transmits, with the simulated send time and
the sender-receiver distance, and gets back the deliveries: zero (lost), one,
or more (duplicated) ``(deliver_time_us, frame_bytes)`` pairs. The bytes may
differ from the input (corruption). A model owns its random stream, so runs are
deterministic from the seed that built it, whatever the order of other links.
"""

from __future__ import annotations

from typing import Protocol


class LinkModel(Protocol):
    """A directed link: frames in, timed deliveries out.

    ``uses_distance``: whether ``transmit`` looks at ``distance_m`` (the network
    skips computing it otherwise).
    """

    uses_distance: bool

    def transmit(self, t_us: int, frame: bytes, distance_m: float) -> list[tuple[int, bytes]]:
        """Return the deliveries of ``frame`` sent at ``t_us`` (integer microseconds)."""
        ...


class PerfectLink:
    """Lossless, zero-latency link: every frame arrives once, unchanged, at ``t_us``.

    The lockstep scheduler delivers frames due at or before the start of a base
    tick, so a frame sent during tick k is acted on in tick k + 1.
    """

    uses_distance = False

    def transmit(self, t_us: int, frame: bytes, distance_m: float) -> list[tuple[int, bytes]]:
        return [(t_us, frame)]
