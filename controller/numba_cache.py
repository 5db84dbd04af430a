"""Where numba keeps the compiled kernels (``cache=True``).

Two problems with numba's default (a ``__pycache__`` beside each source file):

* an installed package may be read-only, and run by a service user whose home is read-only
  too: numba then refuses to cache;
* a cached kernel that calls a kernel of another module (every kernel calls
  controller/kinematics.py) is not recompiled when only that other module changes: numba
  checks the caller's own source file only.

So the cache directory is ``<base>/cdrpr-<digest>``, the digest a hash of every source file of
controller/ and sim/ that defines a kernel: any change to any kernel compiles them all afresh,
and nothing stale is ever loaded. ``<base>`` is ``NUMBA_CACHE_DIR`` when set, else
``$XDG_CACHE_HOME/cdrpr/numba`` (``~/.cache/cdrpr/numba``) when writable, else
``<tmp>/cdrpr-numba-<uid>``. Old digests' directories are left behind (a few MB each).
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TextIO

_PACKAGE_DIR = Path(__file__).resolve().parent
_KERNEL_DIRS = (_PACKAGE_DIR, _PACKAGE_DIR.parent / "sim")


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError:
        return False
    return True


def source_digest() -> str:
    """A hash of every controller/ and sim/ source file that defines a numba kernel."""
    h = hashlib.sha256()
    for folder in _KERNEL_DIRS:
        for path in sorted(folder.glob("*.py")):
            data = path.read_bytes()
            if b"@njit" in data:
                h.update(path.name.encode())
                h.update(data)
    return h.hexdigest()[:16]


def base_dir() -> str:
    """The directory the digest's cache lives under (module docstring)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    user = os.path.join(xdg, "cdrpr", "numba")
    if _writable(user):
        return user
    return os.path.join(tempfile.gettempdir(), f"cdrpr-numba-{os.getuid()}")


def configure() -> str:
    """Point numba's cache at ``<base>/cdrpr-<digest>`` (before the first compilation) and
    return that path. The environment is left as it is, so a child process computes the same
    path for itself."""
    from numba.core import config

    path = os.path.join(base_dir(), f"cdrpr-{source_digest()}")
    config.CACHE_DIR = path
    return path


_announced = False   # the compile line goes out once per process


def announce_compile(seconds: float, stream: TextIO | None = sys.stderr) -> None:
    """``compiling kernels (first run only) … N s`` on ``stream``, the first time in this
    process that a warm-up had to compile (the controller's and the plant's share it)."""
    global _announced
    if stream is not None and not _announced:
        _announced = True
        print(f"compiling kernels (first run only) … {seconds:.1f} s", file=stream, flush=True)


def warm_up(calls: Iterable[tuple[Callable, tuple]]) -> float:
    """Call each ``(function, args)`` once, before any loop starts, so that numba compiles its
    kernels (or loads them from the cache) now and never inside a cycle; returns the seconds
    taken and, when something had to be compiled, says so (`announce_compile`)."""
    t0 = time.perf_counter()
    compiled = False
    for fn, args in calls:
        fn(*args)
        stats = getattr(fn, "stats", None)   # a numba dispatcher's compile statistics
        compiled = compiled or bool(stats is not None and stats.cache_misses)
    seconds = time.perf_counter() - t0
    if compiled:
        announce_compile(seconds)
    return seconds
