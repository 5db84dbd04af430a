"""The compiled kernels: compiled before the loop, never inside it; the cold and the warm cache;
where the cache lives."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

from cdrpr.controller import numba_cache

CLI = str(Path(sys.executable).with_name("cdrpr"))
LINE = "compiling kernels (first run only)"


def _run_sway(tmp_path: Path, name: str, env: dict[str, str]) -> tuple[dict, str]:
    report = tmp_path / f"{name}.json"
    out = subprocess.run([CLI, "run", "--emulate", "--lockstep", "--trajectory", "sway",
                          "--duration", "1", "--no-rerun", "--report", str(report)],
                         capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    return json.loads(report.read_text()), out.stderr


def test_cold_cache_compiles_once_and_the_warm_cache_loads(tmp_path: Path) -> None:
    """A fresh cache directory: the kernels are compiled before the loop, one line on stderr
    says so; the second run loads them (no line) and runs the very same cycles."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "cache"))
    cold, cold_err = _run_sway(tmp_path, "cold", env)
    warm, warm_err = _run_sway(tmp_path, "warm", env)
    assert cold_err.count(LINE) == 1, cold_err
    assert LINE not in warm_err, warm_err
    assert cold["tracking"] == warm["tracking"]
    assert any((tmp_path / "cache").rglob("*.nbi")), "nothing was cached"


def test_no_kernel_is_compiled_inside_the_loop(tmp_path: Path) -> None:
    """After `warm_up`, a lockstep run adds no specialisation: every cycle finds its kernels
    compiled for the dtypes it passes. Run on a cold cache as on a warm one (the cache holds
    only what a caller compiled, so a cold one shows each literal specialisation too)."""
    script = textwrap.dedent("""
        import json
        from cdrpr.controller import kernels
        from cdrpr.tools.config_loader import load_config
        from cdrpr.tools.service import ControllerChoice
        from cdrpr.tools.session import run_lockstep

        cfg = load_config(None)
        kernels.warm_up(cfg.robot, stream=None)
        from numba.core import types

        def dtypes(d):
            # a literal argument (a kernel calling another with a constant) is a
            # specialisation of the same dtypes, compiled with its caller
            return len({tuple(t.literal_type if isinstance(t, types.Literal) else t
                              for t in sig) for sig in d.signatures})

        before = {d.py_func.__qualname__: len(d.signatures) for d in kernels.dispatchers()}
        kinds = {d.py_func.__qualname__: dtypes(d) for d in kernels.dispatchers()}
        compiled = kernels.compiled_count()
        run_lockstep(cfg, ControllerChoice(trajectory="heave"), 1.0)
        after = {d.py_func.__qualname__: len(d.signatures) for d in kernels.dispatchers()}
        print(json.dumps({"before": before, "after": after, "dtypes": kinds,
                          "compiled_in_run": kernels.compiled_count() - compiled}))
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         cwd=tmp_path, timeout=600)
    assert out.returncode == 0, out.stderr
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["compiled_in_run"] == 0
    assert got["after"] == got["before"]
    assert all(n <= 1 for n in got["dtypes"].values()), got["dtypes"]   # one dtype each


def test_cache_dir_falls_back_when_the_user_cache_is_not_writable(tmp_path: Path,
                                                                  monkeypatch) -> None:
    monkeypatch.delenv("NUMBA_CACHE_DIR", raising=False)
    blocker = tmp_path / "a-file"
    blocker.write_text("")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))      # nothing can be made under a file
    assert os.path.basename(numba_cache.base_dir()) == f"cdrpr-numba-{os.getuid()}"
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert numba_cache.base_dir() == str(tmp_path / "xdg" / "cdrpr" / "numba")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path / "explicit"))
    assert numba_cache.base_dir() == str(tmp_path / "explicit")


def test_the_cache_digest_follows_every_kernel_source(tmp_path: Path, monkeypatch) -> None:
    kernel = tmp_path / "k.py"
    plain = tmp_path / "plain.py"
    kernel.write_text("@njit(cache=True)\ndef f(x):\n    return x\n")
    plain.write_text("x = 1\n")
    monkeypatch.setattr(numba_cache, "_KERNEL_DIRS", (tmp_path,))
    first = numba_cache.source_digest()
    plain.write_text("x = 2\n")               # no kernel in it: the cache stays valid
    assert numba_cache.source_digest() == first
    kernel.write_text("@njit(cache=True)\ndef f(x):\n    return x + 1\n")
    assert numba_cache.source_digest() != first
