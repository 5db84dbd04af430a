"""Where the telemetry goes: the ``--rerun-*`` options' values as Rerun sinks.

`TelemetrySinks` (``--rerun-save FILE.rrd``, ``--rerun-spawn``, ``--rerun-connect URL``,
``--rerun-serve [ADDR]``; any combination) checks each value and opens its sink for
`controller.telemetry.Telemetry`: a .rrd file, a spawned local viewer, a gRPC client to a
running viewer, a gRPC server for a remote viewer (127.0.0.1 by default). A bad value raises
`TelemetryError` naming the flag; a viewer that cannot be spawned (no display) is a warning.
"""

from __future__ import annotations

import os
import shutil
import socket
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import rerun as rr
from cdrpr.controller.telemetry import TelemetryError

DEFAULT_GRPC_PORT = 9876
DEFAULT_SERVE_HOST = "127.0.0.1"
_URL_SCHEMES = ("rerun://", "rerun+http://", "rerun+https://")


@dataclass(frozen=True)
class TelemetrySinks:
    """Where the recording goes; any combination."""

    save: Path | None = None     # --rerun-save FILE.rrd
    spawn: bool = False          # --rerun-spawn (local viewer)
    connect: str | None = None   # --rerun-connect URL (rerun+http://HOST:PORT/proxy)
    serve: str | None = None     # --rerun-serve [ADDR]: "" = 127.0.0.1:9876; HOST, :PORT, HOST:PORT

    @property
    def any(self) -> bool:
        return self.save is not None or self.spawn or self.connect is not None \
            or self.serve is not None

    def open(self, warn: Callable[[str], None]) -> tuple[list[object], str | None]:
        """The Rerun sinks (`RecordingStream.set_sinks`) and the gRPC server's URI (None
        without ``serve``); raises `TelemetryError` naming the flag. A sink that cannot be
        opened but need not stop the run (no display for ``spawn``) is a warning."""
        server_uri: str | None = None
        out: list[object] = []
        serve_port: int | None = None
        if self.save is not None:
            path = Path(self.save)
            if not path.parent.is_dir():
                raise TelemetryError(f"--rerun-save: directory {str(path.parent)!r} does not "
                                     "exist")
            if path.is_dir():
                raise TelemetryError(f"--rerun-save: {str(path)!r} is a directory, give a "
                                     "file name")
            out.append(rr.FileSink(path))
        if self.serve is not None:
            host, serve_port = parse_serve_address(self.serve)
            _check_port_free(host, serve_port, "--rerun-serve")
            server = rr.GrpcServerSink(bind_ip=host, port=serve_port)
            server_uri = server.uri
            out.append(server)
        urls: list[str] = []
        if self.connect is not None:
            _check_url(self.connect)
            urls.append(self.connect)
        if self.spawn:
            url = _spawn_viewer(warn, avoid_port=serve_port)
            if url is not None and url not in urls:
                urls.append(url)
        for url in urls:
            try:
                out.append(rr.GrpcSink(url))
            except RuntimeError as exc:
                raise TelemetryError(f"--rerun-connect: {exc}") from None
        if self.any and not out:
            warn("telemetry: no sink could be opened; telemetry is off for this run")
        return out, server_uri


def parse_serve_address(addr: str) -> tuple[str, int]:
    """``--rerun-serve`` address: "" → 127.0.0.1:9876; "HOST", ":PORT", "HOST:PORT",
    "[IPv6]:PORT"."""
    text = addr.strip()
    host, port_text = DEFAULT_SERVE_HOST, ""
    if text.startswith("["):
        end = text.find("]")
        if end < 0:
            raise TelemetryError(f"--rerun-serve: unclosed '[' in address {addr!r}")
        host, rest = text[1:end], text[end + 1:]
        if rest and not rest.startswith(":"):
            raise TelemetryError(f"--rerun-serve: expected ':PORT' after ']' in {addr!r}")
        port_text = rest[1:]
    elif text.count(":") == 1:
        h, port_text = text.split(":")
        host = h or DEFAULT_SERVE_HOST
    elif text.count(":") > 1:
        raise TelemetryError(f"--rerun-serve: write an IPv6 address as [ADDR]:PORT, got {addr!r}")
    elif text:
        host = text
    port = DEFAULT_GRPC_PORT
    if port_text:
        try:
            port = int(port_text)
        except ValueError:
            raise TelemetryError(f"--rerun-serve: port is not an integer: {port_text!r}") from None
        if not 0 < port < 65536:
            raise TelemetryError(f"--rerun-serve: port must be in 1..65535, got {port}")
    try:
        socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
    except socket.gaierror as exc:
        raise TelemetryError(f"--rerun-serve: cannot resolve host {host!r}: {exc}") from None
    return host, port


def _check_port_free(host: str, port: int, flag: str) -> None:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    with socket.socket(family, socket.SOCK_STREAM) as s:
        try:
            s.bind((host, port))
        except OSError as exc:
            raise TelemetryError(f"{flag}: cannot listen on {host}:{port}: "
                                 f"{exc.strerror}") from None


def _check_url(url: str) -> None:
    if not url.startswith(_URL_SCHEMES):
        raise TelemetryError("--rerun-connect: URL must start with one of "
                             f"{', '.join(_URL_SCHEMES)}, got {url!r} (e.g. rerun+http://127.0.0.1:9876/proxy)")
    if not url.rstrip("/").endswith("/proxy"):
        raise TelemetryError(f"--rerun-connect: URL path must be /proxy, got {url!r}")


def _viewer_executable() -> str | None:
    """The viewer binary shipped with rerun-sdk, else `rerun` on PATH."""
    try:
        import rerun_cli
        bundled = Path(rerun_cli.__file__).with_name("rerun")
        if bundled.is_file() and os.access(bundled, os.X_OK):
            return str(bundled)
    except ImportError:
        pass
    return shutil.which("rerun")


def _display_problem() -> str | None:
    if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY")
                                                 or os.environ.get("WAYLAND_DISPLAY")):
        return "no display (DISPLAY and WAYLAND_DISPLAY are unset)"
    return None


def _spawn_viewer(warn: Callable[[str], None], avoid_port: int | None) -> str | None:
    """Start the bundled viewer on a free one of the default ports; its URL, or None with a
    warning (no display, no binary, a failed start)."""
    problem = _display_problem()
    exe = _viewer_executable()
    if problem is None and exe is None:
        problem = "no viewer binary (rerun-sdk's `rerun` not found)"
    if problem is not None:
        warn(f"--rerun-spawn: {problem}; not spawning a viewer. Save the run with "
                   "--rerun-save FILE.rrd or serve it with --rerun-serve and view it "
                   "elsewhere (docs/telemetry.md)")
        return None
    port = DEFAULT_GRPC_PORT + 1 if avoid_port == DEFAULT_GRPC_PORT else DEFAULT_GRPC_PORT
    try:
        rr.spawn(port=port, connect=False, executable_path=exe,
                 recording=rr.RecordingStream("cdrpr-spawn"))
    except Exception as exc:
        warn(f"--rerun-spawn: the viewer did not start ({exc}); continuing without it")
        return None
    return f"rerun+http://127.0.0.1:{port}/proxy"
