"""The ``canopen`` section: the shipped PDO set, its budget (docs/can.md), bad keys named."""

from __future__ import annotations

import copy
from typing import Any

import pytest
from cdrpr.config import config_path
from cdrpr.config.schema import ConfigError, load_yaml
from cdrpr.drivers.budget import BusTiming, canopen_budget
from cdrpr.drivers.canopen_config import canopen_config_of, parse_canopen_config

DOC = load_yaml(config_path("prototype.yaml"))


def _with(path: str, value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(DOC)
    node: Any = doc
    keys = path.split(".")
    for k in keys[:-1]:
        node = node[k]
    node[keys[-1]] = value
    return doc


def test_shipped_section() -> None:
    cfg = parse_canopen_config(DOC, config_path("prototype.yaml").parent)
    nodes = cfg.nodes()
    assert len(nodes) == 24
    assert [n for n, r in nodes if r.role == "drive"] == list(range(1, 9))
    assert [n for n, r in nodes if r.role == "encoder"] == list(range(0x11, 0x19))
    assert [n for n, r in nodes if r.role == "tension"] == list(range(0x21, 0x29))
    drive = cfg.roles["drive"]
    assert drive.mode == 10
    rpdo, tpdo = drive.pdos
    assert [e.mapping_value for e in rpdo.entries] == [0x60400010, 0x60710010]
    assert rpdo.cob_id(3) == 0x203 and tpdo.cob_id(3) == 0x183
    assert (tpdo.transmission, tpdo.inhibit_ms, tpdo.event_ms) == (255, 10, 100)
    assert cfg.roles["tension"].pdos[0].entries[0].mapping_value == 0x91300120
    assert canopen_config_of({}) == cfg      # a config without the section: the shipped one


def test_budget_arithmetic_of_docs_can_md() -> None:
    cfg = parse_canopen_config(DOC)
    b = canopen_budget(cfg, 200.0)
    # SYNC with counter 65 bits + 24 PDOs of 4 bytes at 95 bits
    assert b.cycle_frame_bits == 65 + 24 * 95 == 2345
    # heartbeats (24 nodes and the controller) 25 x 65 bits x 5 Hz + drive status 8 x 95 bits
    # x 100 Hz (inhibit 10 ms)
    assert b.periodic_bits_per_s == 25 * 65 * 5 + 8 * 95 * 100 == 84_125
    assert b.bus_load == pytest.approx((200 * 2345 + 84_125) / 1e6) == 0.553125
    assert b.ok and b.max_rate_hz == pytest.approx((600_000 - 84_125) / 2345)
    # drive status every cycle instead: over the limit (the design notes' 61.9 % row, with
    # a 1-byte SYNC and the heartbeats on top)
    doc = _with("canopen.devices.drive.pdos.tpdo1",
                {"map": [0x6041, 0x6077], "transmission": 1})
    over = canopen_budget(parse_canopen_config(doc), 200.0)
    assert over.cycle_frame_bits == 65 + 32 * 95
    assert not over.ok
    assert canopen_budget(cfg, 200.0, BusTiming(500_000)).bus_load > 0.6


@pytest.mark.parametrize(("path", "value", "message"), [
    ("canopen.devices.encoder.pdos.tpdo1.map", [0x6003], "may not be mapped"),
    ("canopen.devices.encoder.pdos.tpdo1.map", ["0x7000"], "0x7000 is not in the encoder EDS"),
    ("canopen.devices.drive.pdos.rpdo1.map", [0x6041], "read-only"),
    ("canopen.devices.drive.pdos.tpdo1.transmission", 250, "tpdo1.transmission"),
    ("canopen.devices.drive.pdos.tpdo1.inhibit_ms", 0, "needs an inhibit time"),
    ("canopen.devices.tension.pdos.tpdo1.map", ["0x9130"], "no sub-index 0"),
    ("canopen.devices.tension.pdos.tpdo2", {"map": ["0x9130:1"], "transmission": 1},
     "has no tpdo2"),
    ("canopen.devices.encoder.nodes", [1, 0x12, 0x13, 0x14, 0x15, 0x16, 0x17, 0x18],
     "node 0x01 is also a drive"),
    ("canopen.devices.encoder.eds", "nowhere.eds", "EDS file not found"),
    ("canopen.devices.drive.vendor_id", "maxon", "canopen.devices.drive.vendor_id"),
    ("canopen.heartbeat_consumer_ms", 100, "must exceed heartbeat_producer_ms"),
    ("canopen.sync_counter_overflow", 1, "2..240"),
    ("canopen.devices.drive.colour", 1, "canopen.devices.drive.colour: unknown key"),
])
def test_bad_values_are_named(path: str, value: Any, message: str) -> None:
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        parse_canopen_config(_with(path, value))


def test_can_map_reports_the_pdo_set(capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from cdrpr.tools.cli import main

    assert main(["can-map", "--no-frames"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["canopen"]["bus_load"] == pytest.approx(0.553125)
    assert doc["canopen"]["ok"] is True
    # at 230 Hz the PDO set does not fit: exit 2 with the arithmetic
    assert main(["can-map", "--no-frames", "--rate", "230"]) == 2
    captured = capsys.readouterr()
    assert json.loads(captured.out)["canopen"]["ok"] is False
    assert "error: the CANopen PDO set: loop rate 230 Hz" in captured.err


def test_sixteen_winches_are_48_valid_distinct_ids_and_the_emulated_network_builds_them(
        ) -> None:
    """m = 16, the shipped id scheme (drives from 0x01, encoders 0x11, load cells 0x21):
    0x01-0x10, 0x11-0x20, 0x21-0x30 — CANopen ids, no two alike, and no COB-ID of one node
    (TPDO1, RPDO1, EMCY, SDO, heartbeat) on another's; the emulated prototype builds all 48."""
    import numpy as np
    from cdrpr.sim.canopen_slave import SlaveNetwork
    from cdrpr.sim.devices import Devices, DeviceTiming

    doc = {"canopen": copy.deepcopy(DOC["canopen"])}
    for role, first in (("drive", 0x01), ("encoder", 0x11), ("tension", 0x21)):
        doc["canopen"]["devices"][role]["nodes"] = list(range(first, first + 16))
    cfg = parse_canopen_config(doc, config_path("prototype.yaml").parent)
    ids = [n for n, _ in cfg.nodes()]
    assert len(ids) == len(set(ids)) == 48 and min(ids) >= 1 and max(ids) == 0x30
    assert cfg.controller_node_id not in ids
    cobs = [base + n for n in ids for base in (0x080, 0x180, 0x200, 0x580, 0x600, 0x700)]
    assert len(cobs) == len(set(cobs)) and 0x080 not in cobs and 0x000 not in cobs
    dev = Devices(cfg.roles["drive"].nodes, DeviceTiming.of(10), np.full(16, 1e-4))
    net = SlaveNetwork(cfg, dev, 2000.0, lambda: np.zeros(16))
    assert sorted(net.nodes) == ids
    assert {net.nodes[n].winch for n in cfg.roles["tension"].nodes} == set(range(16))
    # one more drive than encoders: the counts must agree, the reader says which
    doc["canopen"]["devices"]["drive"]["nodes"] = list(range(1, 18))
    with pytest.raises(ConfigError, match=r"nodes: must have 17 entries"):
        parse_canopen_config(doc, config_path("prototype.yaml").parent)
