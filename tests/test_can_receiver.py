"""CycleReceiver: lengths and tensions per cycle, fresh masks, ages, and every kind of bad or
late frame counted per device and never applied."""

from __future__ import annotations

import can
import numpy as np
import pytest
from cdrpr.drivers import cia402
from cdrpr.drivers.codec import Codec, ErrorKind
from cdrpr.drivers.frames import FrameMap
from cdrpr.drivers.receiver import NEVER, CycleReceiver

MPC = np.array([1e-4, 1e-4, 2e-4, 1e-4, 1e-4, 1e-4, 1e-4, -1e-4])
L0 = np.array([1.0, 1.1, 1.2, 1.3, 1.4, 1.5, 1.6, 1.7])


def heartbeat_of(rx, node_id: int) -> tuple[int, int, int]:  # type: ignore[no-untyped-def]
    """(frames seen, last NMT state or -1, age in cycles) of ``node_id`` from the snapshot."""
    s = rx.heartbeat_nodes.index(node_id)
    return (int(rx.heartbeat_seen[s]), int(rx.heartbeat_state[s]), int(rx.heartbeat_age[s]))


@pytest.fixture(scope="module")
def codec() -> Codec:
    return Codec(FrameMap.load(), np.full(8, 5.0), np.full(8, 120.0), 0.03)


@pytest.fixture()
def rx(codec: Codec) -> CycleReceiver:
    return CycleReceiver(codec, MPC, L0)


def feed_cycle(rx: CycleReceiver, codec: Codec, k: int, counts: np.ndarray,
               tensions: np.ndarray, skip: tuple[str, int] | None = None) -> None:
    rx.start_cycle(k)
    for i in range(8):
        if skip != ("enc", i):
            rx.feed(codec.encoder(i, int(counts[i]), k & 0xFF))
        if skip != ("ten", i):
            rx.feed(codec.tension(i, float(tensions[i]), k & 0xFF))


def test_a_full_cycle_gives_lengths_and_tensions(rx: CycleReceiver, codec: Codec) -> None:
    counts = np.array([100, -200, 300, 0, 5, 6, 7, 8000])
    tensions = np.array([10.0, 20.5, 30.25, 5.0, 0.0, -1.5, 99.99, 300.0])
    feed_cycle(rx, codec, 0, counts, tensions, skip=("ten", 7))
    assert not rx.complete()
    rx.feed(codec.tension(7, 300.0, 0))
    assert rx.complete()
    np.testing.assert_allclose(rx.lengths, L0 + MPC * counts, rtol=0, atol=1e-12)
    np.testing.assert_allclose(rx.tensions, tensions, rtol=0, atol=1e-9)
    assert rx.encoder_fresh.all() and rx.tension_fresh.all()
    assert (rx.encoder_age == 0).all() and (rx.tension_age == 0).all()
    assert rx.stats.to_dict()["received"]["encoder"] == 8
    assert sum(rx.stats.to_dict()["errors"].values()) == 0


def test_missing_frames_age_and_are_flagged(rx: CycleReceiver, codec: Codec) -> None:
    c = np.arange(8) * 10
    t = np.full(8, 20.0)
    feed_cycle(rx, codec, 10, c, t)
    feed_cycle(rx, codec, 11, c + 1, t, skip=("enc", 3))
    assert not rx.complete()
    assert rx.missing() == ([3], [])
    assert not rx.encoder_fresh[3] and rx.encoder_age[3] == 1
    assert rx.lengths[3] == pytest.approx(L0[3] + MPC[3] * 30)  # the previous value stays
    feed_cycle(rx, codec, 12, c + 2, t, skip=("enc", 3))
    assert rx.encoder_age[3] == 2
    feed_cycle(rx, codec, 13, c + 3, t)
    assert rx.complete() and rx.encoder_age[3] == 0
    stats = rx.stats
    assert stats.errors[ErrorKind.COUNTER_GAP][0x14] == 1
    assert stats.missed[0x14] == 2
    assert stats.to_dict()["per_device"] == {"ENC_4": {"counter_gap": 1, "missed_cycles": 2}}


