"""The cyclic PDO layout and codecs (drivers/pdo_layout.py, drivers/pdo_codec.py): built from
the configured mapping and the EDS data types, round trips, ranges, bad frames."""

from __future__ import annotations

import copy
import math
import struct

import numpy as np
import pytest
from cdrpr.config import DEFAULT_CONFIG, config_path
from cdrpr.config.schema import ConfigError, load_yaml
from cdrpr.drivers import cia402
from cdrpr.drivers.canopen_config import canopen_config_of, parse_canopen_config
from cdrpr.drivers.pdo_codec import (
    DecodeError,
    DeviceScales,
    EncodeError,
    PdoCodec,
    PdoError,
    tension_scale,
    window_from_tensions,
)
from cdrpr.drivers.pdo_layout import build_layout

CFG = canopen_config_of({})
LAYOUT = build_layout(CFG)
M = LAYOUT.n
RADIUS = 0.03
T_MIN, T_MAX = [5.0] * M, [200.0] * M


def _codec(**kw: object) -> PdoCodec:
    scales = kw.pop("scales", DeviceScales((4000,) * M, (1000,) * M, (2,) * M,
                                           (0x00210000,) * M))
    lo, hi = window_from_tensions(T_MIN, T_MAX, RADIUS)
    args = dict(metres_per_count=[1e-4] * M, length_at_zero=[0.5] * M, torque_min_nm=lo,
                torque_max_nm=hi, tension_range=(-50.0, 500.0))
    args.update(kw)
    return PdoCodec(LAYOUT, scales, **args)  # type: ignore[arg-type]


def _doc() -> dict:
    return copy.deepcopy(load_yaml(config_path(DEFAULT_CONFIG)))


def test_layout_of_the_shipped_pdo_set() -> None:
    assert M == 8
    enc, ten, st, cmd = (LAYOUT.encoders[2], LAYOUT.tensions[2], LAYOUT.statuses[2],
                         LAYOUT.commands[2])
    assert (enc.cob_id, enc.fmt, enc.length) == (0x193, "<I", 4)
    assert (ten.cob_id, ten.fmt, ten.objects) == (0x1A3, "<i", ((0x9130, 1),))
    assert (st.cob_id, st.fmt, st.objects) == (0x183, "<Hh", ((0x6041, 0), (0x6077, 0)))
    assert (cmd.cob_id, cmd.fmt, cmd.objects) == (0x203, "<Hh", ((0x6040, 0), (0x6071, 0)))
    assert LAYOUT.tension_channel == 1
    assert LAYOUT.node_names[0x13] == "encoder 3" and LAYOUT.node_names[0x7F] == "controller"
    assert LAYOUT.node_names[0x24] == "tension sensor 4"
    assert len(LAYOUT.heartbeat_nodes) == 24 and LAYOUT.sync_counter_overflow == 240


@pytest.mark.parametrize("edit, message", [
    (lambda d: d["canopen"]["devices"]["encoder"]["pdos"].pop("tpdo1"),
     "no TPDO maps 0x6004"),
    (lambda d: d["canopen"]["devices"]["tension"]["pdos"]["tpdo1"].update(transmission=2),
     "tension.pdos.tpdo1.transmission: the AI process value must come every SYNC"),
    (lambda d: d["canopen"]["devices"]["drive"]["pdos"]["rpdo1"].update(map=[0x6040]),
     "one RPDO must map exactly 0x6040"),
    (lambda d: d["canopen"]["devices"]["drive"]["pdos"].pop("tpdo1"),
     "no TPDO maps 0x6041"),
])
def test_layout_refuses_what_the_controller_cannot_run_on(edit, message) -> None:
    doc = _doc()
    edit(doc)
    try:
        cfg = parse_canopen_config(doc, config_path(DEFAULT_CONFIG).parent)
    except ConfigError as exc:      # the EDS check may refuse it first (also a named key)
        pytest.fail(f"the section itself was refused: {exc}")
    with pytest.raises(ConfigError, match=message):
        build_layout(cfg)


def test_controller_node_id_and_range_keys() -> None:
    doc = _doc()
    doc["canopen"]["controller_node_id"] = 0x13
    with pytest.raises(ConfigError, match="controller_node_id: 0x13 is also a encoder"):
        parse_canopen_config(doc, config_path(DEFAULT_CONFIG).parent)
    doc = _doc()
    doc["canopen"]["devices"]["tension"]["range"] = [10, 5]
    with pytest.raises(ConfigError, match=r"tension.range: must be \[low, high\]"):
        parse_canopen_config(doc, config_path(DEFAULT_CONFIG).parent)
    assert CFG.controller_node_id == 0x7F and CFG.roles["tension"].range == (-50.0, 500.0)
    assert CFG.roles["encoder"].range == (0.0, 20.0)


def test_encoder_length_model_with_preset_and_wrap() -> None:
    c = _codec()
    dec = c.encoders[4]
    assert dec(struct.pack("<I", 1000)) == 0.5                      # at the preset: zero
    assert dec(struct.pack("<I", 1000 + 12345)) == pytest.approx(0.5 + 1.2345)
    assert dec(struct.pack("<I", 900)) == pytest.approx(0.5 - 0.01)
    # below the preset the U32 wraps: still counts before zero, not 4e9 counts
    low = _codec(scales=DeviceScales((4000,) * M, (0,) * M, (2,) * M, (0x00210000,) * M))
    assert low.encoders[0](struct.pack("<I", 0xFFFFFFFF)) == pytest.approx(0.5 - 1e-4)
    # a length outside the configured range is no reading
    ranged = _codec(length_range=(0.0, 20.0))
    assert ranged.encoders[1](struct.pack("<I", 1000 + 10_000)) == pytest.approx(1.5)
    for raw in (0x80000000, 1000 + 200_000, (1000 - 6000) & 0xFFFFFFFF):   # -214 km, 20.5, -0.1 m
        with pytest.raises(DecodeError) as exc:
            ranged.encoders[1](struct.pack("<I", raw))
        assert exc.value.kind is PdoError.OUT_OF_RANGE and "encoder 2" in str(exc.value)


