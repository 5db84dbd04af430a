"""Bus-load budget of the configured CANopen PDO set at a SYNC rate and bit rates (worst-case
stuffing).

Classical CAN, 11-bit id, n data bytes (Davis et al. 2007, "Controller Area Network (CAN)
schedulability analysis: refuted, revisited and revised")::

    bits(n) = 47 + 8n + floor((34 + 8n - 1) / 4)

47 = SOF 1 + id 11 + RTR 1 + IDE 1 + r0 1 + DLC 4 + CRC 15 + CRC delimiter 1 + ACK 1 + ACK
delimiter 1 + EOF 7 + interframe space 3; the 34 + 8n bits from SOF to the end of the CRC
are subject to stuffing, worst case one stuff bit per 4 bits after the first 5.

CAN FD, 11-bit id (ISO 11898-1:2015), n padded up to a valid FD length (0-8, 12, 16, 20, 24,
32, 48, 64), bit-rate switch on::

    nominal phase: SOF 1 + id 11 + RRS 1 + IDE 1 + FDF 1 + res 1 + BRS 1 = 17 bits
                   + 4 worst-case stuff bits in them + CRC delimiter 1 + ACK 1 + ACK
                   delimiter 1 + EOF 7 + IFS 3                               = 34 bits
    data phase:    ESI 1 + DLC 4 + 8n + (floor((22 + 8n - 1) / 4) - 4) dynamic stuff bits
                   + stuff count 4 + CRC (17 if n <= 16 else 21)
                   + fixed stuff bits ceil((4 + CRC) / 4)

The dynamic stuff bits of SOF..data are bounded by floor((22 + 8n − 1)/4) in total and by 4
within the 17 nominal-rate bits, so charging 4 of them to the nominal phase is the worst
case. BRS and the CRC delimiter are charged to the nominal rate (conservative). Without
bit-rate switch the data phase runs at the nominal rate.

FD "bits" are nominal bit-time equivalents: nominal + data · bitrate / data_bitrate.

Load at SYNC rate f: per-cycle frames (SYNC, PDOs of transmission type n on 1/n of the
cycles) every cycle, periodic frames (heartbeats, event-driven TPDOs at their inhibit time)
at their own rate, averaged; event frames (EMCY) are not steady load and are listed apart::

    load(f) = (f · T_cycle + Σ_periodic T_frame / period) / 1 s
    max_rate = (load_limit − Σ_periodic T_frame / period) / T_cycle
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cdrpr.drivers.canopen_config import TT_EVENT, CanopenConfig

DEFAULT_RATE_HZ = 200.0
DEFAULT_BITRATE = 1_000_000
DEFAULT_LOAD_LIMIT = 0.6
FD_LENGTHS = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)


class BudgetError(ValueError):
    """The configuration asks more of the bus than the load limit allows."""


def classical_frame_bits(n: int) -> int:
    """Worst-case bits of a classical base-format frame with ``n`` data bytes (0..8)."""
    if not 0 <= n <= 8:
        raise ValueError(f"a classical CAN frame carries 0..8 data bytes, got {n}")
    return 47 + 8 * n + (34 + 8 * n - 1) // 4


def fd_length(n: int) -> int:
    """The smallest valid CAN FD data length >= n."""
    for size in FD_LENGTHS:
        if size >= n:
            return size
    raise ValueError(f"a CAN FD frame carries at most 64 data bytes, got {n}")


def fd_frame_bits(n: int) -> tuple[int, int]:
    """(nominal-rate bits, data-rate bits) of a base-format CAN FD frame, worst case."""
    n = fd_length(n)
    crc = 17 if n <= 16 else 21
    dynamic_stuff = (22 + 8 * n - 1) // 4
    nominal = 17 + 4 + 1 + 1 + 1 + 7 + 3
    data = 1 + 4 + 8 * n + (dynamic_stuff - 4) + 4 + crc + math.ceil((4 + crc) / 4)
    return nominal, data


@dataclass(frozen=True)
class BusTiming:
    bitrate: int = DEFAULT_BITRATE
    fd: bool = False
    data_bitrate: int | None = None   # CAN FD data phase; None: no bit-rate switch

    def __post_init__(self) -> None:
        if self.bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {self.bitrate}")
        if self.data_bitrate is not None and self.data_bitrate < self.bitrate:
            raise ValueError(f"data_bitrate {self.data_bitrate} must be >= the nominal bitrate "
                             f"{self.bitrate}")

    def frame_bits(self, n: int) -> float:
        """Worst-case frame length in nominal bit times."""
        if not self.fd:
            return float(classical_frame_bits(n))
        nominal, data = fd_frame_bits(n)
        ratio = self.bitrate / (self.data_bitrate or self.bitrate)
        return nominal + data * ratio

@dataclass(frozen=True)
class Budget:
    rate_hz: float
    timing: BusTiming
    load_limit: float
    frames_per_cycle: int            # per-cycle frames (SYNC, sensor TPDOs, drive RPDOs)
    cycle_frame_bits: float          # their worst-case bits
    periodic_frames_per_s: float     # heartbeats, event-driven TPDOs (drive status)
    periodic_bits_per_s: float
    bits_per_cycle: float            # per-cycle bits + periodic bits averaged over a cycle
    bus_load: float                  # fraction of the bus time, averaged
    max_rate_hz: float               # highest loop rate within the load limit
    peak_bits_per_cycle: float       # every periodic frame falls in the same cycle
    event_frame_bits: dict[str, float]

    @property
    def ok(self) -> bool:
        return self.bus_load <= self.load_limit

    def message(self) -> str:
        t = self.timing
        bus = f"{t.bitrate} bit/s" + (f" CAN FD (data {t.data_bitrate or t.bitrate} bit/s)"
                                       if t.fd else "")
        fix = ("lower the rate, raise the data bitrate or split the devices over two buses"
               if t.fd else "lower the rate, raise the bitrate or use CAN FD")
        return (f"loop rate {self.rate_hz:g} Hz gives a bus load of {self.bus_load:.1%} on "
                f"{bus} ({self.frames_per_cycle} frames, {self.cycle_frame_bits:.0f} bit a "
                f"cycle worst case + {self.periodic_bits_per_s:.0f} bit/s periodic), above the "
                f"limit {self.load_limit:.0%} (at most {self.max_rate_hz:.1f} Hz; {fix})")

    def check(self) -> None:
        """Refuse a configuration over the load limit (raises `BudgetError`)."""
        if not self.ok:
            raise BudgetError(self.message())

    def to_dict(self) -> dict[str, object]:
        t = self.timing
        period = 1.0 / self.rate_hz
        return {
            "rate_hz": self.rate_hz,
            "bitrate": t.bitrate,
            "fd": t.fd,
            "data_bitrate": t.data_bitrate,
            "load_limit": self.load_limit,
            "frames_per_cycle": self.frames_per_cycle,
            "cycle_frame_bits": self.cycle_frame_bits,
            "periodic_frames_per_second": self.periodic_frames_per_s,
            "periodic_bits_per_second": self.periodic_bits_per_s,
            "bits_per_cycle": self.bits_per_cycle,
            "bus_load": self.bus_load,
            "max_rate_hz": self.max_rate_hz,
            "peak_bits_per_cycle": self.peak_bits_per_cycle,
            "peak_cycle_load": self.peak_bits_per_cycle / t.bitrate / period,
            "cycle_time_us": self.cycle_frame_bits / t.bitrate * 1e6,
            "event_frame_bits": self.event_frame_bits,
            "ok": self.ok,
        }


def canopen_budget(cfg: CanopenConfig, rate_hz: float = DEFAULT_RATE_HZ,
                   timing: BusTiming | None = None,
                   load_limit: float = DEFAULT_LOAD_LIMIT) -> Budget:
    """The worst-case bus budget of the configured CANopen PDO set at SYNC rate ``rate_hz``.

    Per cycle: the SYNC (1 byte with a counter, else empty) and every PDO with transmission
    type n in 1..240 on 1/n of the cycles (an RPDO the master sends, a TPDO the node answers).
    Periodic: every node's heartbeat and the controller's (1 byte) at 1 / 0x1017 (the
    controller produces at the nodes' period, drivers/canopen_hardware.py), every event-driven TPDO
    (254/255) at its worst case, once per inhibit time (the event timer is slower or equal
    by construction: a changing value is sent at most once per inhibit time). EMCY apart.
    """
    if not (math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"loop rate must be a positive number of Hz, got {rate_hz}")
    if not 0 < load_limit <= 1:
        raise ValueError(f"load limit must be in (0, 1], got {load_limit}")
    t = timing or BusTiming()
    sync_bytes = 1 if cfg.sync_counter_overflow else 0
    frames = 1.0
    cycle_bits = t.frame_bits(sync_bytes)
    periodic_fps = 0.0
    periodic_bps = 0.0
    peak_extra = 0.0
    n_nodes = 0
    for role in cfg.roles.values():
        n = len(role.nodes)
        n_nodes += n
        for pdo in role.pdos:
            bits = t.frame_bits(pdo.length)
            if pdo.transmission in TT_EVENT:
                per_s = 1000.0 / pdo.inhibit_ms
                periodic_fps += n * per_s
                periodic_bps += n * per_s * bits
                peak_extra += n * bits
            else:
                frames += n / pdo.transmission
                cycle_bits += n * bits / pdo.transmission
    hb_rate = 1000.0 / cfg.heartbeat_producer_ms
    producers = n_nodes + 1                      # and the controller's heartbeat
    periodic_fps += producers * hb_rate
    periodic_bps += producers * hb_rate * t.frame_bits(1)
    peak_extra += producers * t.frame_bits(1)
    bits_per_cycle = cycle_bits + periodic_bps / rate_hz
    load = bits_per_cycle * rate_hz / t.bitrate
    max_rate = max(0.0, (load_limit * t.bitrate - periodic_bps) / cycle_bits)
    return Budget(rate_hz=float(rate_hz), timing=t, load_limit=float(load_limit),
                  frames_per_cycle=round(frames), cycle_frame_bits=cycle_bits,
                  periodic_frames_per_s=periodic_fps, periodic_bits_per_s=periodic_bps,
                  bits_per_cycle=bits_per_cycle, bus_load=load, max_rate_hz=max_rate,
                  peak_bits_per_cycle=cycle_bits + peak_extra,
                  event_frame_bits={"EMCY (each)": t.frame_bits(8),
                                    "EMCY (all nodes at once)": n_nodes * t.frame_bits(8)})
