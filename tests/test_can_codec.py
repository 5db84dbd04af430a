"""The frame map and the struct codecs: round trips, agreement with cantools bit for bit,
strict encoding, every invalid-frame class detected, random frames never crash a decoder."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.codec import (
    Codec,
    DecodeError,
    DriveCommandFrame,
    DriveStatusFrame,
    EmcyFrame,
    EncodeError,
    EncoderFrame,
    ErrorKind,
    HeartbeatFrame,
    SyncFrame,
    TensionFrame,
)
from cdrpr.drivers.frames import FrameKind, FrameMap, FrameMapError, Timing
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

TMIN, TMAX, R = 5.0, 120.0, 0.03


@pytest.fixture(scope="module")
def fm() -> FrameMap:
    return FrameMap.load()


@pytest.fixture(scope="module")
def codec(fm: FrameMap) -> Codec:
    return Codec(fm, np.full(8, TMIN), np.full(8, TMAX), R)


def cantools_decode(fm: FrameMap, msg: can.Message) -> dict[str, float]:
    return fm.db.decode_message(msg.arbitration_id, bytes(msg.data), decode_choices=False)


# -- the map -----------------------------------------------------------------------------
def test_map_ids_follow_the_canopen_layout(fm: FrameMap) -> None:
    assert fm.sync_id == 0x080
    assert fm.drive_node_ids == tuple(range(1, 9))
    assert fm.encoder_node_ids == tuple(range(0x11, 0x19))
    assert fm.tension_node_ids == tuple(range(0x21, 0x29))
    assert fm.controller_node_id == 0x7F
    assert fm.encoder_ids == tuple(0x180 + n for n in range(0x11, 0x19))
    assert fm.tension_ids == tuple(0x180 + n for n in range(0x21, 0x29))
    assert fm.drive_cmd_ids == tuple(0x200 + n for n in range(1, 9))
    assert fm.drive_status_ids == tuple(0x280 + n for n in range(1, 9))
    assert fm.heartbeat_ids["drive"] == tuple(0x700 + n for n in range(1, 9))
    assert fm.heartbeat_ids["controller"] == 0x77F
    assert fm.emcy_ids["encoder"] == tuple(0x080 + n for n in range(0x11, 0x19))
    assert len(fm.heartbeat_node_ids) == 25 and len(fm.emcy_node_ids) == 25
    # no id is used twice
    assert len(fm.by_id) == len(fm.frames) == 1 + 4 * 8 + 25 + 25


def test_map_timing_and_lengths(fm: FrameMap) -> None:
    per_cycle = [f for f in fm.frames if f.timing is Timing.PER_CYCLE]
    assert len(per_cycle) == 25
    assert {f.kind for f in per_cycle} == {FrameKind.SYNC, FrameKind.ENCODER,
                                           FrameKind.TENSION, FrameKind.DRIVE_CMD}
    for f in fm.frames:
        assert f.length == fm.lengths[f.kind]
        if f.kind is FrameKind.DRIVE_STATUS:
            assert f.timing is Timing.PERIODIC and f.period_s == pytest.approx(0.1)
        if f.kind is FrameKind.HEARTBEAT:
            assert f.timing is Timing.PERIODIC and f.period_s == pytest.approx(0.2)
        if f.kind is FrameKind.EMCY:
            assert f.timing is Timing.ON_EVENT


def test_cantools_dump_shows_the_map(fm: FrameMap) -> None:
    out = subprocess.run([sys.executable, "-m", "cantools", "dump", str(fm.path)],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for name in ("SYNC", "ENCODER_8", "TENSION_1", "DRIVE_CMD_3", "DRIVE_STATUS_5",
                 "HEARTBEAT_CONTROLLER", "EMCY_TENS_8", "OPERATION_ENABLED", "QUICK_STOP"):
        assert name in out.stdout


def _mutated(tmp_path: Path, fm: FrameMap, old: str, new: str) -> Path:
    text = fm.path.read_text()
    assert old in text
    p = tmp_path / "bad.dbc"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize(("old", "new", "needle"), [
    ("BO_ 401 ENCODER_1: 6 ENC_1", "BO_ 401 ENCODER_1: 8 ENC_1", "length must be 6"),
    ('BA_ "NodeId" BU_ ENC_1 17;', 'BA_ "NodeId" BU_ ENC_1 26;', r"id must be 0x09A \(0x080"),
    (" SG_ Cycle : 0|8@1+ ", " SG_ Cycle : 7|8@0+ ", "SYNC .*little-endian"),
    (" SG_ Tension : 0|16@1- ", " SG_ Tension : 0|16@1+ ", "must be 0|16@1-"),
    (" SG_ Cycle : 32|8@1+ (1,0)", " SG_ Cycle : 32|8@1+ (2,0)", "scale must be 1"),
    ('BA_ "NodeId" BU_ ENC_3 19;', 'BA_ "NodeId" BU_ ENC_3 18;', "also used by"),
])
def test_a_dbc_that_differs_from_the_codecs_is_refused(tmp_path: Path, fm: FrameMap, old: str,
                                                       new: str, needle: str) -> None:
    with pytest.raises(FrameMapError, match=needle):
        FrameMap.load(_mutated(tmp_path, fm, old, new))


def test_missing_dbc_is_named(tmp_path: Path) -> None:
    with pytest.raises(FrameMapError, match="not found"):
        FrameMap.load(tmp_path / "nope.dbc")


# -- round trips, agreement with cantools ------------------------------------------------
def test_every_frame_type_round_trips_and_agrees_with_cantools(fm: FrameMap,
                                                               codec: Codec) -> None:
    cases: list[tuple[can.Message, object, dict[str, float]]] = [
        (codec.sync(201), SyncFrame(201), {"Cycle": 201}),
        (codec.encoder(2, -123456, 7, cia402.STATUS_WARNING), EncoderFrame(2, -123456, 7, 2),
         {"Counts": -123456, "Cycle": 7, "Status": 2}),
        (codec.tension(7, 42.37, 255), TensionFrame(7, 4237 * 0.01, 255, 0),
         {"Tension": 42.37, "Cycle": 255, "Status": 0}),
        (codec.drive_command(0, 1.2, cia402.ENABLE_OPERATION, 9),
         DriveCommandFrame(0, 1200 * 0.001, 0x0F, 9),
         {"TargetTorque": 1.2, "CW_SwitchOn": 1, "CW_EnableVoltage": 1, "CW_QuickStop": 1,
          "CW_EnableOperation": 1, "CW_Reserved": 0, "CW_FaultReset": 0, "Cycle": 9}),
        (codec.drive_command(5, 0.0, cia402.FAULT_RESET, 0),
         DriveCommandFrame(5, 0.0, 0x80, 0),
         {"TargetTorque": 0.0, "CW_SwitchOn": 0, "CW_EnableVoltage": 0, "CW_QuickStop": 0,
          "CW_EnableOperation": 0, "CW_Reserved": 0, "CW_FaultReset": 1, "Cycle": 0}),
        (codec.drive_status(4, cia402.DriveState.FAULT, -2.5, cia402.ERROR_COMMAND_TIMEOUT, 3),
         DriveStatusFrame(4, 7, -2500 * 0.001, 0x8250, 3),
         {"State": 7, "ActualTorque": -2.5, "ErrorCode": 0x8250, "Cycle": 3}),
        (codec.heartbeat(0x7F, cia402.NmtState.OPERATIONAL), HeartbeatFrame(0x7F, 5),
         {"NmtState": 5, "Toggle": 0}),
        (codec.emcy(0x23, cia402.ERROR_SENSOR, 0x81, b"\x01\x02"),
         EmcyFrame(0x23, 0x7300, 0x81, b"\x01\x02\x00\x00\x00"),
         {"ErrorCode": 0x7300, "ErrorRegister": 0x81, "MfrData": 0x0201}),
    ]
    for msg, decoded, values in cases:
        assert not msg.is_extended_id
        assert codec.decode(msg) == decoded
        assert cantools_decode(fm, msg) == pytest.approx(values)
        m = fm.message(msg.arbitration_id)
        assert m.encode(values) == bytes(msg.data), m.name  # bit for bit
        assert len(msg.data) == m.length == msg.dlc


@settings(max_examples=600, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(i=st.integers(0, 7), counts=st.integers(-2**31 + 1, 2**31 - 1), cycle=st.integers(0, 255),
       status=st.integers(0, 3), tension=st.floats(-50, 300), torque=st.floats(-30, 30),
       state=st.integers(0, 7), err=st.integers(0, 0xFFFF), ctl=st.integers(0, 255))
def test_random_values_encode_like_cantools(fm: FrameMap, i: int, counts: int, cycle: int,
                                            status: int, tension: float, torque: float,
                                            state: int, err: int, ctl: int) -> None:
    wide = Codec(fm, np.full(8, -1000.0), np.full(8, 1000.0), R)
    ctl &= ~cia402.CW_RESERVED
    msgs = [
        (wide.encoder(i, counts, cycle, status),
         {"Counts": counts, "Cycle": cycle, "Status": status}),
        (wide.tension(i, tension, cycle, status),
         {"Tension": round(tension / 0.01) * 0.01, "Cycle": cycle, "Status": status}),
        (wide.drive_command(i, torque, ctl, cycle),
         {"TargetTorque": round(torque / 0.001) * 0.001, "CW_SwitchOn": ctl & 1,
          "CW_EnableVoltage": ctl >> 1 & 1, "CW_QuickStop": ctl >> 2 & 1,
          "CW_EnableOperation": ctl >> 3 & 1, "CW_Reserved": 0, "CW_FaultReset": ctl >> 7,
          "Cycle": cycle}),
        (wide.drive_status(i, state, torque, err, cycle),
         {"State": state, "ActualTorque": round(torque / 0.001) * 0.001, "ErrorCode": err,
          "Cycle": cycle}),
    ]
    for msg, values in msgs:
        m = fm.message(msg.arbitration_id)
        assert m.encode(values) == bytes(msg.data), m.name
        ours = codec_values(wide.decode(msg))
        theirs = cantools_decode(fm, msg)
        for key, v in ours.items():
            assert theirs[key] == pytest.approx(v, abs=1e-12), (m.name, key)


def codec_values(d: object) -> dict[str, float]:
    """Our decoded tuple in cantools' signal names."""
    if isinstance(d, EncoderFrame):
        return {"Counts": d.counts, "Cycle": d.cycle, "Status": d.status}
    if isinstance(d, TensionFrame):
        return {"Tension": d.tension_n, "Cycle": d.cycle, "Status": d.status}
    if isinstance(d, DriveCommandFrame):
        c = d.control
        return {"TargetTorque": d.torque_nm, "CW_SwitchOn": c & 1, "CW_EnableVoltage": c >> 1 & 1,
                "CW_QuickStop": c >> 2 & 1, "CW_EnableOperation": c >> 3 & 1,
                "CW_Reserved": c >> 4 & 7, "CW_FaultReset": c >> 7, "Cycle": d.cycle}
    if isinstance(d, DriveStatusFrame):
        return {"State": d.state, "ActualTorque": d.torque_nm, "ErrorCode": d.error_code,
                "Cycle": d.cycle}
    if isinstance(d, SyncFrame):
        return {"Cycle": d.cycle}
    if isinstance(d, HeartbeatFrame):
        return {"NmtState": d.nmt_state, "Toggle": 0}
    assert isinstance(d, EmcyFrame)
    return {"ErrorCode": d.error_code, "ErrorRegister": d.register,
            "MfrData": int.from_bytes(d.data, "little")}


