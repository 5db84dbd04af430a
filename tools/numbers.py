"""The argparse types of every numeric CLI option: finite, bounded, exponent notation welcome.

Each option says what it accepts (``Number(0, 3600, unit="s")``); a value outside is one line
naming the option, the value and the range. Integers accept a whole number in exponent
notation ("1e4"). Bounds are what the tool can honour: a duration longer than a day, a rate
above 10 kHz or a sample count above ten million is refused before anything starts rather
than left to run out of memory or time; a rate below 1 Hz, a sampling step below 1 ms or a
trajectory checked over more than an hour likewise.
"""

from __future__ import annotations

import argparse
import math
import re

#: argparse's own pattern for a negative number misses exponent notation ("-2.5e-05"), so it
#: took such a value for an option and `--pose 1 -2.5e-05 …` failed with "expected 6 arguments".
NEGATIVE_NUMBER = re.compile(r"^-(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")

DAY_S = 86_400.0
MAX_RATE_HZ = 10_000.0
MAX_COUNT = 10_000_000
MAX_SEED = 2**32 - 1


class Number:
    """An argparse ``type``: a finite number in [lo, hi] (``lo_open``: lo itself excluded)."""

    def __init__(self, lo: float, hi: float, *, lo_open: bool = False, integer: bool = False,
                 unit: str = "") -> None:
        self.lo, self.hi, self.lo_open, self.integer, self.unit = lo, hi, lo_open, integer, unit
        self.__name__ = "integer" if integer else "number"   # argparse's "invalid %s value"

    def __call__(self, text: str) -> float | int:
        kind = "an integer" if self.integer else "a number"
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"not {kind}: {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"not a finite number: {text!r}")
        if self.integer and not v.is_integer():
            raise argparse.ArgumentTypeError(f"not an integer: {text!r}")
        below = v <= self.lo if self.lo_open else v < self.lo
        if below or v > self.hi:
            raise argparse.ArgumentTypeError(f"{text} is outside {self.range_text()}")
        return int(v) if self.integer else v

    def range_text(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{'(' if self.lo_open else '['}{self.lo:g}, {self.hi:g}]{unit}"


#: a coordinate or a length: any sane finite number (the tool checks its meaning)
FINITE = Number(-1e12, 1e12)
SECONDS = Number(0.0, DAY_S, lo_open=True, unit="s")
RATE_HZ = Number(1.0, MAX_RATE_HZ, unit="Hz")   # below 1 Hz there is no control loop
COUNT = Number(1, MAX_COUNT, integer=True)
SEED = Number(0, MAX_SEED, integer=True)
MINUTES = Number(0.0, DAY_S / 60.0, lo_open=True, unit="min")
BLEND_SECONDS = Number(0.0, 3600.0, unit="s")
STEP_SECONDS = Number(1e-3, 60.0, unit="s")       # a sampling step: 1 ms at the finest
TRAJECTORY_SECONDS = Number(0.0, 3600.0, lo_open=True, unit="s")
SWITCH_INTERVAL_S = Number(0.0, 1.0, lo_open=True, unit="s")
FRACTION = Number(0.0, 1.0, lo_open=True)
FRACTION_OR_ZERO = Number(0.0, 0.5)
BITRATE = Number(1_000, 20_000_000, integer=True, unit="bit/s")
PORT = Number(0, 65_535, integer=True)
JOBS = Number(1, 256, integer=True)
