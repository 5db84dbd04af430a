"""Test rig: an in-process lockstep emulator on its own virtual channel, commissioned as
`cdrpr run` commissions it (`drivers.commission`), and a PDO client playing the master."""

from __future__ import annotations

import contextlib
import dataclasses
import uuid
from collections.abc import Iterator
from typing import Any

import can
import numpy as np
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import CanopenConfig, canopen_config_of
from cdrpr.drivers.commission import commission
from cdrpr.sim.bus_client import CycleAnswer, PdoClient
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


def network(cfg: Config) -> CanopenConfig:
    """The config's CANopen network, with an SDO timeout a loaded host keeps."""
    return dataclasses.replace(canopen_config_of(cfg.raw, cfg.path.parent), sdo_timeout_s=2.0)


@contextlib.contextmanager
def rig(**kwargs: Any) -> Iterator[tuple[Emulator, PdoClient]]:
    """A started lockstep emulator, commissioned, every node started, and a client that
    knows when a cycle is answered."""
    cfg = kwargs.pop("cfg", None) or config()
    channel = f"test-{uuid.uuid4().hex}"
    emu_bus = can.Bus(interface="virtual", channel=channel)
    cli_bus = can.Bus(interface="virtual", channel=channel)
    try:
        kwargs.setdefault("lockstep", True)
        emu = Emulator.from_config(cfg, emu_bus, **kwargs)
        co = network(cfg)
        with emu:
            report = commission(cli_bus, co)
            assert report.ok, [n.problem for n in report.nodes if not n.ok]
            client = PdoClient(cli_bus, co, answered=lambda k: emu.wait_for_cycle(k, 10.0))
            client.start()
            while cli_bus.recv(0.05) is not None:     # commissioning's answers
                pass
            yield emu, client
    finally:
        emu_bus.shutdown()
        cli_bus.shutdown()


def enable_and_hold(emu: Emulator, client: PdoClient, cycles: int) -> list[CycleAnswer]:
    """SHUTDOWN before SYNC 0, then ENABLE_OPERATION with the static torques every cycle."""
    torques = emu.plant.static_torques()
    client.command([0.0] * len(torques), cia402.SHUTDOWN)
    return [client.cycle(torques, cia402.ENABLE_OPERATION) for _ in range(cycles)]


def expected_counts(emu: Emulator, paid_out: np.ndarray) -> np.ndarray:
    r = emu.robot
    return np.rint((paid_out - r.length_at_zero) / r.metres_per_count).astype(np.int64)


def statuses(answer: CycleAnswer, drives: tuple[int, ...]) -> dict[int, tuple[int, int]]:
    """The drives' TPDO1 in a window: winch → (statusword, torque actual ‰)."""
    out = {}
    for node, datas in answer.of(0x180).items():
        if node in drives:
            d = datas[-1]
            out[drives.index(node)] = (int.from_bytes(d[:2], "little"),
                                       int.from_bytes(d[2:4], "little", signed=True))
    return out


def emcys(answer: CycleAnswer) -> list[tuple[int, int, int]]:
    """The EMCY frames of a window: (node, error code, error register)."""
    return [(node, int.from_bytes(d[:2], "little"), d[2])
            for node, datas in answer.of(0x080).items() for d in datas if len(d) == 8]


def heartbeats(answer: CycleAnswer) -> dict[int, int]:
    """The heartbeats of a window: node → NMT state."""
    return {node: datas[-1][0] for node, datas in answer.of(0x700).items()}
