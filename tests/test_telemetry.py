"""Telemetry: the .rrd a run writes (verified with `rerun rrd verify` and read back with the
SDK's chunk reader), the hot path under a stalled sender, the scene geometry, the sinks.

Rerun's analytics stay off: HOME and XDG_* point into the test's temp dir, CI is set (the SDK's
analytics pipeline is off on CI) and `rerun analytics disable` writes the opt-out there."""

from __future__ import annotations

import collections
import math
import socket
import subprocess
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import rerun as rr
from cdrpr.config import config_path
from cdrpr.controller import telemetry_scene as sc
from cdrpr.controller.kinematics import rotation
from cdrpr.controller.model import RobotModel
from cdrpr.controller.telemetry import Telemetry, TelemetryError
from cdrpr.tools.config_loader import load_config
from cdrpr.tools.telemetry_sinks import TelemetrySinks, _viewer_executable, parse_serve_address
from rerun.chunk import RrdReader

RATE = 200.0
N_CYCLES = 300


@pytest.fixture(autouse=True)
def offline_rerun(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[dict[str, str]]:
    home = tmp_path / "home"
    env = {"HOME": str(home), "XDG_CONFIG_HOME": str(home / ".config"),
           "XDG_DATA_HOME": str(home / ".local/share"), "XDG_CACHE_HOME": str(home / ".cache"),
           "CI": "1"}
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    home.mkdir()
    exe = _viewer_executable()
    if exe is not None:
        subprocess.run([exe, "analytics", "disable"], check=True, capture_output=True,
                       timeout=30)
    strict = rr.strict_mode()
    rr.set_strict_mode(True)  # a bad send_columns raises instead of logging a warning
    yield env
    rr.set_strict_mode(strict)


def _rerun_cli() -> str:
    exe = _viewer_executable()
    if exe is None:
        pytest.skip("the rerun CLI is not installed with rerun-sdk (rerun_cli/rerun missing)")
    return exe


def _motion(robot, n: int) -> np.ndarray:
    """Poses along a small motion: 20 mm heave and 2° pitch sines about the home pose."""
    t = np.arange(n) / RATE
    poses = np.tile(np.asarray(robot.home_pose), (n, 1))
    poses[:, 2] += 0.02 * np.sin(2 * np.pi * 0.8 * t)
    poses[:, 3] += math.radians(2.0) * np.sin(2 * np.pi * 0.5 * t)
    return poses


def _log_run(tel: Telemetry, model, robot, n: int, *, truth: bool = True) -> dict[str, np.ndarray]:
    poses = _motion(robot, n)
    est = poses + 1e-4
    tru = poses - 2e-4
    m = model.n_cables
    u = np.empty((n, m))
    for i in range(n):
        state = 1 if i < 100 else 2
        u[i] = 30.0 + 20.0 * np.sin(i / 30 + np.arange(m))
        tel.log_cycle(i / RATE, poses[i], est[i], tru[i] if truth else None, u[i], u[i] + 0.5,
                      model.lengths(est[i]), np.full(6, 0.001 * i), 150.0 + i, 3.0, state)
        if i in (20, 250):
            tel.log_event(i / RATE, "watchdog", f"test event at cycle {i}")
    return {"desired": poses, "estimate": est, "truth": tru, "tensions": u}


def _rows_per_entity(path: Path) -> collections.Counter[str]:
    rows: collections.Counter[str] = collections.Counter()
    for chunk in RrdReader(path).stream():
        if not chunk.is_static:
            rows[chunk.entity_path] += chunk.num_rows
    return rows


def _column(path: Path, entity: str, component: str) -> list:
    out: list[tuple[int, object]] = []
    for chunk in RrdReader(path).stream():
        if chunk.entity_path == entity and not chunk.is_static:
            rb = chunk.to_record_batch()
            out += zip(rb.column("cycle").to_pylist(), rb.column(component).to_pylist(),
                       strict=True)
    return [v for _, v in sorted(out, key=lambda p: p[0])]


def _static_entities(path: Path) -> set[str]:
    return {c.entity_path for c in RrdReader(path).stream() if c.is_static}


def test_recording_holds_the_scene_and_every_series(tmp_path, robot, model) -> None:
    cli = _rerun_cli()
    rrd = tmp_path / "run.rrd"
    tel = Telemetry(robot, TelemetrySinks(save=rrd), rate_hz=RATE, scene_hz=40.0)
    tel.set_state_names({1: "startup", 2: "tracking"})
    logged = _log_run(tel, model, robot, N_CYCLES)
    tel.close()
    assert tel.dropped == 0 and tel.warnings == []
    assert tel.rows_sent == N_CYCLES

    verify = subprocess.run([cli, "rrd", "verify", str(rrd)], capture_output=True, text=True,
                            timeout=60)
    assert verify.returncode == 0, verify.stdout + verify.stderr

    rows = _rows_per_entity(rrd)
    scene_rows = math.ceil(N_CYCLES / tel.scene_every)
    assert tel.scene_every == 5 and tel.scene_rows_sent == scene_rows
    for entity in ("world/estimate", "world/desired", "world/truth", "world/cables"):
        assert rows[f"/{entity}"] == scene_rows, entity
    series = [sc.pose_series(a) for a in sc.AXES]
    series += [sc.ERROR_POSITION, sc.ERROR_ANGLE, sc.TENSION, sc.CABLE_LENGTH, sc.SLIDING,
               sc.TIMING, sc.STATE_CODE]
    for entity in series:
        assert rows[f"/{entity}"] == N_CYCLES, entity
    assert rows[f"/{sc.EVENTS}"] == 2
    assert rows[f"/{sc.STATE}"] == 2          # 1 at cycle 0, 2 at cycle 100
    assert rows[f"/{sc.DROPPED}"] == tel.batches

    static = _static_entities(rrd)
    for entity in (sc.ANCHORS, sc.BOX["estimate"], sc.BOX["desired"], sc.BOX["truth"],
                   sc.CABLES, sc.STATE):
        assert f"/{entity}" in static, entity
    reader = RrdReader(rrd)
    assert len(reader.recordings()) == 1 and len(reader.blueprints()) == 1

    # Values: pitch [desired, estimate, truth] in degrees, the tensions and their limits,
    # the errors against the desired pose, 8 cables per scene row.
    pitch = np.array(_column(rrd, "/pose/rx", "Scalars:scalars"))
    for k, source in enumerate(sc.POSE_SOURCES):
        np.testing.assert_allclose(pitch[:, k], np.degrees(logged[source][:, 3]), rtol=1e-12)
    tension = np.array(_column(rrd, f"/{sc.TENSION}", "Scalars:scalars"))
    np.testing.assert_allclose(tension[:, :8], logged["tensions"])
    np.testing.assert_allclose(tension[:, 8:16], logged["tensions"] + 0.5)
    np.testing.assert_allclose(tension[:, 16:], [[robot.tension_min[0], robot.tension_max[0]]]
                               * N_CYCLES)
    err = np.array(_column(rrd, f"/{sc.ERROR_POSITION}", "Scalars:scalars"))
    np.testing.assert_allclose(err[:, :3], 0.1, atol=1e-9)   # estimate − desired = 0.1 mm
    np.testing.assert_allclose(err[:, 3:], -0.2, atol=1e-9)  # truth − desired = −0.2 mm
    timing = np.array(_column(rrd, f"/{sc.TIMING}", "Scalars:scalars"))
    np.testing.assert_allclose(timing[:, 0], 150.0 + np.arange(N_CYCLES))
    strips = _column(rrd, "/world/cables", "LineStrips3D:strips")
    assert all(len(row) == 8 for row in strips)
    first = np.array(strips[0], dtype=float)  # float32 in the file
    state = model.cable_state(logged["estimate"][0])
    np.testing.assert_allclose(first[:, 0], robot.base_anchors, atol=1e-6)
    np.testing.assert_allclose(first[:, 1], robot.base_anchors - state.lengths[:, None]
                               * state.units, atol=1e-6)


def test_any_cable_count_is_recorded_with_the_scene_at_its_scale(tmp_path) -> None:
    """A 12-cable robot on a 3 m frame: 12 cables per scene row, 2 × 12 tension series plus
    the limits, the radii scaled by the frame's span against the prototype's 1.776 m."""
    robot = load_config(config_path("twelve_cable.yaml")).robot
    model = RobotModel(robot)
    rrd = tmp_path / "twelve.rrd"
    tel = Telemetry(robot, TelemetrySinks(save=rrd), rate_hz=RATE, scene_hz=40.0)
    logged = _log_run(tel, model, robot, 60)
    tel.close()
    assert tel.dropped == 0 and tel.rows_sent == 60
    tension = np.array(_column(rrd, f"/{sc.TENSION}", "Scalars:scalars"))
    assert tension.shape == (60, 2 * 12 + 2)
    np.testing.assert_allclose(tension[:, :12], logged["tensions"])
    np.testing.assert_allclose(tension[:, 12:24], logged["tensions"] + 0.5)
    lengths = np.array(_column(rrd, f"/{sc.CABLE_LENGTH}", "Scalars:scalars"))
    np.testing.assert_allclose(lengths[0], model.lengths(logged["estimate"][0]), rtol=1e-12)
    strips = _column(rrd, "/world/cables", "LineStrips3D:strips")
    assert strips and all(len(row) == 12 for row in strips)
    radii = sc.scene_radii(robot)
    assert radii.anchor == pytest.approx(0.012 * 3.0 / 1.776)
    assert sc.scene_radii(load_config(None).robot) == sc.SceneRadii(0.002, 0.012, 0.003)


def test_log_cycle_never_blocks_when_the_sender_stalls(tmp_path, robot, model,
                                                       monkeypatch) -> None:
    gate = threading.Event()
    original = Telemetry._drain_once

    def stalled(self: Telemetry, paced: bool = False) -> None:
        gate.wait()
        original(self, paced)

    monkeypatch.setattr(Telemetry, "_drain_once", stalled)
    cap, extra = 256, 400
    rrd = tmp_path / "stalled.rrd"
    tel = Telemetry(robot, TelemetrySinks(save=rrd), rate_hz=RATE, buffer_cycles=cap,
                    drain_interval=0.01)
    x = np.asarray(robot.home_pose)
    u, lengths, s = np.full(8, 40.0), model.lengths(x), np.zeros(6)
    worst = 0.0
    for i in range(cap + extra):
        t0 = time.perf_counter()
        tel.log_cycle(i / RATE, x, x, x, u, u, lengths, s, 100.0, 2.0, 1)
        worst = max(worst, time.perf_counter() - t0)
    assert tel.dropped == extra and tel.pending == cap
    assert worst < 0.005, f"log_cycle took {worst * 1e3:.2f} ms with the sender stalled"
    gate.set()
    tel.close()
    assert tel.rows_sent == cap
    rows = _rows_per_entity(rrd)
    assert rows["/pose/x"] == cap
    assert len(_column(rrd, f"/{sc.TIMING}", "Scalars:scalars")) == cap


def test_rows_without_a_true_pose_carry_no_truth_instances(tmp_path, robot, model) -> None:
    rrd = tmp_path / "mixed.rrd"
    tel = Telemetry(robot, TelemetrySinks(save=rrd), rate_hz=RATE, scene_hz=50.0)
    x = np.asarray(robot.home_pose)
    u, lengths, s = np.full(8, 40.0), model.lengths(x), np.zeros(6)
    n = 60
    for i in range(n):
        tel.log_cycle(i / RATE, x, x, x + 0.001 if i % 3 == 0 else None, u, u, lengths, s,
                      1.0, 1.0, 0)
    tel.close()
    z = _column(rrd, "/pose/z", "Scalars:scalars")
    assert [len(row) for row in z] == [3 if i % 3 == 0 else 2 for i in range(n)]
    assert all(row[2] == pytest.approx(x[2] + 0.001) for row in z[::3])
    err = _column(rrd, f"/{sc.ERROR_ANGLE}", "Scalars:scalars")
    assert [len(row) for row in err] == [6 if i % 3 == 0 else 3 for i in range(n)]
    rows = _rows_per_entity(rrd)
    # Scene every 4th cycle; the true pose only where the cycle also has one (every 12th).
    assert rows["/world/estimate"] == n // 4 and rows["/world/truth"] == n // 12


def test_after_close_samples_are_dropped_not_raised(tmp_path, robot) -> None:
    tel = Telemetry(robot, TelemetrySinks(save=tmp_path / "c.rrd"), rate_hz=RATE)
    tel.close()
    tel.close()  # idempotent
    x = np.asarray(robot.home_pose)
    tel.log_cycle(0.0, x, x, None, np.zeros(8), np.zeros(8), np.ones(8), np.zeros(6), 1, 1, 0)
    assert tel.dropped == 1


def test_bad_sample_names_the_argument(tmp_path, robot) -> None:
    with Telemetry(robot, TelemetrySinks(save=tmp_path / "b.rrd"), rate_hz=RATE) as tel:
        x = np.asarray(robot.home_pose)
        with pytest.raises(ValueError, match="tensions_meas: expected shape \\(8,\\)"):
            tel.log_cycle(0.0, x, x, None, np.zeros(8), np.zeros(7), np.ones(8), np.zeros(6),
                          1.0, 1.0, 0)
        with pytest.raises(ValueError, match="compute_us: expected a number"):
            tel.log_cycle(0.0, x, x, None, np.zeros(8), np.zeros(8), np.ones(8), np.zeros(6),
                          "slow", 1.0, 0)
        assert tel.pending == 0


def test_quaternions_match_the_rotation_convention() -> None:
    rng = np.random.default_rng(3)
    angles = rng.uniform(-0.8, 0.8, (50, 3))
    q = sc.quaternions_xyzw(angles)
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-14)
    for a, (x, y, z, w) in zip(angles, q, strict=True):
        r_q = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ])
        np.testing.assert_allclose(r_q, rotation(*a), atol=1e-14)


