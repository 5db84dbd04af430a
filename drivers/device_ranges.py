"""The devices' ranges and resolutions, and whether every cable's limits fit them.

What the controller can read from a tension sensor and command to a drive is fixed by the
devices, not by the robot: the configuration must say both, and a robot whose limits do not
fit its devices is refused when the file is read (`check_config_ranges`, from the EDS
defaults and the ``canopen.devices`` keys) and again at commissioning (`check_ranges` with
what the nodes report, drivers/canopen_hardware.py).

- **Tension sensor** (CiA 404): one count of the AI process value 0x9130:n is
  10^(prefix − decimals) N (the SI prefix of the unit 0x6131:n, the decimal digits 0x6132:n;
  ``canopen.devices.tension.decimals`` states them as set in the amplifier). Its full scale is
  ``full_scale_n`` (the load cell's rated capacity), else the high end of ``range``, else what
  the mapped integer carries (INT32 at 2 decimals: 21 MN; INT16 at 2 decimals: 327.67 N).
  Refused: a full scale the mapped integer cannot carry; a cable's ``tension_max`` above the
  full scale, or its tension limits outside ``range`` (its readings would be rejected); one
  count more than 0.1 % of the full scale.
- **Drive** (CiA 402): the target torque 0x6071 (INT16) counts ‰ of the rated torque 0x6076
  (``canopen.devices.drive.rated_torque_nm`` states it, else the EDS default): one count is
  0.1 % of the rated torque by construction, the range ±32.767 × rated, or ± the max torque
  0x6072 where ``canopen.devices.drive.max_torque_permille`` states it (the drive clamps its
  target there: a window beyond it would not be what the drive does). Refused: a torque
  window (each cable's tension limits times ``winch.drum_radius``) outside that range.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from canopen.objectdictionary import ODVariable
from cdrpr.config.schema import ConfigError
from cdrpr.drivers.canopen_config import CanopenConfig, DeviceRole
from cdrpr.drivers.pdo_codec import DeviceScales, tension_scale, window_from_tensions
from cdrpr.drivers.pdo_layout import (
    AI_DECIMALS,
    AI_PROCESS_VALUE,
    AI_UNIT,
    ENCODER_PRESET,
    RATED_TORQUE,
    build_layout,
)

MAX_RESOLUTION = 1e-3          # one count at most 0.1 % of the full scale
TORQUE_COUNTS = 32767          # 0x6071 INT16 in ‰ of the rated torque
MAX_TORQUE = 0x6072            # CiA 402 max torque, ‰ of the rated torque
_TENSION = "canopen.devices.tension"
_DRIVE = "canopen.devices.drive"


@dataclass(frozen=True)
class DeviceRange:
    """One device: what it can measure or command, and what the robot asks of it."""

    device: str                    # "tension sensor 3", "drive 3"
    unit: str                      # "N", "N·m"
    full_scale: float              # the load cell's capacity / the drive's rated torque
    low: float                     # what the wire value can carry (unit): its wire range
    high: float
    resolution: float              # one count (unit)
    need_low: float                # the cable's tension limits / torque window (unit)
    need_high: float
    basis: str                     # where the full scale comes from

    @property
    def resolution_pct(self) -> float:
        return 100.0 * self.resolution / self.full_scale

    def to_dict(self) -> dict[str, Any]:
        return {"device": self.device, "unit": self.unit, "full_scale": self.full_scale,
                "full_scale_from": self.basis,
                "wire_range": [round(self.low, 6), round(self.high, 6)],
                "resolution": self.resolution,
                "resolution_pct_of_full_scale": round(self.resolution_pct, 6),
                "needed": [round(self.need_low, 6), round(self.need_high, 6)]}


def eds_default(role: DeviceRole, index: int, sub: int) -> int:
    """An object's EDS default (the scale until the node itself is asked); an EDS without
    the object is refused naming the role's ``eds`` key."""
    od = role.object_dictionary(role.nodes[0])
    try:
        obj = od[index]
        var = obj if isinstance(obj, ODVariable) else obj[sub]
    except KeyError:
        raise ConfigError(f"canopen.devices.{role.role}.eds: {role.eds.name} has no "
                          f"0x{index:04X}:{sub}, which scales the cyclic values") from None
    return int(var.default if var.default is not None else 0)


