"""Device ranges as configuration (drivers/device_ranges.py): every cable's limits must fit its
tension sensor's full scale and its drive's torque range, with one count at most 0.1 % of full
scale; a misfit is refused when the file is read, naming the key and the numbers; what the
nodes report at commissioning is held against what the file states."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

import pytest
import yaml
from cdrpr.config import config_path
from cdrpr.config.schema import ConfigError
from cdrpr.drivers.canopen_config import canopen_config_of
from cdrpr.drivers.device_ranges import configured_scales, device_ranges, expected_scales
from cdrpr.drivers.pdo_codec import DeviceScales
from cdrpr.tools.cli import main
from cdrpr.tools.config_loader import load_config

CONFIG = config_path("prototype.yaml").parent


def _doc(name: str) -> dict[str, Any]:
    return yaml.safe_load((CONFIG / name).read_text(encoding="utf-8"))


def _network(doc: dict[str, Any]):  # type: ignore[no-untyped-def]
    return canopen_config_of(doc, CONFIG)


@pytest.mark.parametrize("name", ["prototype.yaml", "crane_8.yaml", "six_cable.yaml",
                                  "twelve_cable.yaml"])
def test_the_shipped_robots_fit_their_devices(name: str) -> None:
    cfg = load_config(CONFIG / name)
    net = canopen_config_of(cfg.raw, cfg.path.parent)
    sensors, drives = device_ranges(net, configured_scales(net), cfg.robot.tension_min,
                                    cfg.robot.tension_max, cfg.robot.drum_radius)
    assert len(sensors) == len(drives) == cfg.robot.n_cables
    for s in sensors:
        assert s.need_high <= s.full_scale <= s.high and s.resolution_pct <= 0.1
    for d in drives:
        assert d.low <= d.need_low and d.need_high <= d.high
        assert d.resolution_pct == pytest.approx(0.1)         # 1 ‰ of the rated torque


def test_crane_ranges_in_can_map(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["can-map", "--no-frames", "--config", str(CONFIG / "crane_8.yaml")]) == 0
    dev = json.loads(capsys.readouterr().out)["devices"]
    s, d = dev["tension_sensors"][0], dev["drives"][0]
    assert (s["full_scale"], s["resolution"], s["needed"]) == (5000.0, 0.01, [100.0, 4000.0])
    assert s["full_scale_from"] == "canopen.devices.tension.full_scale_n"
    assert s["resolution_pct_of_full_scale"] == pytest.approx(2e-4)
    assert (d["full_scale"], d["resolution"]) == (100.0, pytest.approx(0.1))
    assert d["wire_range"] == [-3276.7, 3276.7]
    assert d["needed"] == [pytest.approx(6.0), pytest.approx(240.0)]    # 100-4000 N × 0.06 m
    assert len(dev["drives"]) == 8


def test_a_5_kn_sensor_and_a_300_nm_drive_fit() -> None:
    doc = _doc("crane_8.yaml")
    doc["canopen"]["devices"]["drive"]["rated_torque_nm"] = 300.0
    doc["cables"]["tension_max"] = 4900.0
    net = _network(doc)
    sensors, drives = device_ranges(net, configured_scales(net), [100.0] * 8, [4900.0] * 8,
                                    0.06)
    assert drives[0].full_scale == 300.0 and drives[0].resolution == pytest.approx(0.3)
    assert sensors[0].full_scale == 5000.0


@pytest.mark.parametrize(("change", "message"), [
    (lambda d: d["cables"].update(tension_max=6000.0),
     "cables.tension_max: 6000 N for cable 1 exceeds tension sensor 1's full scale 5000 N "
     "(canopen.devices.tension.full_scale_n)"),
    (lambda d: d["canopen"]["devices"]["tension"].update(full_scale_n=5.0),
     "cables.tension_max: 4000 N for cable 1 exceeds tension sensor 1's full scale 5 N"),
    (lambda d: d["canopen"]["devices"]["tension"].update(decimals=0, full_scale_n=500.0),
     None),
    (lambda d: d["canopen"]["devices"]["drive"].update(rated_torque_nm=4.0),
     "cables.tension_max: cable 1's torque window [6, 240] N·m (tension limits × "
     "winch.drum_radius) exceeds drive 1's ±131.068 N·m (±32767 ‰ of 0x6071 at the rated "
     "torque 4 N·m, canopen.devices.drive.rated_torque_nm)"),
    (lambda d: d["canopen"]["devices"]["tension"].update(range=[0.0, 3000.0]),
     "canopen.devices.tension.range: its high end 3000 N is below cables.tension_max 4000 N"),
    (lambda d: d["canopen"]["devices"]["tension"].update(range=[200.0, 5000.0]),
     "canopen.devices.tension.range: its low end 200 N is above cables.tension_min 100 N"),
    (lambda d: d["canopen"]["devices"]["drive"].update(full_scale_n=300.0),
     "canopen.devices.drive.full_scale_n: only canopen.devices.tension has full_scale_n"),
    (lambda d: d["canopen"]["devices"]["drive"].update(rated_torque_nm=-1.0),
     "canopen.devices.drive.rated_torque_nm: must be > 0.0, got -1.0"),
])
def test_a_misfit_is_refused_naming_the_key(change: Any, message: str | None) -> None:
    doc = _doc("crane_8.yaml")
    change(doc)
    if message is None:     # 500 N full scale, tension_max 4000: the limit is named first
        doc["cables"]["tension_max"] = 400.0
        message = ("canopen.devices.tension.decimals: one count of tension sensor 1 is 1 N, "
                   "0.2 % of its 500 N full scale (at most 0.1 %)")
    with pytest.raises(ConfigError) as err:
        _network(doc)
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)


def test_an_int16_process_value_carries_327_n(tmp_path: Path) -> None:
    """The old frame map's limit, now a configuration error: a 16-bit process value at two
    decimals cannot carry the crane's kN tensions."""
    eds = (CONFIG / "tension_cia404.eds").read_text(encoding="utf-8")
    head, tail = eds.split("[9130sub1]", 1)
    tail = tail.replace("DataType=0x0004", "DataType=0x0003", 1)
    (tmp_path / "ai16.eds").write_text(head + "[9130sub1]" + tail, encoding="utf-8")
    doc = _doc("crane_8.yaml")
    doc["canopen"]["devices"]["tension"]["eds"] = str(tmp_path / "ai16.eds")
    with pytest.raises(ConfigError, match=r"^canopen\.devices\.tension\.full_scale_n: 5000 N, "
                       r"more than the tension sensors' process value carries \(327\.67 N"):
        _network(doc)
    del doc["canopen"]["devices"]["tension"]["full_scale_n"]
    with pytest.raises(ConfigError, match=r"^cables\.tension_max: 4000 N for cable 1 exceeds "
                       r"tension sensor 1's full scale 327\.67 N \(what 0x9130:1 \(INT16\) "
                       r"carries at 2 decimals\)"):
        _network(doc)


