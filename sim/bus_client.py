"""A minimal controller stand-in on the bus, for tests and benchmarks of the emulator: it sends
SYNC k, collects the answers (8 encoder + 8 tension frames of cycle k, anything else on the
side), and sends the 8 drive commands of the cycle. No control law, no safety logic.

`BusClient` speaks the frame map (`config/cdrpr.dbc`); `PdoClient` the CANopen PDOs of a
commissioned network (`drivers.commission`): a SYNC with its counter, the sensors' TPDOs of
its window, the drives' RPDOs (controlword, target torque ‰ of 0x6076).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can
from cdrpr.drivers.canopen_config import CanopenConfig
from cdrpr.drivers.codec import (
    Codec,
    Decoded,
    DecodeError,
    EncoderFrame,
    HeartbeatFrame,
    TensionFrame,
)

N = 8


@dataclass
class CycleAnswer:
    """What arrived for one SYNC."""

    cycle: int                                   # the client's un-wrapped cycle number
    counts: list[int | None] = field(default_factory=lambda: [None] * N)
    tensions: list[float | None] = field(default_factory=lambda: [None] * N)
    status: list[int] = field(default_factory=lambda: [0] * (2 * N))  # encoders, tensions
    stale: list[Decoded] = field(default_factory=list)    # sensor frames of other cycles
    other: list[Decoded] = field(default_factory=list)    # status, heartbeat, EMCY, ...
    bad: list[DecodeError] = field(default_factory=list)  # frames that do not decode

    @property
    def complete(self) -> bool:
        return all(c is not None for c in self.counts) and all(
            t is not None for t in self.tensions)

    def of_kind(self, kind: type) -> list[Decoded]:
        return [d for d in self.other if isinstance(d, kind)]


class BusClient:
    """Plays the controller's side of the frame map on ``bus``.

    ``answered(k)``: optional; returns True once the emulator has sent everything of cycle
    k (in-process: `Emulator.wait_for_cycle`), so an incomplete answer (a fault) is known
    at once instead of after ``timeout``.
    """

    def __init__(self, bus: can.BusABC, codec: Codec, *, timeout: float = 2.0,
                 answered: Callable[[int], bool] | None = None) -> None:
        self.bus = bus
        self.codec = codec
        self.timeout = timeout
        self.answered = answered
        self.k = 0
        self._sync_id = codec.frame_map.sync_id

    def wait_for_heartbeat(self, timeout: float = 10.0) -> list[Decoded]:
        """Frames until the first heartbeat arrives (the devices are up); raises on timeout."""
        seen: list[Decoded] = []
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            msg = self.bus.recv(0.05)
            if msg is None:
                continue
            d = self.codec.decode(msg)
            seen.append(d)
            if isinstance(d, HeartbeatFrame):
                return seen
        raise TimeoutError(f"no heartbeat within {timeout:g} s")

    def drain(self) -> list[can.Message]:
        out = []
        while (msg := self.bus.recv(0.0)) is not None:
            out.append(msg)
        return out

    def _take(self, msg: can.Message, ans: CycleAnswer) -> None:
        try:
            d = self.codec.decode(msg)
        except DecodeError as exc:
            ans.bad.append(exc)
            return
        raw = ans.cycle & 0xFF
        if isinstance(d, EncoderFrame):
            if d.cycle != raw:
                ans.stale.append(d)
            else:
                ans.counts[d.index] = d.counts
                ans.status[d.index] = d.status
        elif isinstance(d, TensionFrame):
            if d.cycle != raw:
                ans.stale.append(d)
            else:
                ans.tensions[d.index] = d.tension_n
                ans.status[N + d.index] = d.status
        else:
            ans.other.append(d)

    def sync(self) -> CycleAnswer:
        """Send SYNC k and collect its answer (until complete, answered, or the timeout)."""
        k = self.k
        self.k += 1
        ans = CycleAnswer(k)
        self.bus.send(self.codec.sync(k & 0xFF))
        deadline = time.monotonic() + self.timeout
        if self.answered is not None:
            if not self.answered(k):
                raise TimeoutError(f"cycle {k}: the emulator did not answer")
            for msg in self.drain():
                self._take(msg, ans)
            return ans
        while not ans.complete:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = self.bus.recv(left)
            if msg is None:
                break
            self._take(msg, ans)
        return ans

    def command(self, torques: Sequence[float], control: int | Sequence[int]) -> None:
        """The 8 drive commands answering the last SYNC."""
        raw = (self.k - 1) & 0xFF
        codec = self.codec
        ctl = [control] * N if isinstance(control, int) else list(control)
        for i in range(N):
            self.bus.send(codec.drive_command(i, float(torques[i]), ctl[i], raw))

    def cycle(self, torques: Sequence[float], control: int | Sequence[int]) -> CycleAnswer:
        """One full cycle: SYNC, its answer, then the commands."""
        ans = self.sync()
        self.command(torques, control)
        return ans


class PdoClient:
    """Plays the controller's side of the shipped PDO set on ``bus`` (module docstring):
    `start` puts every node in OPERATIONAL; `sync` sends SYNC with counter 1..overflow and
    collects the window's encoder (0x6004 counts, preset 0) and tension (0x9130:1 scaled by
    the EDS's 0x6132:1) TPDOs until all are in, or ``timeout``; `command` sends each drive's
    RPDO (controlword, torque in ‰ of the EDS's rated torque 0x6076)."""

    def __init__(self, bus: can.BusABC, cfg: CanopenConfig, *, timeout: float = 2.0) -> None:
        self.bus = bus
        self.timeout = timeout
        self.k = 0
        self._overflow = max(1, cfg.sync_counter_overflow)
        enc, ten, drv = (cfg.roles[r] for r in ("encoder", "tension", "drive"))
        self._enc = {0x180 + n: i for i, n in enumerate(enc.nodes)}
        self._ten = {0x180 + n: i for i, n in enumerate(ten.nodes)}
        self._rpdo = [0x200 + n for n in drv.nodes]
        self._ten_scale = 10.0 ** -ten.object_dictionary(ten.nodes[0])[0x6132][1].default
        self._rated = drv.object_dictionary(drv.nodes[0])[0x6076].default

    def start(self) -> None:
        """NMT start, every node."""
        self.bus.send(can.Message(arbitration_id=0x000, data=bytes((0x01, 0)),
                                  is_extended_id=False))

    def sync(self) -> CycleAnswer:
        k = self.k
        self.k += 1
        ans = CycleAnswer(k)
        count = k % self._overflow + 1 if self._overflow > 1 else None
        self.bus.send(can.Message(arbitration_id=0x080, is_extended_id=False,
                                  data=b"" if count is None else bytes((count,))))
        deadline = time.monotonic() + self.timeout
        while not ans.complete:
            left = deadline - time.monotonic()
            if left <= 0:
                break
            msg = self.bus.recv(left)
            if msg is None:
                break
            fid = msg.arbitration_id
            if fid in self._enc and len(msg.data) == 4:
                ans.counts[self._enc[fid]] = int.from_bytes(msg.data, "little")
            elif fid in self._ten and len(msg.data) == 4:
                raw = int.from_bytes(msg.data, "little", signed=True)
                ans.tensions[self._ten[fid]] = raw * self._ten_scale
        return ans

    def command(self, torques: Sequence[float], control: int) -> None:
        cw = control.to_bytes(2, "little")
        for fid, t in zip(self._rpdo, torques, strict=True):
            permille = max(-32768, min(32767, round(float(t) * 1e6 / self._rated)))
            self.bus.send(can.Message(arbitration_id=fid, is_extended_id=False,
                                      data=cw + permille.to_bytes(2, "little", signed=True)))

    def cycle(self, torques: Sequence[float], control: int) -> CycleAnswer:
        ans = self.sync()
        self.command(torques, control)
        return ans