def configured_scales(cfg: CanopenConfig) -> DeviceScales:
    """The units before any node is asked: the ``canopen.devices`` keys, else the EDS
    defaults (every winch alike)."""
    r, ch = cfg.roles, build_layout(cfg).tension_channel
    m = len(r["drive"].nodes)
    drive, ten = r["drive"], r["tension"]
    rated = (round(drive.rated_torque_nm * 1000) if drive.rated_torque_nm is not None
             else eds_default(drive, RATED_TORQUE, 0))
    decimals = ten.decimals if ten.decimals is not None else eds_default(ten, AI_DECIMALS, ch)
    return DeviceScales((rated,) * m, (eds_default(r["encoder"], ENCODER_PRESET, 0),) * m,
                        (decimals,) * m, (eds_default(ten, AI_UNIT, ch),) * m)


def _int_span(code: str) -> tuple[int, int]:
    bits = struct.calcsize(code) * 8
    return (-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if code.islower() else (0, (1 << bits) - 1)


def device_ranges(cfg: CanopenConfig, scales: DeviceScales, tension_min: Sequence[float],
                  tension_max: Sequence[float], drum_radius: float
                  ) -> tuple[list[DeviceRange], list[DeviceRange]]:
    """(tension sensors, drives), one per winch, with ``scales`` the units (configured or
    read from the nodes)."""
    lay = build_layout(cfg)
    ten = cfg.roles["tension"]
    sensors, drives = [], []
    t_lo, t_hi = window_from_tensions(tension_min, tension_max, drum_radius)
    for f in lay.tensions:
        i = f.winch
        code = f.code(AI_PROCESS_VALUE, lay.tension_channel)
        scale = tension_scale(scales.tension_unit[i], scales.tension_decimals[i],
                              f"tension sensor {i + 1}")
        raw_lo, raw_hi = _int_span(code)
        lo, hi = raw_lo * scale, raw_hi * scale
        if ten.full_scale_n is not None:
            full, basis = ten.full_scale_n, f"{_TENSION}.full_scale_n"
        elif ten.range is not None:
            full, basis = ten.range[1], f"{_TENSION}.range"
        else:
            full, basis = hi, (f"what 0x9130:{lay.tension_channel} ({_TYPE[code]}) carries at "
                               f"{scales.tension_decimals[i]} decimals")
        sensors.append(DeviceRange(f"tension sensor {i + 1}", "N", full, lo, hi, scale,
                                   float(tension_min[i]), float(tension_max[i]), basis))
    drive = cfg.roles["drive"]
    counts = drive.max_torque_permille or TORQUE_COUNTS
    for f in lay.commands:
        i = f.winch
        rated = scales.rated_torque_mnm[i] * 1e-3
        step = rated * 1e-3
        basis = (f"{_DRIVE}.rated_torque_nm" if drive.rated_torque_nm is not None
                 else "0x6076 (rated torque)")
        drives.append(DeviceRange(f"drive {i + 1}", "N·m", rated, -counts * step,
                                  counts * step, step, t_lo[i], t_hi[i], basis))
    return sensors, drives


_TYPE = {"b": "INT8", "h": "INT16", "i": "INT32", "q": "INT64", "B": "UNSIGNED8",
         "H": "UNSIGNED16", "I": "UNSIGNED32", "Q": "UNSIGNED64"}


def check_ranges(cfg: CanopenConfig, scales: DeviceScales, tension_min: Sequence[float],
                 tension_max: Sequence[float], drum_radius: float) -> None:
    """Raise `ConfigError` (one line naming the key and the numbers) where a cable's limits
    do not fit its devices (the module docstring)."""
    sensors, drives = device_ranges(cfg, scales, tension_min, tension_max, drum_radius)
    ten = cfg.roles["tension"]
    for s in sensors:
        i = int(s.device.rsplit(" ", 1)[1])
        if s.full_scale > s.high:
            raise ConfigError(f"{s.basis}: {s.full_scale:g} N, more than the tension sensors' "
                              f"process value carries ({s.high:g} N at one count "
                              f"{s.resolution:g} N)")
        if s.need_high > s.full_scale:
            raise ConfigError(f"cables.tension_max: {s.need_high:g} N for cable {i} exceeds "
                              f"{s.device}'s full scale {s.full_scale:g} N ({s.basis})")
        if ten.range is not None and s.need_high > ten.range[1]:
            raise ConfigError(f"{_TENSION}.range: its high end {ten.range[1]:g} N is below "
                              f"cables.tension_max {s.need_high:g} N of cable {i}: readings "
                              "the robot needs would be rejected")
        if ten.range is not None and s.need_low < ten.range[0]:
            raise ConfigError(f"{_TENSION}.range: its low end {ten.range[0]:g} N is above "
                              f"cables.tension_min {s.need_low:g} N of cable {i}: readings "
                              "the robot needs would be rejected")
        if s.resolution > MAX_RESOLUTION * s.full_scale * (1 + 1e-9):
            raise ConfigError(f"{_TENSION}.decimals: one count of {s.device} is "
                              f"{s.resolution:g} N, {s.resolution_pct:.3g} % of its "
                              f"{s.full_scale:g} N full scale (at most 0.1 %): set more "
                              "decimal digits (0x6132) in the amplifier")
    peak = cfg.roles["drive"].max_torque_permille
    limit = (f"{_DRIVE}.max_torque_permille {peak} ‰ (0x6072)" if peak is not None
             else f"±{TORQUE_COUNTS} ‰ of 0x6071")
    for d in drives:
        if not (d.low <= d.need_low and d.need_high <= d.high):
            i = int(d.device.rsplit(" ", 1)[1])
            raise ConfigError(f"cables.tension_max: cable {i}'s torque window "
                              f"[{d.need_low:g}, {d.need_high:g}] N·m (tension limits × "
                              f"winch.drum_radius) exceeds {d.device}'s ±{d.high:g} N·m "
                              f"({limit} at the rated torque {d.full_scale:g} N·m, "
                              f"{d.basis})")
        if not math.isfinite(d.full_scale) or d.full_scale <= 0:
            raise ConfigError(f"{d.basis}: the rated torque of {d.device} is "
                              f"{d.full_scale:g} N·m (must be > 0 to scale ‰)")


def check_config_ranges(cfg: CanopenConfig, robot: Any) -> None:
    """`check_ranges` with the configured units, when the file is read (``robot``: the
    parsed `RobotConfig`; a network of another cable count is the layout's to refuse)."""
    if len(cfg.roles["drive"].nodes) != len(robot.tension_max):
        return
    try:
        check_ranges(cfg, configured_scales(cfg), robot.tension_min, robot.tension_max,
                     robot.drum_radius)
    except ConfigError:
        raise
    except ValueError as exc:            # a unit 0x6131 that is not newtons
        raise ConfigError(f"{_TENSION}.eds: {exc}") from None


def expected_scales(cfg: CanopenConfig, scales: DeviceScales) -> str | None:
    """What the nodes report against what ``canopen.devices`` states (the rated torque, the
    decimal digits): the first difference in one line naming the node, or None."""
    drive, ten = cfg.roles["drive"], cfg.roles["tension"]
    if drive.rated_torque_nm is not None:
        want = round(drive.rated_torque_nm * 1000)
        for i, (n, got) in enumerate(zip(drive.nodes, scales.rated_torque_mnm, strict=True)):
            if got != want:
                return (f"node 0x{n:02X} (drive {i + 1}): 0x6076 (rated torque) is {got} "
                        f"mN·m, {_DRIVE}.rated_torque_nm says {drive.rated_torque_nm:g} N·m")
    if ten.decimals is not None:
        for i, (n, got) in enumerate(zip(ten.nodes, scales.tension_decimals, strict=True)):
            if got != ten.decimals:
                return (f"node 0x{n:02X} (tension sensor {i + 1}): 0x6132 (decimal digits) "
                        f"is {got}, {_TENSION}.decimals says {ten.decimals}")
    return None


def ranges_to_dict(cfg: CanopenConfig, robot: Any) -> dict[str, Any]:
    """`cdrpr can-map`'s ``devices``: every tension sensor's and drive's range, resolution and
    what the robot needs of it, with the configured units."""
    if len(cfg.roles["drive"].nodes) != len(robot.tension_max):
        return {"note": "the canopen section has another cable count than the robot"}
    sensors, drives = device_ranges(cfg, configured_scales(cfg), robot.tension_min,
                                    robot.tension_max, robot.drum_radius)
    return {"max_resolution_pct": 100.0 * MAX_RESOLUTION,
            "tension_sensors": [s.to_dict() for s in sensors],
            "drives": [d.to_dict() for d in drives]}
