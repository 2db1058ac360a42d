"""Test configuration: make ``tests.reference`` importable from any test module, and keep
real sockets to the tests marked ``realtime``."""

import pathlib
import socket
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


class UnmarkedSocketError(AssertionError):
    """A test that is not marked ``realtime`` used an internet socket."""


def _refuse(name: str):
    def refused(self, *args, **kwargs):
        if self.family in (socket.AF_INET, socket.AF_INET6):
            raise UnmarkedSocketError(
                f"socket.{name} in a test not marked realtime: a test that opens real sockets "
                "runs on the wall clock; mark it @pytest.mark.realtime (pyproject.toml)"
            )
        return getattr(socket.socket.__mro__[1], name)(self, *args, **kwargs)

    return refused


@pytest.fixture(autouse=True)
def _sockets_only_in_realtime_tests(request, monkeypatch):
    """Every test that binds, connects or sends on an internet socket in this process must be
    marked ``realtime``, so that ``pytest -m "not realtime"`` is free of the wall clock."""
    if request.node.get_closest_marker("realtime") is None:
        for name in ("bind", "connect", "connect_ex", "sendto"):
            monkeypatch.setattr(socket.socket, name, _refuse(name))
