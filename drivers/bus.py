"""Open a python-can bus from `BusSettings`; the rig and the emulator differ by config alone.

Precedence, first found wins, per key (``interface``, ``channel``, ``bitrate``, ``fd``,
``data_bitrate``):

1. CLI flags (``--interface``, ``--channel``, ``--bitrate``; applied by the caller with
   `BusSettings.with_overrides`),
2. the YAML ``can:`` section,
3. python-can's own sources, in python-can's order: ``can.rc``, the environment
   (``CAN_INTERFACE``, ``CAN_CHANNEL``, ``CAN_BITRATE``, ``CAN_CONFIG`` as JSON), the config
   files ``~/.canrc`` / ``~/.can`` / ``/etc/can.conf`` (``[default]`` section); a source
   that names another interface than the one already chosen contributes nothing,
4. defaults: interface ``virtual``, channel ``cdrpr`` on the virtual bus (else the back-end's
   own default), bitrate 1 000 000, fd false.

An interface the machine lacks (missing back-end or driver, no kernel support for socketcan,
no such channel, a bridge that does not answer) raises `BusError` naming the interface, the
channel and what to do.
"""

from __future__ import annotations

import errno
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import can
from can.util import cast_from_string, load_environment_config, load_file_config
from cdrpr.drivers.budget import DEFAULT_BITRATE, BusTiming
from cdrpr.drivers.config import BusSettings

DEFAULT_INTERFACE = "virtual"
DEFAULT_VIRTUAL_CHANNEL = "cdrpr"
_KEYS = ("interface", "channel", "bitrate", "fd", "data_bitrate")


class BusError(RuntimeError):
    """The CAN bus cannot be opened (or used); the message says which and what to do."""


@dataclass(frozen=True)
class ResolvedBus:
    """The settings a bus is opened with, and where each came from."""

    interface: str
    channel: str | int | None
    bitrate: int
    fd: bool
    data_bitrate: int | None
    receive_own_messages: bool
    options: dict[str, Any]
    sources: dict[str, str] = field(default_factory=dict)

    @property
    def timing(self) -> BusTiming:
        return BusTiming(self.bitrate, self.fd, self.data_bitrate if self.fd else None)

    def describe(self) -> str:
        return f"interface {self.interface!r}, channel {self.channel!r}"

    def to_dict(self) -> dict[str, Any]:
        return {"interface": self.interface, "channel": self.channel, "bitrate": self.bitrate,
                "fd": self.fd, "data_bitrate": self.data_bitrate,
                "receive_own_messages": self.receive_own_messages, "sources": self.sources}


def _python_can_sources(use: bool) -> list[tuple[str, Callable[[], dict[str, Any]]]]:
    if not use:
        return []
    return [("can.rc", lambda: dict(can.rc)),
            ("environment", lambda: load_environment_config()),
            ("python-can config file", lambda: load_file_config())]


