"""The ground station's channels served live over the Foxglove WebSocket protocol.

:func:`start_live` starts the Foxglove SDK's server on the context of a
:class:`~groundstation.mcap.SwarmChannels`, so a client sees the same channels, schemas
and timestamps as ``run.mcap``. The protocol is the Foxglove WebSocket protocol
(``foxglove.websocket.v1``), which this SDK negotiates under its current name,
``foxglove.sdk.v1``: the Foxglove app connects; older clients that offer only the old
name are refused in the handshake. The server advertises the ``time``
capability and broadcasts each sample's time, so Foxglove's clock follows the run's
(a lockstep run's simulated time, a real-time run's tlog time) rather than its own.

:class:`Pacer` lets a lockstep run, which runs faster than real time, be watched:
each sample waits until the wall clock has caught up with ``t_s / rate``.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

DEFAULT_PORT = 8765


class LiveError(RuntimeError):
    """The live server could not start (the message says why, e.g. the port is taken)."""


class Pacer:
    """Hold each sample back until ``t_s / rate`` seconds of wall clock have passed since the
    first one (``rate`` 1.0: real time, 2.0: twice as fast; 0: no pacing)."""

    def __init__(self, rate: float, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep) -> None:  # fmt: skip
        if not rate >= 0.0:
            raise ValueError(f"pace must be >= 0, got {rate}")
        self.rate = rate
        self._clock, self._sleep = clock, sleep
        self._t0: float | None = None  # wall time of t_s = 0
        self.waited_s = 0.0

    def __call__(self, t_s: float) -> None:
        if self.rate == 0.0:
            return
        now = self._clock()
        if self._t0 is None:
            self._t0 = now - t_s / self.rate
            return
        wait = self._t0 + t_s / self.rate - now
        if wait > 0.0:
            self._sleep(wait)
            self.waited_s += wait


class LiveServer:
    """A running server: :attr:`port` (the one bound), :meth:`close` stops it."""

    def __init__(self, server: Any) -> None:
        self._server = server
        self.port: int = server.port

    def time(self, t_us: int) -> None:
        """Tell clients the run's time (tlog µs)."""
        self._server.broadcast_time(t_us * 1000)

    def close(self) -> None:
        if self._server is not None:
            self._server.stop()
            self._server = None


def start_live(context: Any, port: int = DEFAULT_PORT, host: str = "127.0.0.1") -> LiveServer:
    """Serve the channels of ``context`` (a :class:`foxglove.Context`) on ``ws://host:port``
    (port 0: any free port, see :attr:`LiveServer.port`)."""
    import foxglove
    from foxglove.websocket import Capability

    try:
        server = foxglove.start_server(name="swarmcov", host=host, port=port, context=context,
                                       capabilities=[Capability.Time])  # fmt: skip
    except RuntimeError as e:  # the SDK's error names the OS error (e.g. address in use)
        raise LiveError(f"cannot serve Foxglove on {host}:{port}: {e}") from None
    return LiveServer(server)
