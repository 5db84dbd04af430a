"""The emulator's ground truth: one row of floats per answered SYNC, never on the bus.

`truth_fields(m)` is the row layout of a robot with m cables (`Emulator.truth_arrays` names
its columns so; m follows from a row's width, `cables_of_width`); `TruthStore` keeps the rows
of a run (the emulator thread appends, the test or tool reads); `truth_row` writes one row
from the plant (in place), `split_rows` and `record_from_row` read them back.
The truth log of process mode (sim/truth_log.py) writes the same rows to a file.
"""

from __future__ import annotations

import threading
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from cdrpr.sim.plant import Plant, Truth

_FIXED = (("cycle", 1), ("sync", 1), ("time", 1), ("pose", 6), ("twist", 6), ("pose_rate", 6))
_PER_CABLE = ("tensions", "cable_lengths", "paid_out", "winch_angles", "winch_velocities",
              "motor_torques")
INT_FIELDS = frozenset(("cycle", "sync", "drive_states"))   # stored as floats, read as int64


@lru_cache(maxsize=32)
def truth_fields(m: int) -> tuple[tuple[str, int], ...]:
    """One truth record = one row of floats: (name, width) of each field, m cables."""
    return _FIXED + tuple((n, m) for n in _PER_CABLE) + (("mass", 1), ("drive_states", m))


@lru_cache(maxsize=32)
def truth_slices(m: int) -> dict[str, slice]:
    out: dict[str, slice] = {}
    o = 0
    for name, n in truth_fields(m):
        out[name] = slice(o, o + n)
        o += n
    return out


def truth_width(m: int) -> int:
    return sum(n for _, n in truth_fields(m))


def cables_of_width(width: int) -> int:
    """m of a truth row ``width`` floats wide (19 + 1 fixed, 7 per cable, `truth_fields`)."""
    return (width - truth_width(0)) // (len(_PER_CABLE) + 1)


@dataclass(frozen=True)
class TruthRecord:
    """The ground truth when SYNC ``cycle`` was answered (the un-wrapped SYNC count)."""

    cycle: int
    sync: int                  # the SYNC's Cycle byte (cycle & 0xFF when counted from 0)
    truth: Truth
    drive_states: tuple[int, ...]


class TruthStore:
    """Per-cycle truth rows in a growing float64 array (thread-safe append / read)."""

    def __init__(self, width: int, capacity: int = 4096) -> None:
        self._rows = np.empty((capacity, width))
        self._n = 0
        self._first_cycle: int | None = None
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._n

    def append(self, row: np.ndarray) -> None:
        with self._lock:
            if self._n == self._rows.shape[0]:
                grown = np.empty((2 * self._n, self._rows.shape[1]))
                grown[:self._n] = self._rows
                self._rows = grown
            self._rows[self._n] = row
            if self._first_cycle is None:
                self._first_cycle = int(row[0])
            self._n += 1

    def rows(self) -> np.ndarray:
        with self._lock:
            return self._rows[:self._n].copy()

    def row_of(self, cycle: int) -> np.ndarray:
        with self._lock:
            if self._first_cycle is None:
                raise KeyError(f"no truth recorded yet (cycle {cycle} asked)")
            j = cycle - self._first_cycle
            if not 0 <= j < self._n or int(self._rows[j, 0]) != cycle:
                # cycles are contiguous unless SYNC counters jumped: search
                hits = np.nonzero(self._rows[:self._n, 0] == cycle)[0]
                if hits.size == 0:
                    last = int(self._rows[self._n - 1, 0])
                    raise KeyError(f"no truth for cycle {cycle} (recorded "
                                   f"{self._first_cycle}..{last})")
                j = int(hits[0])
            return self._rows[j].copy()


def truth_row(cycle: int, sync: int, plant: Plant, states: Sequence[int],
              out: np.ndarray) -> None:
    """One row of ``plant``'s truth now, in place: the plant's fields in one compiled call
    (`Plant.truth_into`, the order of `truth_fields`), then the cycle, SYNC and drive states."""
    m = len(states)
    out[0] = cycle
    out[1] = sync
    plant.truth_into(out[2:-m])
    out[-m:] = states


def split_rows(rows: np.ndarray) -> dict[str, np.ndarray]:
    """Truth rows as named arrays (``cycle`` and ``sync`` as int64)."""
    m = cables_of_width(rows.shape[1])
    sl = truth_slices(m)
    out: dict[str, np.ndarray] = {}
    for name, n in truth_fields(m):
        col = rows[:, sl[name]]
        if n == 1:
            col = col[:, 0]
        if name in INT_FIELDS:
            col = col.astype(np.int64)
        out[name] = col
    return out


def record_from_row(row: np.ndarray) -> TruthRecord:
    m = cables_of_width(row.shape[0])
    sl = truth_slices(m)
    a = {name: row[sl[name]].copy() for name, _ in truth_fields(m)}
    truth = Truth(time=float(a["time"][0]), pose=a["pose"], twist=a["twist"],
                  pose_rate=a["pose_rate"], tensions=a["tensions"],
                  cable_lengths=a["cable_lengths"], paid_out=a["paid_out"],
                  winch_angles=a["winch_angles"], winch_velocities=a["winch_velocities"],
                  motor_torques=a["motor_torques"], mass=float(a["mass"][0]))
    return TruthRecord(int(row[0]), int(row[1]), truth,
                       tuple(int(v) for v in a["drive_states"]))
