"""Put the swarmcov dialect where pymavlink's tools look for dialects (``swarmcov dialect``).

pymavlink loads a dialect by name (``mavutil.set_dialect``, MAVProxy's and mavlogdump's
``--dialect``, the ``MAVLINK_DIALECT`` environment variable) as the module
``pymavlink.dialects.v20.NAME`` (``v10`` without ``MAVLINK20`` in the environment), and
generates it from ``dialects/v20/NAME.xml`` when the module is missing. :func:`install`
writes ``swarmcov.xml`` next to pymavlink's own XML in both directories and generates both
modules there with that pymavlink's own mavgen, so any pymavlink version gets a module
made by itself. The ids (59000-59002) collide with no dialect pymavlink ships, so loading
it changes nothing for other messages.
"""

from __future__ import annotations

import contextlib
import io
import pathlib
import shutil

NAME = "swarmcov"
XML = pathlib.Path(__file__).resolve().parent / "swarmcov.xml"
_WIRES = (("v20", "2.0"), ("v10", "1.0"))


class DialectError(Exception):
    """The dialect could not be installed or removed; the message says why."""


def pymavlink_dir() -> pathlib.Path:
    """The package directory of the pymavlink this Python imports."""
    import pymavlink

    return pathlib.Path(pymavlink.__file__).resolve().parent


def installed_files(root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """The files :func:`install` writes under pymavlink ``root`` (default: this Python's)."""
    d = (root or pymavlink_dir()) / "dialects"
    return [d / sub / f"{NAME}{ext}" for sub, _ in _WIRES for ext in (".xml", ".py")]


def install(root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Copy swarmcov.xml into pymavlink ``root``'s dialect directories and generate the
    MAVLink 2 and MAVLink 1 modules there; returns the files written."""
    root = root or pymavlink_dir()
    from pymavlink.generator import mavgen

    written: list[pathlib.Path] = []
    for sub, wire in _WIRES:
        d = root / "dialects" / sub
        if not (d / "common.xml").exists():
            raise DialectError(f"{d}: no common.xml here; not a pymavlink dialect directory")
        xml = d / f"{NAME}.xml"
        try:
            shutil.copyfile(XML, xml)
        except OSError as e:
            raise DialectError(f"{xml}: {e.strerror}") from None
        opts = mavgen.Opts(str(d / NAME), wire_protocol=wire, language="Python3", validate=True,
                           strict_units=False)  # fmt: skip
        with contextlib.redirect_stdout(io.StringIO()) as log:
            ok = mavgen.mavgen(opts, [str(xml)])
        if not ok:
            raise DialectError(f"mavgen failed on {xml}: {log.getvalue().strip().splitlines()[-1:]}")
        written += [xml, d / f"{NAME}.py"]
    return written


def uninstall(root: pathlib.Path | None = None) -> list[pathlib.Path]:
    """Remove what :func:`install` wrote; returns the files removed."""
    removed = []
    for f in installed_files(root):
        if f.exists():
            f.unlink()
            removed.append(f)
    return removed
