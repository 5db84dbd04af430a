"""The YAML ``control:`` section: sliding-mode gains (eqs. 26–35), the disturbance estimate and
the tension-distribution settings, with the paper's per-experiment gains as named presets.

Units (S is a velocity error: m/s on x, y, z and rad/s on rx, ry, rz):

* ``c_e`` (Ce, 1/s): the sliding surface S = ė + Ce·e (eq. 26).
* ``k`` (K, m/s² | rad/s²) and ``q`` (Q, 1/s): the exponential reaching law
  Ṡ = −K·sat(S/Δ) − Q·S (eqs. 28, 35), an acceleration; the wrench is M times it.
* ``delta`` (Δ, m/s | rad/s): the boundary layer of sat (eq. 35).
* ``d_lower`` / ``d_upper`` (D_L, D_U; N and N·m): the disturbance bounds of eqs. 32–34.
* ``estimator_gain`` (λ, 1/s): the integral disturbance estimate's rate, D̂̇ = −λ·g·S with g
  the law's wrench per unit S (see controller/smc.py); a constant disturbance decays ≈ e^(−λt).
* ``approach_acc`` (a, m/s² | rad/s²) and ``approach_speed`` (v, m/s | rad/s): the sliding
  surface's approach to a large error, S = ė + φ(e) with φ = Ce·e while |e| ≤ a/Ce², beyond
  it the braking curve √(2a(|e| − a/(2Ce²))) and at most v (controller/smc.py); 0: off (the
  paper's straight surface).

The paper (section 5) prints K = 2, Δ = 5 and Ce, Q per experiment; it gives no disturbance
bounds, so the presets carry this project's bounds (±30 N lateral, ±60 N vertical, ±6 N·m).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from cdrpr.config import schema as s
from cdrpr.config.schema import ConfigError

SECTION = "control"
GAIN_FIELDS = ("c_e", "k", "q", "delta", "d_lower", "d_upper", "estimator_gain",
               "approach_acc", "approach_speed")
DISTRIBUTION_METHODS = ("auto", "osqp", "daqp-direct", "closed-form")
FALLBACKS = ("osqp", "daqp-direct")
REFERENCES = ("mid", "previous")

_D_BOUND = np.array([30.0, 30.0, 60.0, 6.0, 6.0, 6.0])


def _vec(value: float | list[float] | np.ndarray, name: str) -> np.ndarray:
    a = np.array(value, dtype=float)
    if a.ndim == 0:
        a = np.full(6, float(a))
    if a.shape != (6,):
        raise ValueError(f"SmcGains.{name}: must be a scalar or 6 values, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"SmcGains.{name}: every entry must be finite, got {a.tolist()}")
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class SmcGains:
    """Sliding-mode gains per pose axis [x, y, z, rx, ry, rz] (units in the module docstring).
    Scalars broadcast to all six axes; validation raises ValueError naming the field."""

    c_e: np.ndarray
    k: np.ndarray
    q: np.ndarray
    delta: np.ndarray
    d_lower: np.ndarray = field(default_factory=lambda: -_D_BOUND.copy())
    d_upper: np.ndarray = field(default_factory=lambda: _D_BOUND.copy())
    estimator_gain: np.ndarray = field(default_factory=lambda: np.full(6, 2.0))
    approach_acc: np.ndarray = field(default_factory=lambda: np.zeros(6))     # 0: off
    approach_speed: np.ndarray = field(default_factory=lambda: np.zeros(6))   # 0: off

    def __post_init__(self) -> None:
        for name in GAIN_FIELDS:
            object.__setattr__(self, name, _vec(getattr(self, name), name))
        for name in ("c_e", "delta"):
            if np.any(getattr(self, name) <= 0.0):
                raise ValueError(f"SmcGains.{name}: every entry must be > 0, "
                                 f"got {getattr(self, name).tolist()}")
        for name in ("k", "q", "estimator_gain", "approach_acc", "approach_speed"):
            if np.any(getattr(self, name) < 0.0):
                raise ValueError(f"SmcGains.{name}: every entry must be >= 0, "
                                 f"got {getattr(self, name).tolist()}")
        if np.any(self.d_upper < self.d_lower):
            raise ValueError("SmcGains.d_upper: must be >= d_lower on every axis, got "
                             f"d_lower {self.d_lower.tolist()} d_upper {self.d_upper.tolist()}")

    @property
    def d1(self) -> np.ndarray:
        """D1 = (D_U − D_L)/2, the switching amplitude of eq. 34."""
        return 0.5 * (self.d_upper - self.d_lower)

    @property
    def d2(self) -> np.ndarray:
        """D2 = (D_U + D_L)/2, the bounds' centre (eq. 34)."""
        return 0.5 * (self.d_upper + self.d_lower)

    def replace(self, **changes: Any) -> SmcGains:
        return dataclasses.replace(self, **changes)

    def as_dict(self) -> dict[str, list[float]]:
        return {name: getattr(self, name).tolist() for name in GAIN_FIELDS}


