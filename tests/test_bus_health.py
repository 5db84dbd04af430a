"""Bus health (drivers/bus_health.py): SocketCAN-layout error frames crafted on python-can's
virtual bus, received as the hardware read receives them, and the events and trip they make."""

from __future__ import annotations

import ctypes
import tracemalloc
import uuid

import can
import pytest
from cdrpr.drivers import bus_health
from cdrpr.drivers.bus_health import (
    EVENT_ERROR_ACTIVE,
    EVENT_ERROR_PASSIVE,
    EVENT_WARNING,
    TRIP_BUS_OFF,
    BusErrorState,
    BusHealth,
    decode_error_frame,
)

# linux/can/error.h, written out here as an independent check
CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_BUSOFF = 0x004, 0x008, 0x040
CAN_ERR_BUSERROR, CAN_ERR_RESTARTED, CAN_ERR_CNT = 0x080, 0x100, 0x200
CRTL_RX_WARNING, CRTL_TX_PASSIVE, CRTL_ACTIVE = 0x04, 0x20, 0x40
PROT_STUFF, PROT_TX = 0x04, 0x80


def error_frame(classes: int, crtl: int = 0, prot: int = 0, tec: int = 0,
                rec: int = 0) -> can.Message:
    return can.Message(arbitration_id=classes, is_extended_id=False, is_error_frame=True,
                       data=bytes([0, crtl, prot, 0, 0, 0, tec, rec]))


class Wire:
    """A sender and a receiver on one fresh virtual channel; `cycle` receives what is queued
    (error frames to the health watch, as a hardware read does) and checks once."""

    def __init__(self) -> None:
        channel = f"test-{uuid.uuid4().hex}"
        self.tx = can.Bus(interface="virtual", channel=channel)
        self.rx = can.Bus(interface="virtual", channel=channel)
        self.health = BusHealth(self.rx, "virtual")
        self.data_frames = 0

    def cycle(self, k: int) -> bus_health.HealthFinding | None:
        while (msg := self.rx.recv(timeout=0.0)) is not None:
            if msg.is_error_frame:
                self.health.on_error_frame(msg)
            else:
                self.data_frames += 1
        return self.health.check(k)

    def close(self) -> None:
        self.tx.shutdown()
        self.rx.shutdown()


@pytest.fixture()
def wire():
    w = Wire()
    yield w
    w.close()


def test_decode_socketcan_error_frame() -> None:
    f = decode_error_frame(CAN_ERR_CRTL | CAN_ERR_PROT | CAN_ERR_CNT,
                           bytes([0, CRTL_TX_PASSIVE, PROT_STUFF | PROT_TX, 0, 0, 0, 130, 7]))
    assert f.classes == ("controller", "protocol", "counters")
    assert f.controller == ("tx_passive",) and f.protocol == ("stuff", "on_tx")
    assert (f.tx_errors, f.rx_errors) == (130, 7)
    assert f.state == BusErrorState.ERROR_PASSIVE
    assert "TEC 130, REC 7" in f.describe()
    g = decode_error_frame(CAN_ERR_BUSERROR | CAN_ERR_PROT, bytes([0, 0, PROT_STUFF, 0, 0, 0,
                                                                    99, 99]))
    assert g.state is None and g.tx_errors is None            # no CNT class: no counters
    assert decode_error_frame(CAN_ERR_BUSOFF, b"").state == BusErrorState.BUS_OFF
    assert decode_error_frame(CAN_ERR_RESTARTED, bytes(8)).state == BusErrorState.ERROR_ACTIVE


def test_error_passive_is_an_event_bus_off_a_trip(wire: Wire) -> None:
    wire.tx.send(can.Message(arbitration_id=0x181, data=bytes(4), is_extended_id=False))
    assert wire.cycle(0) is None
    for _ in range(3):                                  # bus errors alone change no state
        wire.tx.send(error_frame(CAN_ERR_BUSERROR | CAN_ERR_PROT, prot=PROT_STUFF))
    assert wire.cycle(1) is None
    assert wire.health.class_counts["bus_error"] == 3 and wire.health.error_frames == 3
    wire.tx.send(error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CRTL_RX_WARNING, tec=3, rec=97))
    w = wire.cycle(2)
    assert w is not None and w.kind == EVENT_WARNING and not w.trip
    wire.tx.send(error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CRTL_TX_PASSIVE, tec=128, rec=97))
    p = wire.cycle(3)
    assert p is not None and (p.kind, p.trip, p.cycle) == (EVENT_ERROR_PASSIVE, False, 3)
    assert "error passive" in p.detail and "TEC 128, REC 97" in p.detail
    wire.tx.send(error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, crtl=CRTL_TX_PASSIVE, tec=140, rec=97))
    assert wire.cycle(4) is None                        # still passive: nothing new
    assert wire.health.tx_errors == 140
    wire.tx.send(error_frame(CAN_ERR_BUSOFF))
    off = wire.cycle(5)
    assert off is not None and (off.kind, off.trip) == (TRIP_BUS_OFF, True)
    assert TRIP_BUS_OFF == "bus_off" and "bus off" in off.detail
    wire.tx.send(error_frame(CAN_ERR_RESTARTED))
    back = wire.cycle(6)
    assert back is not None and back.kind == EVENT_ERROR_ACTIVE and not back.trip
    assert wire.health.bus_off_count == 1 and wire.data_frames == 1
    doc = wire.health.to_dict()
    assert doc["state"] == "error_active" and doc["classes"]["bus_off"] == 1
    assert [f["kind"] for f in doc["transitions"]] == [EVENT_WARNING, EVENT_ERROR_PASSIVE,
                                                    TRIP_BUS_OFF, EVENT_ERROR_ACTIVE]


