"""The YAML section ``can:`` — which bus, at which rates.

Every key is optional. ``interface``, ``channel`` and ``bitrate`` left unset fall through to
python-can's own configuration (see `drivers/bus.py` for the precedence), so a rig picks its
adapter with ``CAN_INTERFACE`` / ``CAN_CHANNEL`` or ``~/.canrc`` and no change to this file.

    can:
      interface: socketcan        # python-can interface name (default: virtual)
      channel: can0               # default: python-can's, or "cdrpr" for the virtual bus
      bitrate: 1000000            # nominal bit rate (bit/s)
      fd: false                   # CAN FD on the bus
      data_bitrate: 5000000       # CAN FD data phase (bit/s); unset: no bit-rate switch
      load_limit: 0.6             # refuse a loop rate whose bus load is above this fraction
      receive_own_messages: false
      options: {}                 # passed to can.Bus as keyword arguments (back-end specific)
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

from cdrpr.config import schema as s
from cdrpr.config.schema import ConfigError

SECTION = "can"
_KEYS = frozenset({"interface", "channel", "bitrate", "fd", "data_bitrate", "load_limit",
                   "receive_own_messages", "options"})
# keys open_bus sets itself: not allowed in options
_RESERVED_OPTIONS = frozenset({"interface", "channel", "bitrate", "fd", "data_bitrate",
                               "receive_own_messages", "bustype", "context", "config"})


@dataclass(frozen=True)
class BusSettings:
    """Bus settings as configured; ``None`` means "not set here" (python-can or default)."""

    interface: str | None = None
    channel: str | int | None = None
    bitrate: int | None = None
    fd: bool | None = None
    data_bitrate: int | None = None
    load_limit: float = 0.6
    receive_own_messages: bool = False
    options: Mapping[str, Any] = field(default_factory=dict)

    def with_overrides(self, **overrides: Any) -> BusSettings:
        """A copy with every override that is not None applied (CLI flags over YAML)."""
        unknown = set(overrides) - set(self.__dataclass_fields__)
        if unknown:
            raise TypeError(f"unknown bus setting(s): {', '.join(sorted(unknown))}")
        return replace(self, **{k: v for k, v in overrides.items() if v is not None})


def parse_can_config(doc: Mapping[str, Any]) -> BusSettings:
    """Parse the ``can`` section (absent: all defaults)."""
    sec = s.section(doc, SECTION, default={})
    if "dbc" in sec:
        raise ConfigError("can.dbc: there is no frame-map DBC any more; the cyclic path is the "
                          "canopen: section's PDO set (cdrpr can-map --write-dbc FILE writes "
                          "its DBC)")
    s.reject_unknown(sec, _KEYS, SECTION)
    interface = _opt_str(sec, "interface")
    if interface is not None:
        import can

        if interface not in can.VALID_INTERFACES:
            raise ConfigError(f"can.interface: unknown python-can interface {interface!r} "
                              f"(known: {', '.join(sorted(can.VALID_INTERFACES))})")
    channel: str | int | None = None
    if sec.get("channel") is not None:
        ch = sec["channel"]
        if isinstance(ch, bool) or not isinstance(ch, (str, int)):
            raise ConfigError(f"can.channel: must be a string or an integer, got {ch!r}")
        channel = ch
    bitrate = (s.integer(sec, "bitrate", SECTION, min=10_000, max=1_000_000)
               if sec.get("bitrate") is not None else None)
    fd = s.boolean(sec, "fd", SECTION) if sec.get("fd") is not None else None
    data_bitrate = (s.integer(sec, "data_bitrate", SECTION, min=10_000, max=20_000_000)
                    if sec.get("data_bitrate") is not None else None)
    if data_bitrate is not None and not fd:
        raise ConfigError("can.data_bitrate: set only with can.fd: true")
    if data_bitrate is not None and bitrate is not None and data_bitrate < bitrate:
        raise ConfigError(f"can.data_bitrate: must be >= can.bitrate ({bitrate}), "
                          f"got {data_bitrate}")
    load_limit = s.number(sec, "load_limit", SECTION, default=0.6, min=0.0, max=1.0,
                          min_exclusive=True)
    own = s.boolean(sec, "receive_own_messages", SECTION, default=False)
    options = s.section(sec, "options", SECTION, default={})
    for key in options:
        if not isinstance(key, str) or key in _RESERVED_OPTIONS:
            raise ConfigError(f"can.options.{key}: set by its own key under can:, "
                              "not in options")
    return BusSettings(interface=interface, channel=channel, bitrate=bitrate, fd=fd,
                       data_bitrate=data_bitrate, load_limit=load_limit,
                       receive_own_messages=own, options=dict(options))


def _opt_str(sec: Mapping[str, Any], key: str) -> str | None:
    if sec.get(key) is None:
        return None
    return s.string(sec, key, SECTION)