def test_cable_segments_match_the_model(robot, model) -> None:
    poses = _motion(robot, 20)
    seg = sc.cable_segments(np.asarray(robot.base_anchors), np.asarray(robot.cable_points),
                            poses)
    for pose, s in zip(poses, seg, strict=True):
        state = model.cable_state(pose)
        np.testing.assert_allclose(np.linalg.norm(s[:, 0] - s[:, 1], axis=1), state.lengths,
                                   atol=1e-12)


def test_platform_box_and_tension_colors(robot) -> None:
    box = sc.platform_box(robot)
    np.testing.assert_allclose(box.half_size, [0.09, 0.24, 0.049])
    np.testing.assert_allclose(box.center, [0.0, 0.0, 0.049])
    assert np.allclose(sc.platform_box(robot, 0.2).half_size[2], 0.1)
    with pytest.raises(ValueError, match="box height"):
        sc.platform_box(robot, -1.0)
    lo, hi = np.asarray(robot.tension_min), np.asarray(robot.tension_max)
    c = sc.tension_colors(np.concatenate([lo[:4], hi[4:]]), lo, hi)
    assert tuple(c[0]) == (59, 76, 192, 255) and tuple(c[7]) == (180, 4, 38, 255)
    below_above = sc.tension_colors(np.concatenate([lo[:4] - 50, hi[4:] + 50]), lo, hi)
    np.testing.assert_array_equal(below_above, c)