def test_bus_off_and_restart_within_one_cycle_still_trips(wire: Wire) -> None:
    wire.tx.send(error_frame(CAN_ERR_CRTL, crtl=CRTL_TX_PASSIVE))
    wire.tx.send(error_frame(CAN_ERR_BUSOFF))
    wire.tx.send(error_frame(CAN_ERR_RESTARTED))
    f = wire.cycle(0)
    assert f is not None and f.trip and f.kind == TRIP_BUS_OFF   # commands were lost
    assert wire.health.state == BusErrorState.ERROR_ACTIVE
    assert wire.cycle(1) is None


def test_error_frames_of_other_interfaces_are_counted_not_decoded() -> None:
    h = BusHealth(None, "pcan")
    h.on_error_frame(error_frame(CAN_ERR_BUSOFF))
    assert h.error_frames == 1 and h.check(0) is None and h.state == BusErrorState.ERROR_ACTIVE
    assert h.to_dict()["error_frames_decoded"] is False


class _StateBus(can.BusABC):
    """A bus whose interface reports python-can's BusState (as ixxat does)."""

    def __init__(self) -> None:
        super().__init__(channel="x")
        self.reported = can.BusState.ACTIVE

    @property
    def state(self) -> can.BusState:
        return self.reported

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise can.CanOperationError("not here")

    def _recv_internal(self, timeout: float | None):
        return None, False


def test_bus_state_polled_where_the_interface_has_it() -> None:
    bus = _StateBus()
    h = BusHealth(bus, "ixxat", state_poll_cycles=10)
    assert h.state_polled and h.check(0) is None
    bus.reported = can.BusState.ERROR
    assert h.check(5) is None                             # next poll at cycle 10
    f = h.check(10)
    assert f is not None and f.trip and f.kind == TRIP_BUS_OFF
    bus.reported = can.BusState.PASSIVE                   # listen-only mode, not an error
    f = h.check(20)
    assert f is not None and f.kind == EVENT_ERROR_ACTIVE
    assert h.check(30) is None
    assert not BusHealth(can.Bus(interface="virtual", channel="x"), "virtual").state_polled


def test_the_common_cycle_allocates_nothing(wire: Wire) -> None:
    h = wire.health
    h.check(0)
    tracemalloc.start()
    try:
        for k in range(1, 20_001):
            h.check(k)
        snap = tracemalloc.take_snapshot()
    finally:
        tracemalloc.stop()
    mine = snap.filter_traces([tracemalloc.Filter(True, bus_health.__file__)])
    assert sum(s.size for s in mine.statistics("filename")) == 0


def test_health_of_names_the_interface_under_the_wrappers() -> None:
    from cdrpr.drivers.listen_only import ReceiveOnlyBus
    from cdrpr.drivers.virtual import FastVirtualBus

    inner = FastVirtualBus(channel=f"test-{uuid.uuid4().hex}")
    try:
        wrapped = ReceiveOnlyBus(inner)
        assert bus_health.interface_of(wrapped) == "virtual"
        h = bus_health.health_of(wrapped)
        assert h.interface == "virtual" and h.decodes and not h.state_polled
        assert h.to_dict()["source"].startswith("none: the virtual bus has no CAN controller")
        polled = bus_health.health_of(ReceiveOnlyBus(_StateBus()))
        assert polled.state_polled and polled.interface == "unknown"
        assert "bus.state every 20 cycles" in polled.source
        assert "counted (not decoded" in polled.source
    finally:
        inner.shutdown()


class _PcanLike(_StateBus):
    """pcan's shape: ``state`` is the mode it was opened in, ``status()`` the controller's
    PCAN-Basic status (a ctypes value, as PCANBasic.GetStatus returns it)."""

    def __init__(self) -> None:
        super().__init__()
        self.code = 0

    def status(self) -> ctypes.c_uint:
        return ctypes.c_uint(self.code)


def test_pcan_status_says_all_four_states() -> None:
    bus = _PcanLike()
    h = BusHealth(bus, "pcan", state_poll_cycles=1)
    assert h.check(0) is None and "bus.status() every 1 cycles" in h.source
    bus.code = 0x00008 | 0x00004                              # BUSHEAVY | BUSLIGHT
    assert h.check(1).kind == EVENT_WARNING
    bus.code = 0x40000                                        # BUSPASSIVE
    assert h.check(2).kind == EVENT_ERROR_PASSIVE
    bus.code = 0x00010                                        # BUSOFF
    f = h.check(3)
    assert f.trip and f.kind == TRIP_BUS_OFF and h.bus_off_count == 1
    bus.code = 0
    assert h.check(4).kind == EVENT_ERROR_ACTIVE and h.check(5) is None