# -- strict encoding -----------------------------------------------------------------------
def test_a_tension_outside_the_limits_cannot_be_encoded(codec: Codec) -> None:
    with pytest.raises(EncodeError, match=r"tension 4\.9 N .* outside the cable limits"):
        codec.drive_command(0, 4.9 * R, cia402.ENABLE_OPERATION, 0)
    with pytest.raises(EncodeError, match="DRIVE_CMD_3: tension 121"):
        codec.drive_command(2, 121 * R, cia402.ENABLE_OPERATION, 0)
    with pytest.raises(EncodeError, match="torque 0 is allowed only"):
        codec.drive_command(0, 0.0, cia402.ENABLE_OPERATION, 0)
    # a disable frame: torque 0 with the drive not in enable operation
    for ctl in (cia402.DISABLE_VOLTAGE, cia402.SHUTDOWN, cia402.SWITCH_ON, cia402.QUICK_STOP,
                cia402.FAULT_RESET):
        assert codec.decode(codec.drive_command(0, 0.0, ctl, 1)).torque_nm == 0.0
    # but a non-zero torque outside the window is refused whatever the controlword
    with pytest.raises(EncodeError):
        codec.drive_command(0, 0.01, cia402.SHUTDOWN, 0)


def test_quantisation_never_leaves_the_limits(fm: FrameMap) -> None:
    c = Codec(fm, np.full(8, 5.01), np.full(8, 119.99), R)
    lo = c.decode(c.drive_command(0, 5.01 * R, cia402.ENABLE_OPERATION, 0)).torque_nm / R
    hi = c.decode(c.drive_command(0, 119.99 * R, cia402.ENABLE_OPERATION, 0)).torque_nm / R
    assert 5.01 <= lo < 5.01 + 0.001 / R and 119.99 - 0.001 / R < hi <= 119.99