def test_serve_address_parsing() -> None:
    assert parse_serve_address("") == ("127.0.0.1", 9876)
    assert parse_serve_address(":9999") == ("127.0.0.1", 9999)
    assert parse_serve_address("0.0.0.0") == ("0.0.0.0", 9876)
    assert parse_serve_address("localhost:1234") == ("localhost", 1234)
    assert parse_serve_address("[::1]:1234") == ("::1", 1234)
    for bad, msg in (("host:http", "not an integer"), (":0", "1..65535"),
                     ("::1", "IPv6"), ("[::1", "unclosed")):
        with pytest.raises(TelemetryError, match=msg):
            parse_serve_address(bad)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_serve_binds_loopback_and_refuses_a_busy_port(tmp_path, robot) -> None:
    port = _free_port()
    with Telemetry(robot, TelemetrySinks(serve=f":{port}", save=tmp_path / "s.rrd"),
                   rate_hz=RATE) as tel:
        assert tel.server_uri == f"rerun+http://127.0.0.1:{port}/proxy"
        busy = f"--rerun-serve: cannot listen on 127.0.0.1:{port}"
        with pytest.raises(TelemetryError, match=busy):
            Telemetry(robot, TelemetrySinks(serve=f"127.0.0.1:{port}"), rate_hz=RATE)


