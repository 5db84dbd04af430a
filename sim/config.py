"""The emulated prototype's physical parameters: the YAML section ``emulator``.

Every parameter has a default (the values are documented in ``config/prototype.yaml``), so an
absent section gives a working emulator. Parsed with the strict readers of
`cdrpr.config.schema`: every error names the key.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from cdrpr.config import schema as s
from cdrpr.config.robot import cable_count
from cdrpr.config.schema import ConfigError

SECTION = "emulator"
DEFAULT_CONTROL_RATE_HZ = 200.0   # the loop section's default rate (loop.rate_hz)

_AXES = ("x", "y", "z", "rx", "ry", "rz")
_NO_OFFSET = np.zeros(1)
_NO_OFFSET.setflags(write=False)

_TOP_KEYS = frozenset({
    "physics_rate_hz", "initial_pose", "cable", "winch", "drive", "encoder", "tension_sensor",
    "disturbance", "mismatch", "payload", "floor",
})


@dataclass(frozen=True)
class CableParams:
    stiffness: float            # N/m, axial spring constant of each cable (taken constant)
    damping: float              # N·s/m, axial damping


@dataclass(frozen=True)
class WinchParams:
    rotor_inertia: float        # kg·m², rotor + gear + drum, at the drum shaft
    viscous_friction: float     # N·m·s/rad
    coulomb_friction: float     # N·m
    friction_velocity_band: float  # rad/s, tanh smoothing of the Coulomb sign
    torque_limit: float         # N·m, |motor torque| at the drum shaft


@dataclass(frozen=True)
class DriveParams:
    torque_time_constant: float  # s, first-order torque loop
    holding_brake: bool          # a disabled drive clamps its winch with the brake
    brake_torque: float          # N·m, the brake's holding (and slipping) torque


@dataclass(frozen=True)
class EncoderParams:
    noise_counts: int            # 0: exact quantisation; else uniform ±n counts of jitter


@dataclass(frozen=True)
class TensionSensorParams:
    noise_std: float             # N, white noise on every reading
    offset: np.ndarray           # (1,) N for every cable, or (m,) one per cable: constant bias
    cutoff_hz: float             # first-order low-pass cut-off (0: no filter)
    full_scale: float            # N, the reading saturates to [0, full_scale]


@dataclass(frozen=True)
class DisturbanceComponent:
    axis: int                    # 0..5: force x, y, z (N), moment x, y, z (N·m), frame B
    amplitude: float
    period: float                # s
    phase: float                 # rad


@dataclass(frozen=True)
class DisturbanceParams:
    enabled: bool
    components: tuple[DisturbanceComponent, ...]


@dataclass(frozen=True)
class MismatchParams:
    mass_scale: float            # true mass = robot.mass · mass_scale
    inertia_scale: float         # true inertia = robot.inertia · inertia_scale


@dataclass(frozen=True)
class PayloadParams:
    mass: float                  # kg added at `time`
    time: float | None           # s; None: never
    offset: np.ndarray | None    # (3,) in frame P where the payload sits; None: the centre of mass


@dataclass(frozen=True)
class FloorParams:
    enabled: bool
    height: float | None         # m, z of the floor in frame B; None: below the workspace
                                 # (sim/geometry.py)
    stiffness: float             # N/m per contact point
    damping: float               # N·s/m per contact point
    friction: float              # Coulomb coefficient of the tangential contact force
    contact_points: np.ndarray | None  # (k, 3) in frame P; None: the platform points dropped
                                       # onto its bottom plane (sim/geometry.py)


@dataclass(frozen=True)
class EmulatorConfig:
    """The ``emulator`` section, validated; defaults for everything."""

    physics_rate_hz: float = 2000.0
    initial_pose: np.ndarray | None = None      # None: robot.home_pose
    cable: CableParams = CableParams(2.0e5, 50.0)
    winch: WinchParams = WinchParams(1.0e-3, 5.0e-3, 0.1, 0.05, 5.0)
    drive: DriveParams = DriveParams(1.5e-3, False, 5.0)
    encoder: EncoderParams = EncoderParams(0)
    tension_sensor: TensionSensorParams = TensionSensorParams(
        0.2, _NO_OFFSET, 200.0, 500.0)
    disturbance: DisturbanceParams = DisturbanceParams(False, ())
    mismatch: MismatchParams = MismatchParams(1.0, 1.0)
    payload: PayloadParams = PayloadParams(0.0, None, None)
    floor: FloorParams = FloorParams(True, None, 2.0e4, 300.0, 0.5, None)

    @property
    def physics_dt(self) -> float:
        return 1.0 / self.physics_rate_hz

    def steps_per_cycle(self, control_rate_hz: float) -> int:
        """Physics steps per control period; the physics rate must be an integer multiple."""
        return steps_per_cycle(self.physics_rate_hz, control_rate_hz)


def steps_per_cycle(physics_rate_hz: float, control_rate_hz: float) -> int:
    """``physics_rate_hz / control_rate_hz`` as an integer, or a `ConfigError` naming the key."""
    if not control_rate_hz > 0.0:
        raise ConfigError(f"control rate must be > 0 Hz, got {control_rate_hz}")
    ratio = physics_rate_hz / control_rate_hz
    n = round(ratio)
    if n < 1 or abs(ratio - n) > 1e-9 * max(1.0, ratio):
        raise ConfigError(f"{SECTION}.physics_rate_hz: {physics_rate_hz:g} Hz must be an integer "
                          f"multiple of the control rate {control_rate_hz:g} Hz "
                          f"(ratio {ratio:.6g})")
    return n


def parse_emulator_config(doc: Mapping[str, Any], control_rate_hz: float | None = None
                          ) -> EmulatorConfig:
    """Parse the ``emulator`` section of a whole config document (absent: all defaults).

    The physics rate must be an integer multiple of the control rate: ``control_rate_hz``,
    else ``loop.rate_hz`` of the document, else 200 Hz.
    """
    d = EmulatorConfig()
    sec = s.section(doc, SECTION, default={})
    s.reject_unknown(sec, _TOP_KEYS, SECTION)
    p = SECTION
    rate = s.number(sec, "physics_rate_hz", p, default=d.physics_rate_hz, min=100.0,
                    max=100_000.0)
    if control_rate_hz is None:
        control_rate_hz = _loop_rate(doc)
    steps_per_cycle(rate, control_rate_hz)
    initial = None
    if sec.get("initial_pose") is not None:
        initial = s.array(sec, "initial_pose", p, (6,))
        initial.setflags(write=False)

    c = s.section(sec, "cable", p, default={})
    cp = f"{p}.cable"
    s.reject_unknown(c, {"stiffness", "damping"}, cp)
    cable = CableParams(
        stiffness=s.number(c, "stiffness", cp, default=d.cable.stiffness, min=0.0,
                           min_exclusive=True),
        damping=s.number(c, "damping", cp, default=d.cable.damping, min=0.0),
    )

    w = s.section(sec, "winch", p, default={})
    wp = f"{p}.winch"
    s.reject_unknown(w, {"rotor_inertia", "viscous_friction", "coulomb_friction",
                         "friction_velocity_band", "torque_limit"}, wp)
    winch = WinchParams(
        rotor_inertia=s.number(w, "rotor_inertia", wp, default=d.winch.rotor_inertia, min=0.0,
                               min_exclusive=True),
        viscous_friction=s.number(w, "viscous_friction", wp, default=d.winch.viscous_friction,
                                  min=0.0),
        coulomb_friction=s.number(w, "coulomb_friction", wp, default=d.winch.coulomb_friction,
                                  min=0.0),
        friction_velocity_band=s.number(w, "friction_velocity_band", wp,
                                        default=d.winch.friction_velocity_band, min=0.0,
                                        min_exclusive=True),
        torque_limit=s.number(w, "torque_limit", wp, default=d.winch.torque_limit, min=0.0,
                              min_exclusive=True),
    )

    dr = s.section(sec, "drive", p, default={})
    dp = f"{p}.drive"
    s.reject_unknown(dr, {"torque_time_constant", "holding_brake", "brake_torque"}, dp)
    drive = DriveParams(
        torque_time_constant=s.number(dr, "torque_time_constant", dp,
                                      default=d.drive.torque_time_constant, min=0.0),
        holding_brake=s.boolean(dr, "holding_brake", dp, default=d.drive.holding_brake),
        brake_torque=s.number(dr, "brake_torque", dp, default=d.drive.brake_torque, min=0.0),
    )

    e = s.section(sec, "encoder", p, default={})
    ep = f"{p}.encoder"
    s.reject_unknown(e, {"noise_counts"}, ep)
    encoder = EncoderParams(noise_counts=s.integer(e, "noise_counts", ep,
                                                   default=d.encoder.noise_counts, min=0,
                                                   max=1000))

    t = s.section(sec, "tension_sensor", p, default={})
    tp = f"{p}.tension_sensor"
    s.reject_unknown(t, {"noise_std", "offset", "cutoff_hz", "full_scale"}, tp)
    raw_offset = t.get("offset", 0.0)
    n_offsets = len(raw_offset) if isinstance(raw_offset, (list, tuple)) else 1
    # one value or one per cable: the plant checks the count against the robot's m
    offset = s.array(t, "offset", tp, (n_offsets,), default=0.0)
    offset.setflags(write=False)
    sensor = TensionSensorParams(
        noise_std=s.number(t, "noise_std", tp, default=d.tension_sensor.noise_std, min=0.0),
        offset=offset,
        cutoff_hz=s.number(t, "cutoff_hz", tp, default=d.tension_sensor.cutoff_hz, min=0.0),
        full_scale=s.number(t, "full_scale", tp, default=d.tension_sensor.full_scale, min=0.0,
                            min_exclusive=True),
    )

    disturbance = _parse_disturbance(sec, p)

    m = s.section(sec, "mismatch", p, default={})
    mp = f"{p}.mismatch"
    s.reject_unknown(m, {"mass_scale", "inertia_scale"}, mp)
    mismatch = MismatchParams(
        mass_scale=s.number(m, "mass_scale", mp, default=1.0, min=0.0, min_exclusive=True,
                            max=100.0),
        inertia_scale=s.number(m, "inertia_scale", mp, default=1.0, min=0.0,
                               min_exclusive=True, max=100.0),
    )

    pl = s.section(sec, "payload", p, default={})
    pp = f"{p}.payload"
    s.reject_unknown(pl, {"mass", "time", "offset"}, pp)
    pl_time = None
    if pl.get("time") is not None:
        pl_time = s.number(pl, "time", pp, min=0.0)
    pl_offset = None
    if pl.get("offset") is not None:
        pl_offset = s.array(pl, "offset", pp, (3,))
        pl_offset.setflags(write=False)
    payload = PayloadParams(mass=s.number(pl, "mass", pp, default=0.0, min=0.0),
                            time=pl_time, offset=pl_offset)

    f = s.section(sec, "floor", p, default={})
    fp = f"{p}.floor"
    s.reject_unknown(f, {"enabled", "height", "stiffness", "damping", "friction",
                         "contact_points"}, fp)
    points = None
    if f.get("contact_points") is not None:
        raw = f["contact_points"]
        if not isinstance(raw, list) or not raw:
            raise ConfigError(f"{fp}.contact_points: must be a non-empty list of [x, y, z] "
                              f"points in frame P, got {raw!r}")
        points = s.array(f, "contact_points", fp, (len(raw), 3))
        points.setflags(write=False)
    floor = FloorParams(
        enabled=s.boolean(f, "enabled", fp, default=d.floor.enabled),
        height=(None if f.get("height") is None
                else s.number(f, "height", fp)),
        stiffness=s.number(f, "stiffness", fp, default=d.floor.stiffness, min=0.0,
                           min_exclusive=True),
        damping=s.number(f, "damping", fp, default=d.floor.damping, min=0.0),
        friction=s.number(f, "friction", fp, default=d.floor.friction, min=0.0),
        contact_points=points,
    )

    cfg = EmulatorConfig(
        physics_rate_hz=rate, initial_pose=initial, cable=cable, winch=winch, drive=drive,
        encoder=encoder, tension_sensor=sensor, disturbance=disturbance, mismatch=mismatch,
        payload=payload, floor=floor,
    )
    if isinstance(doc.get("robot"), Mapping):
        check_cable_count(cfg, cable_count(doc["robot"]))
    return cfg


def check_cable_count(cfg: EmulatorConfig, n_cables: int) -> None:
    """The per-cable keys of the ``emulator`` section against the robot's cable count."""
    got = cfg.tension_sensor.offset.shape[0]
    if got not in (1, n_cables):
        raise ConfigError(f"{SECTION}.tension_sensor.offset: must have {n_cables} entries (one "
                          f"per cable of robot.base_anchors; or one value for all), got {got}")


