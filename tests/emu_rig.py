"""Test rig: an in-process lockstep emulator on its own virtual channel and a bus client."""

from __future__ import annotations

import contextlib
import dataclasses
import uuid
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.sim.bus_client import BusClient, CycleAnswer
from cdrpr.sim.emulator import Emulator
from cdrpr.tools.config_loader import Config, load_config

_CFG: Config | None = None


def config(*, brake: bool | None = None) -> Config:
    """The shipped config; ``brake`` overrides ``emulator.drive.holding_brake`` (tests of a
    falling platform need the drums free whatever the shipped default is)."""
    global _CFG
    if _CFG is None:
        _CFG = load_config()
    if brake is None or brake == _CFG.emulator.drive.holding_brake:
        return _CFG
    drive = dataclasses.replace(_CFG.emulator.drive, holding_brake=brake)
    return dataclasses.replace(_CFG, emulator=dataclasses.replace(_CFG.emulator, drive=drive))


@contextlib.contextmanager
def rig(**kwargs: Any) -> Iterator[tuple[Emulator, BusClient]]:
    """A started lockstep emulator and a client that knows when a cycle is answered."""
    cfg = kwargs.pop("cfg", None) or config()
    channel = f"test-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    cli_bus = can.Bus(interface="virtual", channel=channel)
    try:
        kwargs.setdefault("lockstep", True)
        emu = Emulator.from_config(cfg, emu_bus, **kwargs)
        client = BusClient(cli_bus, emu.codec, answered=lambda k: emu.wait_for_cycle(k, 10.0))
        with emu:
            yield emu, client
    finally:
        emu_bus.shutdown()
        cli_bus.shutdown()


def enable_and_hold(emu: Emulator, client: BusClient, cycles: int) -> list[Any]:
    """SHUTDOWN before SYNC 0, then ENABLE_OPERATION with the static torques every cycle."""
    torques = emu.plant.static_torques()
    for i in range(8):
        client.bus.send(emu.codec.drive_command(i, 0.0, cia402.SHUTDOWN, 0))
    return [client.cycle(torques, cia402.ENABLE_OPERATION) for _ in range(cycles)]


def expected_counts(emu: Emulator, paid_out: np.ndarray) -> np.ndarray:
    r = emu.robot
    return np.rint((paid_out - r.length_at_zero) / r.metres_per_count).astype(np.int64)


def of_kind(answer: CycleAnswer, kind: type) -> list[Any]:
    """The frames of one kind among a cycle's other (not sensor) frames."""
    return [d for d in answer.other if isinstance(d, kind)]