def test_sink_errors_name_the_flag(tmp_path, robot) -> None:
    with pytest.raises(TelemetryError, match="--rerun-save: directory"):
        Telemetry(robot, TelemetrySinks(save=tmp_path / "missing" / "a.rrd"), rate_hz=RATE)
    with pytest.raises(TelemetryError, match="--rerun-connect: URL must start"):
        Telemetry(robot, TelemetrySinks(connect="http://127.0.0.1:9876/proxy"), rate_hz=RATE)
    with pytest.raises(TelemetryError, match="--rerun-connect: URL path must be /proxy"):
        Telemetry(robot, TelemetrySinks(connect="rerun+http://127.0.0.1:9876"), rate_hz=RATE)
    with pytest.raises(ValueError, match="scene_hz"):
        Telemetry(robot, TelemetrySinks(), rate_hz=RATE, scene_hz=500.0)
    with pytest.raises(ValueError, match="buffer_cycles"):
        Telemetry(robot, TelemetrySinks(), rate_hz=RATE, buffer_cycles=1)


def test_spawn_without_a_display_warns_and_keeps_the_other_sinks(tmp_path, robot,
                                                                 monkeypatch) -> None:
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr("sys.platform", "linux")
    alone = Telemetry(robot, TelemetrySinks(spawn=True), rate_hz=RATE)
    assert not alone.enabled
    assert any("--rerun-spawn: no display" in w for w in alone.warnings)
    assert any("telemetry is off" in w for w in alone.warnings)
    x = np.asarray(robot.home_pose)
    alone.log_cycle(0.0, x, x, None, np.zeros(8), np.zeros(8), np.ones(8), np.zeros(6), 1, 1, 0)
    assert alone.dropped == 1
    alone.close()
    with Telemetry(robot, TelemetrySinks(spawn=True, save=tmp_path / "k.rrd"),
                   rate_hz=RATE) as both:
        assert both.enabled and len(both.warnings) == 1


