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
import tempfile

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
