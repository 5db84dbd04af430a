"""The ``control:`` section: presets as printed in the paper, overrides, errors naming the key."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from cdrpr.config.schema import ConfigError
from cdrpr.controller import control_config as cc
from cdrpr.controller import tension
from cdrpr.tools.config_loader import load_config


def test_paper_presets_as_printed() -> None:
    p = cc.PAPER_PRESETS
    expected = {   # section 5: Ce per axis, Q (all axes), K = 2, Δ = 5
        "paper-heave-step": ([15, 15, 25, 15, 15, 15], 8),
        "paper-sway": ([40, 15, 20, 15, 15, 15], 8),
        "paper-surge": ([15, 25, 20, 15, 15, 15], 12),
        "paper-heave": ([15, 15, 55, 15, 15, 15], 7),
        "paper-pitch": ([15, 15, 20, 80, 15, 15], 12),
        "paper-roll": ([15, 25, 20, 15, 50, 15], 13),
        "paper-yaw": ([15, 15, 20, 15, 15, 45], 12),
    }
    assert set(p) == set(expected)
    for name, (c_e, q) in expected.items():
        np.testing.assert_array_equal(p[name].c_e, c_e)
        np.testing.assert_array_equal(p[name].q, np.full(6, q))
        np.testing.assert_array_equal(p[name].k, np.full(6, 2.0))
        np.testing.assert_array_equal(p[name].delta, np.full(6, 5.0))


def test_shipped_config_and_absent_section() -> None:
    cfg = load_config()
    assert cfg.control.preset == "default"
    assert cfg.control.disturbance_estimate
    assert cfg.control.distribution.method == "auto"
    absent = cc.parse_control_config({})
    assert absent.preset == "default" and absent.distribution == cc.DistributionSettings()
    assert cc.DISTRIBUTION_METHODS == tension.METHODS
    assert cc.FALLBACKS == tension.FALLBACKS


def test_paper_resolves_per_trajectory() -> None:
    c = cc.parse_control_config({})
    assert c.gains_for("paper", "roll") is cc.PRESETS["paper-roll"]
    assert c.gains_for("paper", "heave-step") is cc.PRESETS["paper-heave-step"]
    assert c.gains_for("paper", "wave") is cc.PRESETS["paper-heave-step"]
    assert c.gains_for("paper-yaw") is cc.PRESETS["paper-yaw"]
    with pytest.raises(ConfigError, match="unknown preset"):
        c.gains_for("fast")


def test_overrides_and_user_presets() -> None:
    doc: dict[str, Any] = {"control": {
        "preset": "mine",
        "gains": {"q": 30, "c_e": [1, 2, 3, 4, 5, 6]},
        "presets": {"mine": {"base": "paper-roll", "estimator_gain": 5}},
        "disturbance_estimate": False,
        "distribution": {"method": "osqp", "reference": "previous", "rate_limit_n": 3},
    }}
    c = cc.parse_control_config(doc)
    assert c.preset == "mine" and not c.disturbance_estimate
    np.testing.assert_array_equal(c.gains.q, np.full(6, 30.0))
    np.testing.assert_array_equal(c.gains.c_e, [1, 2, 3, 4, 5, 6])
    np.testing.assert_array_equal(c.gains.estimator_gain, np.full(6, 5.0))
    np.testing.assert_array_equal(c.presets["mine"].q, np.full(6, 13.0))   # the base's
    assert c.distribution.reference == "previous" and c.distribution.rate_limit_n == 3.0
    kwargs = c.distribution.distributor_kwargs()
    assert kwargs["method"] == "osqp" and kwargs["fallback"] == "daqp-direct"


@pytest.mark.parametrize(("doc", "match"), [
    ({"control": {"preset": "nope"}}, r"control\.preset: unknown preset"),
    ({"control": {"gain": {}}}, r"control\.gain: unknown key"),
    ({"control": {"gains": {"c_e": [1, 2]}}}, r"control\.gains\.c_e: must have 6 entries"),
    ({"control": {"gains": {"c_e": 0}}}, r"control\.gains: SmcGains\.c_e: every entry must be > 0"),
    ({"control": {"gains": {"q": -1}}}, r"control\.gains\.q: every entry must be >= 0"),
    ({"control": {"gains": {"d_lower": 5, "d_upper": 1}}}, r"control\.gains: .*d_upper"),
    ({"control": {"presets": {"default": {}}}}, r"control\.presets\.default: a preset name"),
    ({"control": {"presets": {"x": {"base": "y"}}}}, r"control\.presets\.x\.base: must be one"),
    ({"control": {"disturbance_estimate": "yes"}}, r"control\.disturbance_estimate: must be"),
    ({"control": {"distribution": {"method": "lp"}}}, r"control\.distribution\.method"),
    ({"control": {"distribution": {"fallback": "closed-form"}}},
     r"control\.distribution\.fallback"),
    ({"control": {"distribution": {"rate_limit_n": 0}}}, r"control\.distribution\.rate_limit_n"),
    ({"control": {"distribution": {"eps": 1}}}, r"control\.distribution\.eps"),
])
def test_errors_name_the_key(doc: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        cc.parse_control_config(doc)