def _paper(c_e: list[float], q: float) -> SmcGains:
    return SmcGains(c_e=np.array(c_e), k=2.0, q=q, delta=5.0)


# Section 5 of the paper: K = diag(2, ...), Δ = 5 in every experiment; Ce and Q per experiment.
# paper-heave-step is Figs. 9–10's base case: Ce = diag(15 15 c3 15 15 15), Q = diag(8 ...);
# Fig. 9 varies c3 = 15..40 with Q = 8, Fig. 10 fixes c3 = 25 and varies q3 = 8..28. The
# preset takes c3 = 25 (Fig. 10's base, inside Fig. 9's range).
PAPER_PRESETS: dict[str, SmcGains] = {
    "paper-heave-step": _paper([15, 15, 25, 15, 15, 15], 8.0),
    "paper-sway": _paper([40, 15, 20, 15, 15, 15], 8.0),      # Fig. 11
    "paper-surge": _paper([15, 25, 20, 15, 15, 15], 12.0),    # Fig. 12
    "paper-heave": _paper([15, 15, 55, 15, 15, 15], 7.0),     # Fig. 13
    "paper-pitch": _paper([15, 15, 20, 80, 15, 15], 12.0),    # Fig. 14 (rx)
    "paper-roll": _paper([15, 25, 20, 15, 50, 15], 13.0),     # Fig. 15 (ry)
    "paper-yaw": _paper([15, 15, 20, 15, 15, 45], 12.0),      # Fig. 16 (rz)
}

# The tuned default (docs/control.md has the comparison): a stiffer surface than the paper's
# (which misses the angle bound under winch friction), faster reaching, a narrower boundary
# layer on the translations and a faster estimate. The rotations keep a wide layer: their
# inertias are small (0.06-0.36 kg m²), so D1/Δ is most of their derivative gain. ry keeps the
# paper's Δ = 5 with a higher Ce (a narrow layer puts its S-loop near 230 rad/s, which the
# emulated rig turns into an ry oscillation); rx and rz take Δ = 1: at 0.2 their derivative
# gain (≈ 150 1/s) and the 20 Hz rate filter made a ~18 Hz mode that only the winches'
# Coulomb friction damped (gain margin 1.2 on rz without friction; 2.7 at Δ = 1).
# A large translation error is approached on a braking curve the cables can follow (4 m/s²:
# below the ≈ 5 m/s² by which gravity less the minimum tensions can stop an upward motion)
# at no more than 0.5 m/s, half the speed watchdog's limit: a stiff surface would otherwise
# demand ~Ce·e (4.5 m/s for the heave step), saturate and overshoot (docs/control.md).
DEFAULT_PRESET = SmcGains(
    c_e=np.array([30.0, 30.0, 30.0, 40.0, 50.0, 40.0]),
    k=2.0,
    q=20.0,
    delta=np.array([0.5, 0.5, 0.5, 1.0, 5.0, 1.0]),
    estimator_gain=5.0,
    approach_acc=np.array([4.0, 4.0, 4.0, 0.0, 0.0, 0.0]),
    approach_speed=np.array([0.5, 0.5, 0.5, 0.0, 0.0, 0.0]),
)

PRESETS: dict[str, SmcGains] = {"default": DEFAULT_PRESET, **PAPER_PRESETS}

# trajectory name -> the paper preset of its experiment (`paper` resolves through this)
PAPER_PRESET_FOR_TRAJECTORY = {
    "heave-step": "paper-heave-step", "sway": "paper-sway", "surge": "paper-surge",
    "heave": "paper-heave", "pitch": "paper-pitch", "roll": "paper-roll", "yaw": "paper-yaw",
}


@dataclass(frozen=True)
class DistributionSettings:
    """How the wrench becomes tensions (controller/tension.py)."""

    method: str = "auto"
    reference: str = "mid"               # "mid": (u_min + u_max)/2, "previous": last cycle's u
    rate_limit_n: float | None = None    # max |Δu| per cycle (N), None: unlimited
    wrench_weight: float = 1.0e4         # ρ in ρ‖Aᵀu − w‖² + ‖u − u_ref‖²
    eps: float = 1.0e-7                  # OSQP eps_abs = eps_rel
    fallback: str = "daqp-direct"        # method "auto": the QP when a bound is active

    def distributor_kwargs(self) -> dict[str, Any]:
        """Keyword arguments of `TensionDistributor` (besides the robot)."""
        return {"method": self.method, "reference": self.reference,
                "rate_limit_n": self.rate_limit_n, "wrench_weight": self.wrench_weight,
                "eps": self.eps, "fallback": self.fallback}