def test_ages_of_devices_never_heard(rx: CycleReceiver) -> None:
    rx.start_cycle(0)
    assert (rx.encoder_age >= NEVER).all() and (rx.status_age >= NEVER).all()
    assert (rx.heartbeat_age >= NEVER).all() and (rx.drive_states == -1).all()
    assert np.isnan(rx.lengths).all()


def test_older_future_and_duplicate_frames_are_dropped(rx: CycleReceiver, codec: Codec) -> None:
    rx.start_cycle(300)                                   # SYNC carries 300 & 0xFF = 44
    rx.feed(codec.encoder(0, 1, 43))                      # answers the previous SYNC
    rx.feed(codec.encoder(0, 2, 45))                      # answers a SYNC not sent yet
    rx.feed(codec.encoder(0, 3, 44))
    rx.feed(codec.encoder(0, 4, 44))                      # a second frame this cycle
    assert rx.counts[0] == 3
    e = rx.stats.errors
    assert e[ErrorKind.OLDER_CYCLE][0x11] == 1
    assert e[ErrorKind.FUTURE_CYCLE][0x11] == 1
    assert e[ErrorKind.DUPLICATE][0x11] == 1


def test_wrap_of_the_8_bit_counter(rx: CycleReceiver, codec: Codec) -> None:
    c, t = np.zeros(8, dtype=int), np.full(8, 10.0)
    for k in range(250, 262):
        feed_cycle(rx, codec, k, c + k, t)
        assert rx.complete(), k
    assert rx.stats.total(ErrorKind.COUNTER_GAP) == 0
    assert rx.counts[0] == 261


def test_device_error_status_is_not_applied(rx: CycleReceiver, codec: Codec) -> None:
    rx.start_cycle(1)
    rx.feed(codec.tension(2, 50.0, 1, status=cia402.STATUS_ERROR))
    assert not rx.tension_fresh[2] and np.isnan(rx.tensions[2])
    assert rx.tension_status[2] == cia402.STATUS_ERROR
    rx.feed(codec.tension(2, 51.0, 1, status=cia402.STATUS_WARNING))  # valid, with a warning
    assert rx.tension_fresh[2] and rx.tensions[2] == pytest.approx(51.0)
    assert rx.tension_status[2] == cia402.STATUS_WARNING
    rx.start_cycle(2)
    rx.feed(codec.tension(2, 52.0, 2))
    assert rx.tension_status[2] == 0
    assert rx.stats.errors[ErrorKind.DEVICE_ERROR][0x23] == 1


def test_invalid_frames_are_counted_per_device(rx: CycleReceiver) -> None:
    rx.start_cycle(5)
    bad = [
        can.Message(arbitration_id=0x191, data=b"\x00" * 5, is_extended_id=False),
        can.Message(arbitration_id=0x1A2, data=(31000).to_bytes(2, "little") + b"\x05\x00",
                    is_extended_id=False),
        can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False),
        can.Message(arbitration_id=0x555, data=b"\x00", is_extended_id=False),
        can.Message(arbitration_id=0x191, data=b"\x00" * 6, is_extended_id=True),
        can.Message(arbitration_id=0x281, data=b"", is_extended_id=False, is_remote_frame=True),
    ]
    for m in bad:
        rx.feed(m)
    d = rx.stats.to_dict()
    assert d["per_device"]["ENC_1"] == {"wrong_length": 1}
    assert d["per_device"]["TENS_2"] == {"out_of_range": 1}
    assert d["per_device"]["DRIVE_1"] == {"not_data": 1}
    assert d["unknown_ids"] == {"0x555": 2, "0x191": 1}
    assert d["errors"]["unknown_id"] == 3
    assert not rx.encoder_fresh.any() and not rx.tension_fresh.any()