@pytest.mark.parametrize(("call", "needle"), [
    (lambda c: c.sync(256), "cycle must be 0..255"),
    (lambda c: c.sync(-1), "cycle must be 0..255"),
    (lambda c: c.sync(1.0), "cycle must be an integer"),
    (lambda c: c.encoder(8, 0, 0), "device index must be 0..7"),
    (lambda c: c.encoder(0, 2**31, 0), "counts 2147483648 outside"),
    (lambda c: c.encoder(0, 1.5, 0), "counts must be an integer"),
    (lambda c: c.encoder(0, 0, 0, status=4), "status must be 0..3"),
    (lambda c: c.tension(0, 300.01, 0), r"Tension 300\.01 N outside the frame range"),
    (lambda c: c.tension(0, float("nan"), 0), "must be finite"),
    (lambda c: c.tension(0, "5", 0), "must be a number"),
    (lambda c: c.drive_command(0, 1.0, 0x1F, 0), "bits 4-6 clear"),
    (lambda c: c.drive_command(0, 31.0, 0x0F, 0), "outside the frame range"),
    (lambda c: c.drive_status(0, 8, 0.0, 0), "CiA 402 state"),
    (lambda c: c.drive_status(0, 4, 0.0, 0x10000), "error code"),
    (lambda c: c.heartbeat(0x30, 5), "node id 48 is not in the frame map"),
    (lambda c: c.heartbeat(1, 3), "NMT state"),
    (lambda c: c.emcy(1, 0, 0, b"123456"), "at most 5 bytes"),
])
def test_every_encoder_validates(codec: Codec, call: object, needle: str) -> None:
    with pytest.raises(EncodeError, match=needle):
        call(codec)  # type: ignore[operator]