def test_the_devices_are_recorded_drive_torque_state_and_every_heartbeat(tmp_path, robot,
                                                                          model) -> None:
    """With the hardware's snapshot the ring carries each drive's torque actual and CiA 402
    state and each node's heartbeat NMT state and age (ms); a node never heard is NaN, the
    node series are named from the snapshot; a row without a snapshot carries none."""
    m = model.n_cables
    nodes = tuple(range(1, m + 1)) + tuple(range(0x11, 0x11 + m)) + tuple(range(0x21, 0x21 + m))
    snap = SimpleNamespace(drive_torque_actual=np.zeros(m), drive_states=np.full(m, 5),
                           heartbeat_state=np.full(3 * m, 5), heartbeat_nodes=nodes,
                           heartbeat_age=np.zeros(3 * m, dtype=np.int64),
                           node_names={n: f"dev {n:02X}" for n in nodes[:-1]})
    rrd = tmp_path / "dev.rrd"
    tel = Telemetry(robot, TelemetrySinks(save=rrd), rate_hz=RATE)
    x = np.asarray(robot.home_pose, dtype=float)
    u, lengths, s = np.full(m, 30.0), model.lengths(x), np.zeros(6)
    n = 40
    for i in range(n):
        snap.drive_torque_actual[:] = 0.01 * i + np.arange(m)
        snap.heartbeat_age[:] = i % 40
        snap.heartbeat_age[-1] = 1 << 60              # the last node never heard
        tel.log_cycle(i / RATE, x, x, None, u, u, lengths, s, 1.0, 1.0, 2,
                      snap if i < n - 1 else None)
    tel.close()
    assert tel.dropped == 0 and tel.warnings == []
    torque = np.array(_column(rrd, f"/{sc.DRIVE_TORQUE}", "Scalars:scalars"))
    assert torque.shape == (n - 1, m)                 # the row without a snapshot left out
    np.testing.assert_allclose(torque[:, 2], 0.01 * np.arange(n - 1) + 2)
    age = np.array(_column(rrd, f"/{sc.HEARTBEAT_AGE}", "Scalars:scalars"), dtype=float)
    np.testing.assert_allclose(age[:, 0], np.arange(n - 1) * 1e3 / RATE)   # cycles → ms
    assert np.isnan(age[:, -1]).all()
    assert np.array(_column(rrd, f"/{sc.DRIVE_STATE}", "Scalars:scalars")).max() == 5
    assert np.array(_column(rrd, f"/{sc.NMT_STATE}", "Scalars:scalars")).shape == (n - 1,
                                                                                   3 * m)
    names = [c.to_record_batch() for c in RrdReader(rrd).stream()
             if c.entity_path == f"/{sc.HEARTBEAT_AGE}" and c.is_static]
    labels = names[0].column("SeriesLines:names").to_pylist()[0]
    assert labels[0] == "dev 01" and labels[-1] == f"node 0x{nodes[-1]:02X}"
    with Telemetry(robot, TelemetrySinks(save=tmp_path / "few.rrd"), rate_hz=RATE) as other:
        snap.heartbeat_nodes = nodes[:-1]
        with pytest.raises(ValueError, match=rf"^log_cycle devices: {3 * m - 1} nodes, the "
                           rf"telemetry records {3 * m} "):
            other.log_cycle(0.0, x, x, None, u, u, lengths, s, 1.0, 1.0, 2, snap)