def test_status_heartbeat_emcy_and_foreign_master(rx: CycleReceiver, codec: Codec) -> None:
    rx.start_cycle(20)
    rx.feed(codec.drive_status(3, cia402.DriveState.OPERATION_ENABLED, 1.25, 0, 18))
    assert rx.drive_states[3] == 4 and rx.drive_torques[3] == pytest.approx(1.25)
    assert rx.status_age[3] == 2 and rx.status_fresh[3]
    rx.feed(codec.heartbeat(0x12, cia402.NmtState.OPERATIONAL))
    assert heartbeat_of(rx, 0x12) == (1, 5, 0)
    rx.feed(codec.emcy(0x04, cia402.ERROR_COMMAND_TIMEOUT, 0x11, b"\x07"))
    assert rx.emcy_count == 1
    ev = rx.emcy_events[-1]
    assert (ev.cycle, ev.node_id, ev.error_code, ev.register) == (20, 4, 0x8250, 0x11)
    rx.start_cycle(25)
    assert rx.status_age[3] == 7 and not rx.status_fresh[3]
    assert heartbeat_of(rx, 0x12)[2] == 5
    rx.feed(codec.sync(25))
    rx.feed(codec.drive_command(1, 0.5, cia402.ENABLE_OPERATION, 25))
    assert rx.stats.to_dict()["errors"]["unexpected"] == 2


def test_start_cycle_must_increase(rx: CycleReceiver) -> None:
    rx.start_cycle(3)
    with pytest.raises(ValueError, match="must be greater than the previous 3"):
        rx.start_cycle(3)


def test_random_traffic_never_crashes_and_never_yields_garbage(rx: CycleReceiver,
                                                                codec: Codec) -> None:
    rng = np.random.default_rng(7)
    ids = np.array([*sorted(codec.frame_map.by_id), 0x123, 0x7FF, 0x000])
    for k in range(400):
        rx.start_cycle(k)
        for _ in range(30):
            fid = int(rng.choice(ids))
            n = int(rng.integers(0, 9))
            data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            rx.feed(can.Message(arbitration_id=fid, data=data, is_extended_id=False))
        for i in range(8):
            rx.feed(codec.encoder(i, k, k & 0xFF))
            rx.feed(codec.tension(i, 10.0, k & 0xFF))
        # random frames can only be accepted if they pass every check; lengths stay finite
        assert np.isfinite(rx.lengths).all()
        assert (rx.tensions >= -50).all() and (rx.tensions <= 300).all()
    assert rx.stats.total(ErrorKind.WRONG_LENGTH) > 0


def test_fast_sensor_path_accepts_exactly_what_the_codec_accepts(rx: CycleReceiver,
                                                                  codec: Codec) -> None:
    """The receiver validates encoder/tension frames inline; it must agree with decode()."""
    from cdrpr.drivers.codec import DecodeError

    rng = np.random.default_rng(11)
    fm = codec.frame_map
    ids = [*fm.encoder_ids, *fm.tension_ids]
    seen = {True: 0, False: 0}
    for k in range(3000):
        rx.start_cycle(k)
        fid = ids[k % 16]
        n = 6 if fid in fm.encoder_ids else 4
        size = n if rng.random() < 0.9 else int(rng.integers(0, 9))
        data = bytearray(rng.integers(0, 256, size, dtype=np.uint8).tobytes())
        if size == n:
            data[n - 2] = k & 0xFF                       # answers this cycle
            if rng.random() < 0.5:
                data[n - 1] &= 0x02                      # mostly valid status
            if rng.random() < 0.5:
                data[n - 3] = 0                          # mostly in range
        msg = can.Message(arbitration_id=fid, data=data, is_extended_id=False)
        try:
            d = codec.decode(msg)
            expect = not d.status & cia402.STATUS_ERROR  # type: ignore[union-attr]
        except DecodeError:
            expect = False
        before = rx.stats.received[1] + rx.stats.received[2]
        rx.feed(msg)
        accepted = rx.stats.received[1] + rx.stats.received[2] > before
        assert accepted == expect, (hex(fid), bytes(data).hex())
        seen[accepted] += 1
        if accepted:
            i = ids.index(fid) % 8
            if fid in fm.encoder_ids:
                assert rx.counts[i] == d.counts  # type: ignore[union-attr]
            else:
                assert rx.tensions[i] == d.tension_n  # type: ignore[union-attr]
    assert seen[True] > 300 and seen[False] > 300, seen
