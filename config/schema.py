"""Strict readers for YAML config sections: every error names the key path and the reason.

Each config section is parsed by a small function built from these readers. A reader takes
the mapping, the key and the dotted path of the mapping, checks presence, type, shape and
finiteness, and either returns a clean value or raises `ConfigError` naming ``path.key``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import yaml

_MISSING = object()


class ConfigError(ValueError):
    """A configuration value is missing, unknown or wrong; the message names the key."""


def load_yaml(path: str | Path) -> dict[str, Any]:
    """Read a YAML file whose top level is a mapping."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read config file ({exc.strerror or exc})") from exc
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML ({exc})") from exc
    if not isinstance(doc, dict):
        raise ConfigError(f"{p}: the top level must be a mapping of sections")
    return doc


def join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{key}" if path else key


def _lookup(doc: Mapping[str, Any], key: str, where: str, default: Any) -> tuple[Any, bool]:
    """``doc[key]`` and True; ``default`` and False when the key is absent and optional; the
    error naming the key when it is absent and required."""
    value = doc.get(key, _MISSING)
    if value is not _MISSING:
        return value, True
    if default is _MISSING:
        raise ConfigError(f"{where}: missing required key")
    return default, False


def section(doc: Mapping[str, Any], key: str, path: str = "", *, default: Any = _MISSING
            ) -> Mapping[str, Any]:
    """A nested mapping; ``default`` (usually ``{}``) when absent and optional."""
    value = doc.get(key, _MISSING)
    if value is _MISSING or value is None:
        if default is _MISSING:
            raise ConfigError(f"{join(path, key)}: missing required section")
        return default
    if not isinstance(value, Mapping):
        raise ConfigError(f"{join(path, key)}: must be a mapping, got {type(value).__name__}")
    return value


def reject_unknown(mapping: Mapping[str, Any], allowed: set[str] | frozenset[str],
                   path: str) -> None:
    """Raise on the first key that is not in ``allowed`` (a typo must not be ignored)."""
    for key in mapping:
        if key not in allowed:
            known = ", ".join(sorted(allowed))
            raise ConfigError(f"{join(path, str(key))}: unknown key (known: {known})")


def _number(value: Any, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where}: must be a number, got {type(value).__name__} {value!r}")
    f = float(value)
    if not math.isfinite(f):
        raise ConfigError(f"{where}: must be finite, got {value!r}")
    return f


def number(doc: Mapping[str, Any], key: str, path: str, *, default: Any = _MISSING,
           min: float | None = None, max: float | None = None,
           min_exclusive: bool = False) -> float:
    """A finite float within [min, max] (``min_exclusive`` makes the lower bound strict)."""
    where = join(path, key)
    value, given = _lookup(doc, key, where, default)
    if not given:
        return float(value)
    f = _number(value, where)
    if min is not None and (f <= min if min_exclusive else f < min):
        rel = ">" if min_exclusive else ">="
        raise ConfigError(f"{where}: must be {rel} {min}, got {f}")
    if max is not None and f > max:
        raise ConfigError(f"{where}: must be <= {max}, got {f}")
    return f


def integer(doc: Mapping[str, Any], key: str, path: str, *, default: Any = _MISSING,
            min: int | None = None, max: int | None = None) -> int:
    where = join(path, key)
    value, given = _lookup(doc, key, where, default)
    if not given:
        return int(value)
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"{where}: must be an integer, got {type(value).__name__} {value!r}")
    if min is not None and value < min:
        raise ConfigError(f"{where}: must be >= {min}, got {value}")
    if max is not None and value > max:
        raise ConfigError(f"{where}: must be <= {max}, got {value}")
    return value


def boolean(doc: Mapping[str, Any], key: str, path: str, *, default: Any = _MISSING) -> bool:
    where = join(path, key)
    value, given = _lookup(doc, key, where, default)
    if not given:
        return bool(value)
    if not isinstance(value, bool):
        raise ConfigError(f"{where}: must be true or false, got {value!r}")
    return value


def string(doc: Mapping[str, Any], key: str, path: str, *, default: Any = _MISSING,
           choices: tuple[str, ...] | None = None) -> str:
    where = join(path, key)
    value, given = _lookup(doc, key, where, default)
    if not given:
        return str(value)
    if not isinstance(value, str):
        raise ConfigError(f"{where}: must be a string, got {type(value).__name__} {value!r}")
    if choices is not None and value not in choices:
        raise ConfigError(f"{where}: must be one of {', '.join(choices)}, got {value!r}")
    return value


def array(doc: Mapping[str, Any], key: str, path: str, shape: tuple[int, ...], *,
          default: Any = _MISSING, min: float | None = None, max: float | None = None,
          ) -> np.ndarray:
    """A float array of exactly ``shape``; nested lists in YAML, every entry finite.

    A scalar is accepted for a 1-D shape and broadcast (``tension_min: 5`` for every cable).
    """
    where = join(path, key)
    value, _ = _lookup(doc, key, where, default)
    if len(shape) == 1 and isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value] * shape[0]
    out = np.empty(shape, dtype=float)
    _fill(out, value, where, shape)
    if min is not None and np.any(out < min):
        raise ConfigError(f"{where}: every entry must be >= {min}, got {out.tolist()}")
    if max is not None and np.any(out > max):
        raise ConfigError(f"{where}: every entry must be <= {max}, got {out.tolist()}")
    return out


def per_cable(doc: Mapping[str, Any], key: str, path: str, n_cables: int, *,
              default: Any = _MISSING, min: float | None = None, max: float | None = None,
              ) -> np.ndarray:
    """A per-cable float array (n_cables,): one value for every cable, or one per cable.

    A wrong count names the key and both counts (the robot's cable count and the entries)."""
    value = doc.get(key, default)
    if isinstance(value, (list, tuple)) and len(value) != n_cables:
        raise ConfigError(f"{join(path, key)}: must have {n_cables} entries (one per cable of "
                          f"robot.base_anchors; or one value for all), got {len(value)}")
    return array(doc, key, path, (n_cables,), default=default, min=min, max=max)


def _fill(out: np.ndarray, value: Any, where: str, shape: tuple[int, ...]) -> None:
    if not isinstance(value, (list, tuple)):
        raise ConfigError(f"{where}: must be a list of length {shape[0]}, "
                          f"got {type(value).__name__} {value!r}")
    if len(value) != shape[0]:
        raise ConfigError(f"{where}: must have {shape[0]} entries "
                          f"(shape {list(shape)}), got {len(value)}")
    for i, item in enumerate(value):
        if len(shape) == 1:
            out[i] = _number(item, join(where, i))
        else:
            _fill(out[i], item, join(where, i), shape[1:])


def int_list(doc: Mapping[str, Any], key: str, path: str, length: int, *,
             default: Any = _MISSING, min: int | None = None, max: int | None = None,
             ) -> tuple[int, ...]:
    where = join(path, key)
    value, _ = _lookup(doc, key, where, default)
    if not isinstance(value, (list, tuple)) or len(value) != length:
        raise ConfigError(f"{where}: must be a list of {length} integers, got {value!r}")
    out = []
    for i, item in enumerate(value):
        if isinstance(item, bool) or not isinstance(item, int):
            raise ConfigError(f"{join(where, i)}: must be an integer, got {item!r}")
        if (min is not None and item < min) or (max is not None and item > max):
            raise ConfigError(f"{join(where, i)}: must be in [{min}, {max}], got {item}")
        out.append(item)
    return tuple(out)
