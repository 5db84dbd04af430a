"""A bus opened to listen only: python-can's receive-only (silent) mode where the interface
has one, and a wrapper that refuses every send whatever the interface.

A CAN controller in normal mode acknowledges every frame it receives and sends error flags:
even a program that sends nothing takes part in the bus. In listen-only (silent, monitor)
mode the controller does neither. python-can spells that mode per interface (`SILENT`);
SocketCAN sets it on the link, not the socket (``ip link set can0 type can bitrate 1000000
listen-only on``), and a software bus (virtual, the python-can-remote bridge) has no
controller to silence. `open_listen_only` says which case applies.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import can
from cdrpr.drivers.bus import open_bus, resolve
from cdrpr.drivers.config import BusSettings

#: python-can keyword arguments that open an interface's controller in listen-only mode
SILENT: dict[str, dict[str, Any]] = {
    "pcan": {"state": can.BusState.PASSIVE},
    "systec": {"state": can.BusState.PASSIVE},
    "kvaser": {"driver_mode": False},            # canlib.DRIVER_MODE_SILENT
    "vector": {"listen_only": True},
    "slcan": {"listen_only": True},
    "nixnet": {"listen_only": True},
    "cantact": {"monitor": True},
    "seeedstudio": {"operation_mode": "silent"},
}
_NOT_SILENT = {
    "socketcan": "the socket cannot be made receive-only: nothing is sent, but the adapter "
                 "still acknowledges frames unless the link is in listen-only mode (`sudo ip "
                 "link set can0 type can bitrate 1000000 listen-only on`, then `ip link set "
                 "can0 up`)",
    "virtual": "a software bus: nothing is sent, and there is no controller to silence",
    "remote": "a bridge to another process's bus: nothing is sent; the server's own adapter "
              "is in whatever mode the server opened it",
}


class ReceiveOnlyBus(can.BusABC):
    """Wraps a bus; every ``send`` raises (nothing can reach the wire through it)."""

    def __init__(self, inner: can.BusABC) -> None:
        self.inner = inner
        super().__init__(channel=inner.channel_info)
        self.channel_info = f"receive-only {inner.channel_info}"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError(f"receive-only bus: refusing to send 0x"
                                    f"{msg.arbitration_id:03X}")

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), True     # the inner bus already filtered

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


@dataclasses.dataclass(frozen=True)
class ListenOnly:
    bus: ReceiveOnlyBus
    interface: str
    channel: Any
    controller_silent: bool        # the adapter's controller itself was opened silent
    note: str

    def to_dict(self) -> dict[str, Any]:
        return {"interface": self.interface, "channel": self.channel,
                "controller_silent": self.controller_silent, "note": self.note}


def open_listen_only(settings: BusSettings) -> ListenOnly:
    """Open the configured bus receive-only (see the module docstring); raises `BusError`."""
    r = resolve(settings)
    silent = SILENT.get(r.interface)
    if silent is not None:
        settings = dataclasses.replace(settings, options={**settings.options, **silent})
        note = (f"opened in the {r.interface} interface's listen-only mode "
                f"({', '.join(f'{k}={v}' for k, v in silent.items())}): the controller "
                "neither acknowledges nor sends")
    else:
        note = _NOT_SILENT.get(r.interface, f"python-can's {r.interface!r} interface has no "
                                            "listen-only option: nothing is sent, but the "
                                            "adapter may acknowledge frames")
    inner = open_bus(settings)
    return ListenOnly(ReceiveOnlyBus(inner), r.interface, r.channel, silent is not None, note)