def test_numpy_scalars_are_accepted(codec: Codec) -> None:
    m = codec.encoder(np.int64(1), np.int32(-7), np.uint8(3), np.int64(0))
    assert codec.decode(m) == EncoderFrame(1, -7, 3, 0)
    assert codec.decode(codec.tension(0, np.float64(10.0), 1)).tension_n == pytest.approx(10)
    # the checked path (NumPy scalars) and the fast path (Python floats) give the same bytes
    for t in (5.0, 5.0001, 17.3333, 119.99999, 120.0):
        fast = codec.drive_command(3, t * R, cia402.ENABLE_OPERATION, 9)
        slow = codec.drive_command(np.int64(3), np.float64(t * R), np.uint8(0x0F), np.int16(9))
        assert bytes(fast.data) == bytes(slow.data)
        assert TMIN - 1e-9 <= codec.decode(fast).torque_nm / R <= TMAX + 1e-9


def test_a_tension_window_narrower_than_a_torque_step_is_refused(fm: FrameMap) -> None:
    lo = np.full(8, 5.0)
    hi = np.full(8, 120.0)
    lo[6], hi[6] = 5.01, 5.02  # torques 150.3..150.6 mN.m: no whole 1 mN.m step inside
    with pytest.raises(ValueError, match=r"drive 7: the tension window \[5.01, 5.02\] N"):
        Codec(fm, lo, hi, R)


# -- invalid frames --------------------------------------------------------------------------
def _raw(fid: int, data: bytes, **kw: bool) -> can.Message:
    return can.Message(arbitration_id=fid, data=data, is_extended_id=kw.pop("ext", False), **kw)


@pytest.mark.parametrize(("msg", "kind"), [
    (_raw(0x123, b"\x00"), ErrorKind.UNKNOWN_ID),
    (_raw(0x191, b"\x00" * 6, ext=True), ErrorKind.UNKNOWN_ID),
    (_raw(0x191, b"\x00" * 5), ErrorKind.WRONG_LENGTH),
    (_raw(0x191, b"\x00" * 8), ErrorKind.WRONG_LENGTH),
    (_raw(0x080, b""), ErrorKind.WRONG_LENGTH),
    (_raw(0x191, b"\x00\x00\x00\x80\x00\x00"), ErrorKind.OUT_OF_RANGE),   # counts -2**31
    (_raw(0x191, b"\x00\x00\x00\x00\x00\x04"), ErrorKind.OUT_OF_RANGE),   # status bit 2
    (_raw(0x1A1, (30001).to_bytes(2, "little") + b"\x00\x00"), ErrorKind.OUT_OF_RANGE),
    (_raw(0x1A1, (-5001).to_bytes(2, "little", signed=True) + b"\x00\x00"),
     ErrorKind.OUT_OF_RANGE),
    (_raw(0x201, b"\x00\x00\x10\x00"), ErrorKind.OUT_OF_RANGE),           # reserved CW bit
    (_raw(0x201, (30001).to_bytes(2, "little") + b"\x0f\x00"), ErrorKind.OUT_OF_RANGE),
    (_raw(0x281, b"\x08\x00\x00\x00\x00\x00"), ErrorKind.OUT_OF_RANGE),   # state 8
    (_raw(0x701, b"\x03"), ErrorKind.OUT_OF_RANGE),                       # NMT 3
    (_raw(0x701, b"\x85"), ErrorKind.OUT_OF_RANGE),                       # toggle bit set
    (_raw(0x191, b"", is_remote_frame=True), ErrorKind.NOT_DATA),
    (_raw(0x191, b"\x00" * 6, is_error_frame=True), ErrorKind.NOT_DATA),
])
def test_each_class_of_invalid_frame_is_detected(codec: Codec, msg: can.Message,
                                                 kind: ErrorKind) -> None:
    with pytest.raises(DecodeError) as exc:
        codec.decode(msg)
    assert exc.value.kind is kind
    assert f"0x{msg.arbitration_id:03X}" in str(exc.value)


