"""Bus health in the run: a lockstep run whose controller-side bus reports error frames (the
SocketCAN layout) or a python-can ``bus.state`` that changes mid-run. Error passive is an event
the report repeats as a warning; bus off stops the run with a reason naming the bus state; the
report's ``bus`` block says what was seen."""

from __future__ import annotations

from typing import Any

import can
import pytest
from cdrpr.tools.config_loader import Config, load_config
from cdrpr.tools.service import ControllerChoice
from cdrpr.tools.session import make_report, run_lockstep

# linux/can/error.h, written out here as an independent check
CAN_ERR_CRTL, CAN_ERR_BUSOFF, CAN_ERR_CNT = 0x004, 0x040, 0x200
CRTL_TX_PASSIVE = 0x20
SYNC = 0x080
PASSIVE_AT, OFF_AT = 150, 250      # SYNCs sent (tracking starts at cycle 106)


class FaultyController(can.BusABC):
    """The hardware's bus wrapped: after the ``at``-th SYNC it sent, its receive hands over
    the error frames of ``errors[at]`` first (what a SocketCAN controller would report)."""

    def __init__(self, inner: Any, errors: dict[int, list[can.Message]]) -> None:
        self.inner = inner
        self.errors = errors
        self.syncs = 0
        self._queued: list[can.Message] = []
        super().__init__(channel="faulty")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        if msg.arbitration_id == SYNC and not msg.is_extended_id:
            self.syncs += 1
            self._queued += self.errors.get(self.syncs, [])

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._queued:
            return self._queued.pop(0), False
        return self.inner.recv(timeout), False


class StateBus(FaultyController):
    """An interface with python-can's ``bus.state`` (as ixxat has): bus off from ``off_at``."""

    off_at = OFF_AT

    @property
    def state(self) -> can.BusState:
        return can.BusState.ERROR if self.syncs >= self.off_at else can.BusState.ACTIVE


def error_frame(classes: int, crtl: int = 0, tec: int = 0, rec: int = 0) -> can.Message:
    return can.Message(arbitration_id=classes, is_extended_id=False, is_error_frame=True,
                       data=bytes([0, crtl, 0, 0, 0, 0, tec, rec]))


@pytest.fixture(scope="module")
def cfg() -> Config:
    return load_config()


def _run(cfg: Config, wrap: Any) -> dict[str, Any]:
    def configure(loop: Any, emu: Any) -> None:
        loop.hardware.bus = wrap(loop.hardware.bus)

    result = run_lockstep(cfg, ControllerChoice(trajectory="hold"), 1.0, configure=configure)
    return make_report(cfg, result, trajectory="hold", duration_s=1.0, rate_hz=200.0)


def test_error_passive_is_an_event_and_bus_off_a_safe_stop(cfg: Config) -> None:
    errors = {PASSIVE_AT: [error_frame(CAN_ERR_CRTL | CAN_ERR_CNT, CRTL_TX_PASSIVE, 130, 4)],
              OFF_AT: [error_frame(CAN_ERR_BUSOFF)]}
    report = _run(cfg, lambda bus: FaultyController(bus, errors))
    assert report["exit"] == "safe_stop"
    assert report["reason"].startswith("bus_off: CAN bus bus off")
    kinds = [(e["kind"], e["t"]) for e in report["events"]]
    passive = [t for k, t in kinds if k == "bus_error_passive"]
    assert passive == [pytest.approx((PASSIVE_AT - 1) * 0.005)]      # cycle k = SYNC k + 1
    assert "TEC 130, REC 4" in next(e["detail"] for e in report["events"]
                                    if e["kind"] == "bus_error_passive")
    assert any(w.split(": ", 1)[1].startswith("bus_error_passive") for w in report["warnings"])
    assert kinds[-1][0] == "stopped"
    bus = report["bus"]
    assert bus["interface"] == "virtual" and bus["state"] == "bus_off"
    assert bus["error_frames"] == 2 and bus["tx_errors"] == 130 and bus["bus_off_count"] == 1
    assert [t["kind"] for t in bus["transitions"]] == ["bus_error_passive", "bus_off"]
    assert [t["cycle"] for t in bus["transitions"]] == [PASSIVE_AT - 1, OFF_AT - 1]
    # error frames go to the bus health, not into the frame statistics as foreign frames
    assert report["frames"]["errors"]["unknown_id"] == 0


def test_bus_state_error_is_polled_and_stops(cfg: Config) -> None:
    report = _run(cfg, lambda bus: StateBus(bus, {}))
    assert report["exit"] == "safe_stop" and report["reason"].startswith("bus_off: ")
    bus = report["bus"]
    assert bus["state_polled"] and bus["error_frames"] == 0
    (off,) = bus["transitions"]
    # polled every 20 cycles: found at the first poll after the state changed
    assert off["trip"] and OFF_AT - 1 <= off["cycle"] < OFF_AT - 1 + 20