def test_tension_decimals_unit_and_range() -> None:
    c = _codec()
    assert c.tensions[0](struct.pack("<i", 12345)) == pytest.approx(123.45)
    assert c.tensions[7](struct.pack("<i", -4999)) == pytest.approx(-49.99)
    with pytest.raises(DecodeError) as exc:
        c.tensions[1](struct.pack("<i", 50001))
    assert exc.value.kind is PdoError.OUT_OF_RANGE and "tension sensor 2" in str(exc.value)
    assert tension_scale(0x03210000, 0, "x") == 1000.0          # kN, no decimals
    assert tension_scale(0x00210000, 3, "x") == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="tension sensor 3: 0x6131 unit 0x00220000 is not "
                       "newtons"):
        _codec(scales=DeviceScales((4000,) * M, (0,) * M, (2,) * M,
                                   (0x00210000,) * 2 + (0x00220000,) + (0x00210000,) * 5))


def test_statusword_masks_give_the_state() -> None:
    for state in cia402.DriveState:
        word = cia402.statusword(state)
        assert cia402.state_of_statusword(word) == state
        # bits outside the masks (voltage enabled, warning, remote, manufacturer) do not matter
        assert cia402.state_of_statusword(word ^ 0xFF90) == state
    c = _codec()
    state, word, torque = c.statuses[3](struct.pack("<Hh", 0x0237, 500))
    assert (state, word) == (cia402.DriveState.OPERATION_ENABLED, 0x0237)
    assert torque == pytest.approx(500 * 4.0e-3)                 # 500 ‰ of 4 N·m
    assert cia402.state_of_statusword(0x0001) == cia402.NO_STATE
    with pytest.raises(DecodeError) as exc:
        c.statuses[0](struct.pack("<Hh", 0x0001, 0))
    assert exc.value.kind is PdoError.OUT_OF_RANGE and "matches no CiA 402 state" in str(
        exc.value)


@pytest.mark.parametrize("which", ["encoders", "tensions", "statuses"])
@pytest.mark.parametrize("data", [b"", b"\x00\x00\x00", b"\x00" * 5, b"\x00" * 8])
def test_wrong_length_is_never_decoded(which: str, data: bytes) -> None:
    with pytest.raises(DecodeError) as exc:
        getattr(_codec(), which)[0](data)
    assert exc.value.kind is PdoError.WRONG_LENGTH


def test_command_round_trip_and_quantisation() -> None:
    c = _codec()
    rng = np.random.default_rng(3)
    lo, hi = c.windows_nm[0]
    for torque in rng.uniform(lo, hi, 200):
        cw, raw = struct.unpack("<Hh", c.command(0, float(torque), cia402.ENABLE_OPERATION))
        assert cw == cia402.ENABLE_OPERATION
        wire = raw * 4000e-6                                     # ‰ of 4000 mN·m
        assert abs(wire - torque) <= 2e-3 + 1e-12                # half a 4 mN·m step
        assert lo <= wire <= hi                                  # stepped inwards
    # the window's edges encode inside it (rounding steps inwards)
    _, raw = struct.unpack("<Hh", c.command(1, 5.0 * RADIUS, cia402.ENABLE_OPERATION))
    assert raw * 4e-3 >= 5.0 * RADIUS - 1e-9
    _, raw = struct.unpack("<Hh", c.command(1, 200.0 * RADIUS, cia402.ENABLE_OPERATION))
    assert raw * 4e-3 <= 200.0 * RADIUS + 1e-9


def test_command_outside_the_window_cannot_be_encoded() -> None:
    c = _codec()
    for bad in (0.0, 4.9 * RADIUS, 201 * RADIUS, math.nan, math.inf, -1.0):
        with pytest.raises(EncodeError, match=r"drive 3: torque .* outside its window "
                           r"\[0\.15, 6\] N·m"):
            c.command(2, bad, cia402.ENABLE_OPERATION)
    # torque 0 with a controlword that is not enable operation: a disable frame
    assert c.command(2, 0.0, cia402.DISABLE_OPERATION) == struct.pack("<Hh", 0x07, 0)
    assert c.command(2, 0.0, cia402.SHUTDOWN) == struct.pack("<Hh", 0x06, 0)
    with pytest.raises(EncodeError, match=r"drive 1: controlword must be 0\.\.0xFFFF with bits "
                       "4-6 clear"):
        c.command(0, 1.0, 0x1F)
    with pytest.raises(EncodeError, match="controlword"):
        c.command(0, 1.0, 0x10000)


def test_window_must_fit_the_torque_object() -> None:
    with pytest.raises(ValueError, match=r"drive 1: torque window .* exceeds the ±32767 ‰"):
        _codec(scales=DeviceScales((100,) + (4000,) * (M - 1), (0,) * M, (2,) * M,
                                   (0x00210000,) * M))
    with pytest.raises(ValueError, match="drive 2: rated torque 0x6076 is 0"):
        _codec(scales=DeviceScales((4000, 0) + (4000,) * (M - 2), (0,) * M, (2,) * M,
                                   (0x00210000,) * M))


def test_sync_carries_the_counter_1_to_overflow() -> None:
    c = _codec()
    assert [c.sync_data(k) for k in (0, 1, 239, 240, 241)] == [b"\x01", b"\x02", b"\xf0",
                                                               b"\x01", b"\x02"]