def test_a_misfit_exits_2_with_one_line(tmp_path: Path,
                                        capsys: pytest.CaptureFixture[str]) -> None:
    doc = _doc("crane_8.yaml")
    doc["cables"]["tension_max"] = 6000.0
    path = tmp_path / "crane.yaml"
    path.write_text(yaml.safe_dump(doc), encoding="utf-8")
    assert main(["can-map", "--no-frames", "--config", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cables.tension_max: 6000 N" in err


def test_what_the_nodes_report_is_held_against_the_file() -> None:
    doc = _doc("crane_8.yaml")
    doc["canopen"]["devices"]["tension"]["decimals"] = 2
    net = _network(doc)
    good = configured_scales(net)
    assert good.rated_torque_mnm == (100_000,) * 8 and good.tension_decimals == (2,) * 8
    assert expected_scales(net, good) is None
    rated = list(good.rated_torque_mnm)
    rated[2] = 4000
    bad = DeviceScales(tuple(rated), good.encoder_preset, good.tension_decimals,
                       good.tension_unit)
    assert expected_scales(net, bad) == ("node 0x03 (drive 3): 0x6076 (rated torque) is 4000 "
                                         "mN·m, canopen.devices.drive.rated_torque_nm says "
                                         "100 N·m")
    digits = DeviceScales(good.rated_torque_mnm, good.encoder_preset, (2,) * 7 + (3,),
                          good.tension_unit)
    assert expected_scales(net, digits) == ("node 0x28 (tension sensor 8): 0x6132 (decimal "
                                            "digits) is 3, canopen.devices.tension.decimals "
                                            "says 2")
    plain = copy.deepcopy(_doc("crane_8.yaml"))
    del plain["canopen"]["devices"]["drive"]["rated_torque_nm"]
    assert expected_scales(_network(plain), bad) is None      # nothing stated: nothing held


def test_an_eds_without_the_scaling_objects_is_named(tmp_path: Path) -> None:
    eds = (CONFIG / "drive_cia402_crane.eds").read_text(encoding="utf-8")
    head, tail = eds.split("[6076]", 1)
    tail = tail.split("\n[", 1)[1]
    (tmp_path / "no6076.eds").write_text(head + "[" + tail, encoding="utf-8")
    doc = _doc("crane_8.yaml")
    del doc["canopen"]["devices"]["drive"]["rated_torque_nm"]
    doc["canopen"]["devices"]["drive"]["eds"] = str(tmp_path / "no6076.eds")
    with pytest.raises(ConfigError, match=r"^canopen\.devices\.drive\.eds: no6076\.eds has no "
                       r"0x6076:0, which scales the cyclic values$"):
        _network(doc)
    unit = (CONFIG / "tension_cia404.eds").read_text(encoding="utf-8").replace(
        "DefaultValue=0x00210000", "DefaultValue=0x00220000")          # 0x22: not newtons
    (tmp_path / "volts.eds").write_text(unit, encoding="utf-8")
    doc = _doc("crane_8.yaml")
    doc["canopen"]["devices"]["tension"]["eds"] = str(tmp_path / "volts.eds")
    with pytest.raises(ConfigError, match=r"^canopen\.devices\.tension\.eds: tension sensor 1: "
                       r"0x6131 unit 0x00220000 is not newtons"):
        _network(doc)


def test_the_drives_max_torque_bounds_the_window() -> None:
    """0x6072 as set in the drives: the crane's 240 N·m window fits 3000 ‰ of 100 N·m (the
    emulated 300 N·m drive) and not 2000 ‰."""
    doc = _doc("crane_8.yaml")
    doc["canopen"]["devices"]["drive"]["max_torque_permille"] = 3000
    net = _network(doc)
    _, drives = device_ranges(net, configured_scales(net), [100.0] * 8, [4000.0] * 8, 0.06)
    assert (drives[0].low, drives[0].high) == (pytest.approx(-300.0), pytest.approx(300.0))
    doc["canopen"]["devices"]["drive"]["max_torque_permille"] = 2000
    with pytest.raises(ConfigError, match=r"^cables\.tension_max: cable 1's torque window "
                       r"\[6, 240\] N·m .* exceeds drive 1's ±200 N·m \(canopen\.devices\.drive"
                       r"\.max_torque_permille 2000 ‰ \(0x6072\) at the rated torque 100 N·m"):
        _network(doc)