def resolve(settings: BusSettings, *, python_can_config: bool = True) -> ResolvedBus:
    """Merge the settings with python-can's config sources and the defaults."""
    values: dict[str, Any] = {}
    sources: dict[str, str] = {}
    for key in _KEYS:
        v = getattr(settings, key)
        if v is not None:
            values[key], sources[key] = v, "config"
    extra: dict[str, Any] = {}
    for name, load in _python_can_sources(python_can_config):
        if all(k in values for k in _KEYS):
            break
        try:
            cfg = load()
        except (ValueError, OSError) as exc:  # e.g. CAN_CONFIG that is not JSON
            raise BusError(f"python-can {name}: unreadable ({exc})") from exc
        if "bustype" in cfg and not cfg.get("interface"):
            cfg["interface"] = cfg["bustype"]
        src_if = cfg.get("interface")
        if src_if and "interface" in values and src_if != values["interface"]:
            continue  # that source configures another adapter: its channel does not apply
        for key, val in cfg.items():
            if key == "bustype":
                continue
            val = cast_from_string(val) if isinstance(val, str) else val
            if key in _KEYS:
                if key not in values and val not in (None, ""):
                    values[key], sources[key] = val, name
            elif key not in extra:
                extra[key] = val
    interface = values.get("interface", DEFAULT_INTERFACE)
    sources.setdefault("interface", "default")
    if not isinstance(interface, str) or interface not in can.VALID_INTERFACES:
        raise BusError(f"CAN interface {interface!r} (from {sources['interface']}) is not a "
                       f"python-can interface; known: {', '.join(sorted(can.VALID_INTERFACES))}")
    channel = values.get("channel")
    if channel is None and interface == "virtual":
        channel, sources["channel"] = DEFAULT_VIRTUAL_CHANNEL, "default"
    sources.setdefault("channel", "back-end default")
    bitrate = _as_int(values.get("bitrate", DEFAULT_BITRATE), "bitrate", sources)
    sources.setdefault("bitrate", "default")
    fd = values.get("fd", False)
    fd = fd not in (0, False, "0", "false", "False")
    sources.setdefault("fd", "default")
    dbr = values.get("data_bitrate")
    dbr = _as_int(dbr, "data_bitrate", sources) if dbr is not None else None
    if dbr is not None and dbr < bitrate:
        raise BusError(f"data_bitrate {dbr} must be >= bitrate {bitrate}")
    options = {k: v for k, v in extra.items() if k not in ("receive_own_messages",)}
    options.update(settings.options)
    return ResolvedBus(interface=interface, channel=channel, bitrate=bitrate, fd=fd,
                       data_bitrate=dbr if fd else None,
                       receive_own_messages=settings.receive_own_messages, options=options,
                       sources=sources)


def _as_int(v: Any, key: str, sources: dict[str, str]) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or int(v) != v or v <= 0:
        raise BusError(f"CAN {key} {v!r} (from {sources.get(key, 'default')}) must be a "
                       "positive integer (bit/s)")
    return int(v)


def _advice(r: ResolvedBus, exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    if r.interface == "socketcan" and code == errno.EAFNOSUPPORT:
        return ("this kernel has no SocketCAN (AF_CAN) support; on a rig load the can and "
                "can_raw modules; without CAN hardware use interface 'virtual', or for two "
                "processes the python-can-remote bridge (interface 'remote')")
    if r.interface == "socketcan" and code in (errno.ENODEV, errno.ENXIO):
        return (f"there is no network device {r.channel!r}; list them with `ip link`, or "
                f"create a virtual one: `ip link add dev {r.channel} type vcan && ip link set "
                f"up {r.channel}`")
    if r.interface == "remote" and isinstance(exc, (ConnectionError, OSError)):
        return ("no python-can-remote server answers there; start one with `python -m "
                "can_remote -i virtual -c NAME -H 127.0.0.1 -p PORT`")
    if isinstance(exc, can.CanInterfaceNotImplementedError) or isinstance(exc, NameError):
        return (f"the python-can back-end for {r.interface!r} or its vendor driver is not "
                "installed on this machine; install it, or choose another interface "
                "(--interface, can.interface in the YAML, or CAN_INTERFACE)")
    if isinstance(exc, OSError) and "library" in str(exc):
        return (f"the vendor library of {r.interface!r} is not installed on this machine; "
                "install the adapter's driver, or choose another interface (--interface, "
                "can.interface in the YAML, or CAN_INTERFACE)")
    return ("check that the adapter is connected and the channel exists, or choose another "
            "interface (--interface, can.interface in the YAML, or CAN_INTERFACE)")


def open_bus(settings: BusSettings, *, python_can_config: bool = True) -> can.BusABC:
    """Open the configured bus (see the module docstring for the precedence)."""
    r = resolve(settings, python_can_config=python_can_config)
    kwargs: dict[str, Any] = dict(r.options)
    kwargs["receive_own_messages"] = r.receive_own_messages
    if r.interface != "remote":  # the bridge client takes no bit timing
        kwargs["bitrate"] = r.bitrate
        if r.fd:
            kwargs["fd"] = True
            if r.data_bitrate is not None:
                kwargs["data_bitrate"] = r.data_bitrate
    try:
        return can.Bus(interface=r.interface, channel=r.channel, **kwargs)
    except Exception as exc:  # back-ends raise OSError, CanError, NameError, ValueError, ...
        raise BusError(f"cannot open CAN {r.describe()}: {type(exc).__name__}: {exc} — "
                       f"{_advice(r, exc)}") from exc