_IDS = st.one_of(st.sampled_from(sorted(FrameMap.load().by_id)), st.integers(0, 0x7FF),
                 st.integers(0, 0x1FFFFFFF))


_FRAME = st.tuples(_IDS, st.binary(min_size=0, max_size=8), st.booleans(), st.booleans())
_BATCH = 25


@settings(max_examples=480, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(frames=st.lists(_FRAME, min_size=_BATCH, max_size=_BATCH))
def test_random_frames_never_crash_a_decoder(codec: Codec, fm: FrameMap,
                                             frames: list[tuple[int, bytes, bool, bool]]) -> None:
    """480 examples x 25 frames = 12 000 random ids, lengths and payloads."""
    for fid, data, ext, remote in frames:
        _check_random_frame(codec, fm, fid, data, ext, remote)


def _check_random_frame(codec: Codec, fm: FrameMap, fid: int, data: bytes, ext: bool,
                        remote: bool) -> None:
    msg = can.Message(arbitration_id=fid, data=data, is_extended_id=ext or fid > 0x7FF,
                      is_remote_frame=remote and not data)
    try:
        d = codec.decode(msg)
    except DecodeError as exc:
        assert isinstance(exc.kind, ErrorKind)
        return
    # accepted: the values are exactly what cantools reads, and inside the map's ranges
    info = fm.by_id[fid]
    assert not msg.is_extended_id and len(data) == info.length
    theirs = cantools_decode(fm, msg)
    for key, v in codec_values(d).items():
        assert theirs[key] == pytest.approx(v, abs=1e-12)
        sig = fm.signal(info.kind, key)
        if sig.scale == 1 and key not in ("MfrData",):
            assert sig.raw_min <= v <= sig.raw_max


def test_cantools_decodes_live_traffic_with_names(fm: FrameMap, codec: Codec) -> None:
    """`cantools decode` (the non-curses twin of `cantools monitor`) reads candump lines."""
    frames = [codec.encoder(0, 12345, 5), codec.drive_status(0, 4, 1.2, 0, 5),
              codec.drive_command(1, 0.0, cia402.QUICK_STOP, 5)]
    lines = "".join(f"  vcan0  {m.arbitration_id:03X}   [{m.dlc}]  "
                    f"{' '.join(f'{b:02X}' for b in m.data)}\n" for m in frames)
    out = subprocess.run([sys.executable, "-m", "cantools", "decode", str(fm.path)],
                         input=lines, capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    for needle in ("ENCODER_1(", "Counts: 12345", "State: OPERATION_ENABLED",
                   "ErrorCode: NO_ERROR", "DRIVE_CMD_2(", "CW_QuickStop: QUICK_STOP"):
        assert needle in out.stdout


def test_decoding_a_frames_fields_is_decoding_its_message(codec: Codec) -> None:
    """`decode_data` (the emulator's wall-clock loop: bytes from the wire) decodes and refuses
    exactly as `decode` does on the frame's message."""
    good = codec.drive_command(3, 1.5, 0x0F, 7)
    frames = [good, codec.sync(9),
              can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data)[:-1],
                          is_extended_id=False),
              can.Message(arbitration_id=good.arbitration_id, data=bytes(good.data),
                          is_extended_id=True),
              can.Message(arbitration_id=good.arbitration_id, is_remote_frame=True,
                          is_extended_id=False),
              can.Message(arbitration_id=0x7FE, data=b"\x00", is_extended_id=False)]
    for msg in frames:
        args = (msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                msg.is_remote_frame or msg.is_error_frame)
        try:
            want: object = codec.decode(msg)
        except DecodeError as exc:
            with pytest.raises(DecodeError) as got:
                codec.decode_data(*args)
            assert (got.value.kind, str(got.value)) == (exc.kind, str(exc))
        else:
            assert codec.decode_data(*args) == want
