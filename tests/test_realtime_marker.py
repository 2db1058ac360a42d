"""The ``realtime`` marker: tests that open real sockets carry it, and only those."""

from __future__ import annotations

import socket

import pytest

from tests.conftest import UnmarkedSocketError


def test_an_unmarked_test_cannot_bind_a_udp_socket():
    # Given a test without the realtime marker
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        # When it binds a UDP port on the loopback
        # Then it fails, saying to mark the test
        with pytest.raises(UnmarkedSocketError, match="mark it @pytest.mark.realtime"):
            s.bind(("127.0.0.1", 0))
        with pytest.raises(UnmarkedSocketError):
            s.sendto(b"x", ("127.0.0.1", 9))
    finally:
        s.close()


def test_an_unmarked_test_may_still_use_a_local_socket_pair():
    # Given a test without the marker, and a Unix socket pair (no network, no port)
    a, b = socket.socketpair()
    try:
        a.sendall(b"ok")
        # Then it works
        assert b.recv(2) == b"ok"
    finally:
        a.close()
        b.close()


@pytest.mark.realtime
def test_a_realtime_test_binds_and_sends():
    # Given a test marked realtime: a datagram to itself on the loopback arrives
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        s.settimeout(5.0)
        s.sendto(b"ping", s.getsockname())
        assert s.recv(4) == b"ping"
    finally:
        s.close()
