"""The truth log of process mode: the emulator's truth rows (sim/truth.py) in a file that a
controller process reads after the run (``.jsonl`` streamed, ``.npz`` at the end)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import IO, Any

import numpy as np
from cdrpr.sim.truth import (
    INT_FIELDS,
    cables_of_width,
    split_rows,
    truth_fields,
    truth_slices,
)


class TruthLogWriter:
    """The truth log of process mode: ``.jsonl`` streams one JSON object per cycle (with the
    wall time), ``.npz`` writes every row at the end (``truth_arrays`` + ``wall_time``)."""

    def __init__(self, path: str | Path, width: int) -> None:
        self.path = Path(path)
        self.width = width
        self._m = cables_of_width(width)
        suffix = self.path.suffix.lower()
        if suffix not in (".npz", ".jsonl"):
            raise ValueError(f"{self.path}: truth log must be .npz or .jsonl, got {suffix!r}")
        self.jsonl = suffix == ".jsonl"
        self._file: IO[str] | None = None
        self._rows: list[np.ndarray] = []
        self._wall: list[float] = []
        try:
            if self.jsonl:
                self._file = open(self.path, "w", encoding="utf-8")
            else:
                self.path.touch()
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot write the truth log "
                             f"({exc.strerror or exc})") from exc

    def write(self, row: np.ndarray, wall: float) -> None:
        if self._file is not None:
            rec: dict[str, Any] = {"wall_time": wall}
            sl = truth_slices(self._m)
            for name, n in truth_fields(self._m):
                v = row[sl[name]]
                if name in INT_FIELDS:
                    rec[name] = int(v[0]) if n == 1 else [int(x) for x in v]
                else:
                    rec[name] = float(v[0]) if n == 1 else v.tolist()
            self._file.write(json.dumps(rec, separators=(",", ":")) + "\n")
        else:
            self._rows.append(row.copy())
            self._wall.append(wall)

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None
            return
        rows = np.array(self._rows).reshape(-1, self.width)
        arrays = split_rows(rows)
        np.savez_compressed(self.path, wall_time=np.array(self._wall), **arrays)


def read_truth_log(path: str | Path) -> dict[str, np.ndarray]:
    """A truth log (either format) as named arrays, as `Emulator.truth_arrays` gives them."""
    p = Path(path)
    if p.suffix.lower() == ".npz":
        with np.load(p) as z:
            return {k: z[k] for k in z.files}
    recs = [json.loads(line) for line in p.read_text(encoding="utf-8").splitlines() if line]
    out: dict[str, np.ndarray] = {"wall_time": np.array([r["wall_time"] for r in recs])}
    m = len(recs[0]["tensions"]) if recs else 0
    for name, _ in truth_fields(m):
        dtype = np.int64 if name in INT_FIELDS else float
        out[name] = np.array([r[name] for r in recs], dtype=dtype)
    return out
