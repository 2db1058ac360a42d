"""One robot's onboard program (see docs/architecture.md).

Compiled kernels are cached (numba ``cache=True``), but numba keys a cache entry
on the calling function's own file only: a control step compiled against an old
version of a law in another file would be reused, and so would a receive task whose
field offsets (module-level constants, frozen into the machine code) came from an
older generated dialect. The cache therefore lives in a directory named after a hash
of everything that can be compiled in: every firmware source file, the kernel files of
the ground station and the simulator (their kernels call the firmware's), every
``protocol`` module those import (directly or through other protocol modules: the
generated dialect among them), and the numba, numpy and Python versions. Any change
to one of them starts a clean cache. Set ``NUMBA_CACHE_DIR`` to choose the place
yourself.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import pathlib
import re
import sys
import types

import numba
import numpy

_HERE = pathlib.Path(__file__).resolve().parent
_PROTOCOL = _HERE.parent / "protocol"


# Import statements at the start of a line (module level or indented in a function):
# ``from protocol.x import ...``, ``from protocol import x, y``, ``import protocol.x``, and
# inside protocol/ ``from .x import ...`` / ``from . import x``. A regular expression, not
# ast: parsing the generated dialect (megabytes) would cost every start-up a second.
_IMPORT = re.compile(
    r"^[ \t]*(?:from[ \t]+(protocol\.?|\.?)([\w.]*)[ \t]+import[ \t]+\(?([\w ,\t]*)"
    r"|import[ \t]+protocol\.(\w+))",
    re.M,
)


def _protocol_imports(path: pathlib.Path) -> set[str]:
    """Names of the ``protocol`` modules a source file imports (``protocol.codec`` -> codec)."""
    in_protocol = path.parent.name == "protocol"
    out: set[str] = set()
    for m in _IMPORT.finditer(path.read_text(encoding="utf-8", errors="replace")):
        prefix, mod, names, plain = m.groups()
        if plain:
            out.add(plain)
            continue
        if prefix == "" or (prefix == "." and not in_protocol):
            continue  # another package (from numba import ...), or a relative import outside
        if prefix in ("protocol.", ".") and mod:
            out.add(mod.split(".")[0])
        elif prefix in ("protocol", ".") and not mod:
            out.update(n.strip().split(" ")[0] for n in names.split(",") if n.strip())
    return out


#: Packages next to the firmware whose compiled kernels may call the firmware's (or each
#: other's across files): numba compiles a callee into its caller without keying the caller's
#: cache on it, so their kernel files are inputs too.
CALLER_PACKAGES = ("groundstation", "sitl")


def _kernel_files(root: pathlib.Path) -> list[pathlib.Path]:
    """The source files under ``root`` that define a compiled kernel (name ``njit``)."""
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts
                  and "njit" in p.read_text(encoding="utf-8", errors="replace"))  # fmt: skip


def compiled_inputs(
    firmware_dir: pathlib.Path = _HERE, protocol_dir: pathlib.Path = _PROTOCOL
) -> list[pathlib.Path]:
    """The source files whose contents can end up in a compiled firmware kernel, sorted:
    the firmware's own files, the kernel files of the packages beside it that may call them
    (:data:`CALLER_PACKAGES`), and the protocol modules reachable from the firmware's imports
    (what those kernels bake in of the protocol, its dialect's offsets, the firmware's
    imports reach too)."""
    files = sorted(firmware_dir.glob("*.py"))
    todo = list(files)
    seen: set[str] = set()
    extra: list[pathlib.Path] = []
    while todo:
        for name in sorted(_protocol_imports(todo.pop())):
            p = protocol_dir / f"{name}.py"
            if name not in seen and p.is_file():
                seen.add(name)
                extra.append(p)
                todo.append(p)
    callers = [p for pkg in CALLER_PACKAGES if (firmware_dir.parent / pkg).is_dir()
               for p in _kernel_files(firmware_dir.parent / pkg)]  # fmt: skip
    return files + callers + sorted(extra)


def cache_key(firmware_dir: pathlib.Path = _HERE, protocol_dir: pathlib.Path = _PROTOCOL) -> str:
    """16 hex digits over every compiled-in source (:func:`compiled_inputs`) and the versions
    of numba, numpy and Python."""
    h = hashlib.sha256()
    for v in (numba.__version__, numpy.__version__, sys.version):
        h.update(v.encode())
        h.update(b"\0")
    for p in compiled_inputs(firmware_dir, protocol_dir):
        h.update(p.relative_to(firmware_dir.parent if p.is_relative_to(firmware_dir.parent)
                               else protocol_dir.parent).as_posix().encode())  # fmt: skip
        h.update(b"\0")
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


#: What numba imports to see whether BLAS is there (numba/np/arraymath.py, ``_check_blas``).
BLAS_PROBE = "scipy.linalg.cython_blas"


def init_numba() -> None:
    """Initialise numba's CPU target, as its first cached-kernel load would, without importing
    ``scipy.linalg``; then every kernel load is only the kernel's own code.

    That first load imports numba's lowering registries, among them ``numba.np.arraymath``,
    which at import checks that BLAS is there by importing :data:`BLAS_PROBE`: all of
    ``scipy.linalg`` and its array-API layer, about 0.1 s of a cold process (a sweep pays it
    before its first run). No firmware or ground-station kernel calls BLAS. While the
    registries load, the probe finds a placeholder module, so numba records BLAS as present,
    as the real import would (scipy is installed: a placeholder is only put where
    ``scipy`` is); the placeholder goes at once, so a kernel that does use BLAS imports the
    real module when numba compiles it. Does nothing once numba's registries are loaded."""
    if numba.config.DISABLE_JIT or "numba.np.arraymath" in sys.modules:
        return
    from numba.core.registry import cpu_target

    placeholder = BLAS_PROBE not in sys.modules and importlib.util.find_spec("scipy") is not None
    if placeholder:
        sys.modules[BLAS_PROBE] = types.ModuleType(BLAS_PROBE)
    try:
        cpu_target.target_context.refresh()
    finally:
        if placeholder:
            del sys.modules[BLAS_PROBE]


if not os.environ.get("NUMBA_CACHE_DIR"):
    numba.config.CACHE_DIR = str(_HERE / "__pycache__" / f"numba-{cache_key()}")