@dataclass(frozen=True)
class ControlConfig:
    """The validated ``control:`` section."""

    preset: str
    gains: SmcGains
    disturbance_estimate: bool
    distribution: DistributionSettings
    presets: Mapping[str, SmcGains]

    def gains_for(self, name: str, trajectory: str | None = None) -> SmcGains:
        """The gains of preset ``name``; the file's own preset includes its overrides.
        ``paper`` means the paper's preset for ``trajectory`` (paper-heave-step if none)."""
        resolved = resolve_preset_name(name, trajectory)
        if resolved == self.preset:
            return self.gains
        if resolved not in self.presets:
            raise ConfigError(f"control.preset: unknown preset {name!r} "
                              f"(known: paper, {', '.join(sorted(self.presets))})")
        return self.presets[resolved]


def resolve_preset_name(name: str, trajectory: str | None = None) -> str:
    """``paper`` → the paper's preset for the trajectory's experiment; other names unchanged."""
    if name != "paper":
        return name
    if trajectory is None:
        return "paper-heave-step"
    return PAPER_PRESET_FOR_TRAJECTORY.get(trajectory, "paper-heave-step")


_CONTROL_KEYS = frozenset({"preset", "gains", "presets", "disturbance_estimate", "distribution"})
_PRESET_KEYS = frozenset({"base", *GAIN_FIELDS})
_DIST_KEYS = frozenset({"method", "reference", "rate_limit_n", "wrench_weight", "eps",
                        "fallback"})


def _gain_overrides(m: Mapping[str, Any], path: str, base: SmcGains) -> SmcGains:
    changes: dict[str, np.ndarray] = {}
    for name in GAIN_FIELDS:
        if name in m:
            lo = 0.0 if name in ("c_e", "k", "q", "delta", "estimator_gain", "approach_acc",
                                 "approach_speed") else None
            changes[name] = s.array(m, name, path, (6,), min=lo)
    try:
        return base.replace(**changes)
    except ValueError as exc:
        raise ConfigError(f"{path}: {exc}") from exc


def parse_control_config(doc: Mapping[str, Any]) -> ControlConfig:
    """Parse ``control:`` (optional: absent means the default preset, the estimate on and the
    default distribution)."""
    sec = s.section(doc, "control", default={})
    s.reject_unknown(sec, _CONTROL_KEYS, "control")
    presets: dict[str, SmcGains] = dict(PRESETS)
    user = s.section(sec, "presets", "control", default={})
    for name in user:
        path = f"control.presets.{name}"
        if not isinstance(name, str) or name in PRESETS or name == "paper":
            raise ConfigError(f"{path}: a preset name must be a new string (built-in presets: "
                              f"paper, {', '.join(sorted(PRESETS))})")
        body = s.section(user, name, "control.presets")
        s.reject_unknown(body, _PRESET_KEYS, path)
        base_name = s.string(body, "base", path, default="default", choices=tuple(PRESETS))
        presets[name] = _gain_overrides(body, path, PRESETS[base_name])
    preset = s.string(sec, "preset", "control", default="default")
    resolved = resolve_preset_name(preset)
    if resolved not in presets:
        raise ConfigError(f"control.preset: unknown preset {preset!r} "
                          f"(known: paper, {', '.join(sorted(presets))})")
    overrides = s.section(sec, "gains", "control", default={})
    s.reject_unknown(overrides, frozenset(GAIN_FIELDS), "control.gains")
    gains = _gain_overrides(overrides, "control.gains", presets[resolved])
    estimate = s.boolean(sec, "disturbance_estimate", "control", default=True)

    d = s.section(sec, "distribution", "control", default={})
    s.reject_unknown(d, _DIST_KEYS, "control.distribution")
    method = s.string(d, "method", "control.distribution", default="auto",
                      choices=DISTRIBUTION_METHODS)
    fallback = s.string(d, "fallback", "control.distribution", default="daqp-direct",
                        choices=FALLBACKS)
    reference = s.string(d, "reference", "control.distribution", default="mid",
                         choices=REFERENCES)
    rate = None
    if d.get("rate_limit_n") is not None:
        rate = s.number(d, "rate_limit_n", "control.distribution", min=0.0, min_exclusive=True)
    weight = s.number(d, "wrench_weight", "control.distribution", default=1.0e4, min=0.0,
                      min_exclusive=True)
    eps = s.number(d, "eps", "control.distribution", default=1.0e-7, min=0.0,
                   min_exclusive=True, max=1e-2)
    return ControlConfig(
        preset=resolved, gains=gains, disturbance_estimate=estimate,
        distribution=DistributionSettings(method, reference, rate, weight, eps, fallback),
        presets=presets,
    )
