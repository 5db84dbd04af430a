"""Where numba keeps the compiled kernels (``cache=True``).

numba writes its cache beside the source (``__pycache__``), or under the user's cache dir when
the source tree is read-only. An installed package may be read-only *and* run by a service
user whose home is read-only too; then numba refuses to cache. So before the first kernel is
compiled: an explicit ``NUMBA_CACHE_DIR`` wins; a writable package directory keeps numba's
default; otherwise the cache goes to ``$XDG_CACHE_HOME/cdrpr/numba`` (``~/.cache/cdrpr/numba``),
or, if that is not writable either, to ``<tmp>/cdrpr-numba-<uid>``.
"""

from __future__ import annotations

import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable

_PACKAGE_DIR = os.path.dirname(os.path.abspath(__file__))


def _writable(path: str) -> bool:
    try:
        os.makedirs(path, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError:
        return False
    return True


def cache_dir() -> str | None:
    """The directory to cache in, or None for numba's default (beside the source)."""
    if os.environ.get("NUMBA_CACHE_DIR"):
        return os.environ["NUMBA_CACHE_DIR"]
    if _writable(os.path.join(_PACKAGE_DIR, "__pycache__")):
        return None
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    user = os.path.join(base, "cdrpr", "numba")
    if _writable(user):
        return user
    return os.path.join(tempfile.gettempdir(), f"cdrpr-numba-{os.getuid()}")


def configure() -> str | None:
    """Point numba's cache at `cache_dir` (call before the first compilation)."""
    path = cache_dir()
    if path is not None:
        os.environ["NUMBA_CACHE_DIR"] = path
        from numba.core import config  # numba read the environment when first imported
        config.CACHE_DIR = path
    return path


_announced = False   # the compile line goes to stderr once per process


def warm_up(calls: Iterable[tuple[Callable, tuple]]) -> float:
    """Call each ``(function, args)`` once, before any loop starts, so that numba compiles its
    kernels (or loads them from the cache) now and never inside a cycle; returns the seconds
    taken. When something had to be compiled, and for the first time in this process, one line
    goes to stderr: ``compiling kernels (first run only) … N s``."""
    global _announced
    t0 = time.perf_counter()
    compiled = False
    for fn, args in calls:
        fn(*args)
        stats = getattr(fn, "stats", None)   # a numba dispatcher's compile statistics
        compiled = compiled or bool(stats is not None and stats.cache_misses)
    seconds = time.perf_counter() - t0
    if compiled and not _announced:
        _announced = True
        print(f"compiling kernels (first run only) … {seconds:.1f} s", file=sys.stderr,
              flush=True)
    return seconds
