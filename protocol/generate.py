"""Regenerate the swarmcov MAVLink dialect module with pymavlink's mavgen.

``python -m protocol.generate [OUT]`` writes ``protocol/mavlink_swarmcov.py``
(or OUT). The includes (common.xml, standard.xml, minimal.xml) come from the
installed pymavlink, copied next to the dialect in a scratch directory, so the
output depends only on this XML and the pinned pymavlink version.
"""

from __future__ import annotations

import pathlib
import shutil
import sys
import tempfile

import pymavlink
from pymavlink.generator import mavgen

HERE = pathlib.Path(__file__).resolve().parent
XML = HERE / "swarmcov.xml"
MODULE = HERE / "mavlink_swarmcov.py"
_INCLUDES = ("common.xml", "standard.xml", "minimal.xml")


def generate(out: pathlib.Path = MODULE) -> pathlib.Path:
    """Run mavgen (Python 3, wire protocol 2.0) and write the module to ``out``."""
    src = pathlib.Path(pymavlink.__file__).resolve().parent / "dialects" / "v20"
    with tempfile.TemporaryDirectory() as tmp:
        work = pathlib.Path(tmp)
        for name in _INCLUDES:
            shutil.copy(src / name, work / name)
        shutil.copy(XML, work / "swarmcov.xml")
        opts = mavgen.Opts(
            str(work / "mavlink_swarmcov"),
            wire_protocol="2.0",
            language="Python3",
            validate=True,
            strict_units=False,
        )
        if not mavgen.mavgen(opts, [str(work / "swarmcov.xml")]):
            raise RuntimeError("mavgen failed on protocol/swarmcov.xml")
        shutil.copy(work / "mavlink_swarmcov.py", out)
    return out


if __name__ == "__main__":
    target = pathlib.Path(sys.argv[1]) if len(sys.argv) > 1 else MODULE
    print(generate(target))