def _loop_rate(doc: Mapping[str, Any]) -> float:
    """The control (SYNC) rate ``loop.rate_hz`` when the document sets a valid one (the loop
    section's own parser reports a bad one), else its default."""
    loop = doc.get("loop")
    if isinstance(loop, Mapping):
        rate = loop.get("rate_hz")
        if isinstance(rate, (int, float)) and not isinstance(rate, bool) \
                and 0 < rate < float("inf"):
            return float(rate)
    return DEFAULT_CONTROL_RATE_HZ


def _parse_disturbance(sec: Mapping[str, Any], p: str) -> DisturbanceParams:
    dist = s.section(sec, "disturbance", p, default={})
    xp = f"{p}.disturbance"
    s.reject_unknown(dist, {"enabled", "components"}, xp)
    enabled = s.boolean(dist, "enabled", xp, default=False)
    raw = dist.get("components", [])
    if raw is None:
        raw = []
    if not isinstance(raw, list):
        raise ConfigError(f"{xp}.components: must be a list of "
                          f"{{axis, amplitude, period, phase}}, got {type(raw).__name__}")
    comps = []
    for i, item in enumerate(raw):
        ip = s.join(f"{xp}.components", i)
        if not isinstance(item, Mapping):
            raise ConfigError(f"{ip}: must be a mapping {{axis, amplitude, period, phase}}, "
                              f"got {item!r}")
        s.reject_unknown(item, {"axis", "amplitude", "period", "phase"}, ip)
        axis = s.string(item, "axis", ip, choices=_AXES)
        comps.append(DisturbanceComponent(
            axis=_AXES.index(axis),
            amplitude=s.number(item, "amplitude", ip),
            period=s.number(item, "period", ip, min=0.0, min_exclusive=True),
            phase=s.number(item, "phase", ip, default=0.0),
        ))
    return DisturbanceParams(enabled=enabled, components=tuple(comps))
