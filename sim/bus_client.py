"""A minimal controller stand-in on the bus, for tests and benchmarks of the emulator: it plays
the master of a commissioned network (`drivers.commission`) — NMT start, a SYNC with its
counter, the sensors' TPDOs of its window, the drives' RPDOs (controlword, target torque ‰
of 0x6076). No control law, no safety logic.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import can
from cdrpr.drivers.canopen_config import CanopenConfig


@dataclass
class CycleAnswer:
    """What arrived in one SYNC's window (m winches)."""

    cycle: int                                   # the client's un-wrapped cycle number
    counts: list[int | None]                     # 0x6004 of each encoder (preset 0)
    tensions: list[float | None]                 # 0x9130:1 of each load cell, N
    other: list[can.Message] = field(default_factory=list)   # heartbeats, EMCY, statuses...

    @property
    def complete(self) -> bool:
        return all(c is not None for c in self.counts) and all(
            t is not None for t in self.tensions)

    def of(self, base: int) -> dict[int, list[bytes]]:
        """The other frames with COB-ID base + node (e.g. 0x700 heartbeats, 0x080 EMCY,
        0x180 the drives' TPDO1), by node id."""
        out: dict[int, list[bytes]] = {}
        for msg in self.other:
            node = msg.arbitration_id - base
            if 0 < node < 0x80:
                out.setdefault(node, []).append(bytes(msg.data))
        return out


class PdoClient:
    """Plays the controller's side of the shipped PDO set on ``bus`` (module docstring):
    `start` puts every node in OPERATIONAL; `sync` sends SYNC with counter 1..overflow and
    collects the window's encoder (0x6004 counts, preset 0) and tension (0x9130:1 scaled by
    the EDS's 0x6132:1) TPDOs until all are in, ``answered(k)`` says the emulator sent all
    of cycle k (in-process: `Emulator.wait_for_cycle`), or ``timeout``; `command` sends each
    drive's RPDO (controlword, torque in ‰ of the EDS's rated torque 0x6076)."""

    def __init__(self, bus: can.BusABC, cfg: CanopenConfig, *, timeout: float = 2.0,
                 answered: Callable[[int], bool] | None = None) -> None:
        self.bus = bus
        self.timeout = timeout
        self.answered = answered
        self.k = 0
        self._overflow = max(1, cfg.sync_counter_overflow)
        enc, ten, drv = (cfg.roles[r] for r in ("encoder", "tension", "drive"))
        self.n = len(drv.nodes)
        self._enc = {0x180 + n: i for i, n in enumerate(enc.nodes)}
        self._ten = {0x180 + n: i for i, n in enumerate(ten.nodes)}
        self._rpdo = [0x200 + n for n in drv.nodes]
        self._ten_scale = 10.0 ** -ten.object_dictionary(ten.nodes[0])[0x6132][1].default
        self._rated = drv.object_dictionary(drv.nodes[0])[0x6076].default

    def start(self) -> None:
        """NMT start, every node."""
        self.bus.send(can.Message(arbitration_id=0x000, data=bytes((0x01, 0)),
                                  is_extended_id=False))

    def _take(self, msg: can.Message, ans: CycleAnswer) -> None:
        fid = msg.arbitration_id
        if fid in self._enc and len(msg.data) == 4:
            ans.counts[self._enc[fid]] = int.from_bytes(msg.data, "little")
        elif fid in self._ten and len(msg.data) == 4:
            raw = int.from_bytes(msg.data, "little", signed=True)
            ans.tensions[self._ten[fid]] = raw * self._ten_scale
        else:
            ans.other.append(msg)

    def sync(self) -> CycleAnswer:
        """Send SYNC k and collect its window."""
        k = self.k
        self.k += 1
        ans = CycleAnswer(k, [None] * self.n, [None] * self.n)
        count = k % self._overflow + 1 if self._overflow > 1 else None
        self.bus.send(can.Message(arbitration_id=0x080, is_extended_id=False,
                                  data=b"" if count is None else bytes((count,))))
        if self.answered is not None:
            if not self.answered(k):
                raise TimeoutError(f"cycle {k}: the emulator did not answer")
            while (msg := self.bus.recv(0.0)) is not None:
                self._take(msg, ans)
            return ans
        deadline = time.monotonic() + self.timeout
        while not ans.complete:
            left = deadline - time.monotonic()
            msg = self.bus.recv(left) if left > 0 else None
            if msg is None:
                break
            self._take(msg, ans)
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
