"""A loopback CAN bridge for two processes on a machine without vcan: a server that speaks
python-can-remote's protocol on 127.0.0.1 and a free port; the clients are stock
python-can-remote clients, ``can.Bus(interface="remote", channel=bridge.url)``.

Two servers (``Bridge(server=...)``):

- ``"relay"`` (default): `sim.relay`, one thread relaying the binary frame messages as they
  are. Measured on the 2-core machine at 200 Hz, two processes: lockstep 363 cycles/s; at the
  wall clock 99.7 % of SYNC answers (16 frames) complete within half a period, median 1.1 ms.
- ``"remote"``: python-can-remote's own server (``python -m can_remote -i virtual``), which
  gives each client a python-can virtual bus and two threads: 214 cycles/s, 83 % within half
  a period, median 2.2 ms (docs/emulator.md).

Both: a client does not see its own frames; frames from one client arrive at every other
client in the order they were sent (one TCP stream each way); a client hears only frames sent
after its own connection was accepted, so a sender must wait until its peer is there (the
emulator announces itself with heartbeats every 200 ms).

The server binds 127.0.0.1 unless another host is given explicitly; never 0.0.0.0 by default.
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import TracebackType

import can

DEFAULT_HOST = "127.0.0.1"
#: "relay": `sim.relay`, python-can-remote's protocol from one thread (default);
#: "remote": python-can-remote's own server. The clients are the same.
SERVERS = ("relay", "remote")


def connect_remote(url: str, **kwargs: object) -> can.BusABC:
    """A python-can-remote client bus on the bridge or server at ``url``, tuned
    (`tune_remote_bus`)."""
    bus = can.Bus(interface="remote", channel=url, **kwargs)
    tune_remote_bus(bus)
    return bus


class BridgeError(RuntimeError):
    """The bridge server did not start (or died); the message carries its log's tail."""


def tune_remote_bus(bus: can.BusABC) -> bool:
    """Switch Nagle's algorithm off on a python-can-remote client's socket (the server does
    it on its side; the client does not): without it, bursts of small frames (the 8 drive
    commands, the 16 sensor answers) wait for TCP acknowledgements, up to tens of ms. Returns
    False for buses that are not remote clients (nothing to do)."""
    sock = getattr(bus, "socket", None)
    if not isinstance(sock, socket.socket) or not hasattr(bus, "remote_protocol"):
        return False
    sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return True


def free_port(host: str = DEFAULT_HOST) -> int:
    """A TCP port that is free on ``host`` right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return int(sock.getsockname()[1])


def _probe(host: str, port: int) -> bool:
    """True when ``host:port`` answers HTTP as a python-can-remote server (its Server header
    names python-can); a port some other program listens on does not pass."""
    try:
        with socket.create_connection((host, port), timeout=0.5) as sock:
            sock.sendall(b"GET /cdrpr-probe HTTP/1.0\r\nHost: x\r\n\r\n")
            reply = b""
            while b"\r\n\r\n" not in reply and len(reply) < 4096:
                chunk = sock.recv(1024)
                if not chunk:
                    break
                reply += chunk
    except OSError:
        return False
    return b"python-can/" in reply


def wait_for_port(host: str, port: int, timeout: float,
                  proc: subprocess.Popen[bytes] | None = None) -> None:
    """Wait until a python-can-remote server answers on ``host:port``; raise `BridgeError`
    on timeout or when ``proc`` exits first."""
    deadline = time.monotonic() + timeout
    while True:
        if proc is not None and proc.poll() is not None:
            raise BridgeError(f"bridge server exited with status {proc.returncode} "
                              f"before accepting connections on {host}:{port}")
        if _probe(host, port):
            if proc is None or proc.poll() is None:
                return
        if time.monotonic() > deadline:
            raise BridgeError(f"bridge server on {host}:{port} did not accept connections "
                              f"within {timeout:g} s")
        time.sleep(0.02)


class Bridge:
    """A bridge server bound to ``host`` (``channel``: the virtual channel inside
    python-can-remote's server; the relay has none).

    ``port=0`` picks a free port (retried if another process takes it first). Use as a
    context manager, or `start()` / `stop()`; `url` is the channel clients connect to.
    """

    def __init__(self, channel: str = "cdrpr", host: str = DEFAULT_HOST, port: int = 0,
                 python: str = sys.executable, log_path: str | Path | None = None,
                 server: str = "relay") -> None:
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"bridge port must be an integer 0..65535, got {port!r}")
        if server not in SERVERS:
            raise ValueError(f"bridge server must be one of {', '.join(SERVERS)}, "
                             f"got {server!r}")
        self.server = server
        self.channel = channel
        self.host = host
        self.port = port
        self.python = python
        self._fixed_port = port != 0
        self._log_path = Path(log_path) if log_path is not None else None
        self._own_log = log_path is None
        self._proc: subprocess.Popen[bytes] | None = None

    @property
    def url(self) -> str:
        if self.port == 0:
            raise BridgeError("bridge not started: no port yet")
        return f"ws://{self.host}:{self.port}/"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    def start(self, timeout: float = 10.0, attempts: int = 3) -> Bridge:
        """Start the server and wait until it accepts connections."""
        if self.running:
            return self
        if self._log_path is None:
            fd, name = tempfile.mkstemp(prefix="cdrpr-bridge-", suffix=".log")
            os.close(fd)
            self._log_path = Path(name)
        last: BridgeError | None = None
        for _ in range(1 if self._fixed_port else attempts):
            if not self._fixed_port:
                self.port = free_port(self.host)
            with open(self._log_path, "wb") as log:
                if self.server == "relay":
                    cmd = [self.python, "-m", "cdrpr.sim.relay", "-H", self.host,
                           "-p", str(self.port)]
                else:
                    cmd = [self.python, "-m", "can_remote", "-i", "virtual", "-c",
                           self.channel, "-H", self.host, "-p", str(self.port)]
                self._proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=log,
                                              stderr=subprocess.STDOUT)
            try:
                wait_for_port(self.host, self.port, timeout, self._proc)
                return self
            except BridgeError as exc:
                last = BridgeError(f"{exc}; server log: {self.log_tail()}")
                self._kill()
        assert last is not None
        raise last

    def log_tail(self, lines: int = 5) -> str:
        if self._log_path is None or not self._log_path.exists():
            return "(no log)"
        text = self._log_path.read_text(encoding="utf-8", errors="replace").strip()
        return " | ".join(text.splitlines()[-lines:]) or "(empty)"

    def connect(self, **kwargs: object) -> can.BusABC:
        """A client bus on this bridge (with Nagle's algorithm off, see `tune_remote_bus`)."""
        return connect_remote(self.url, **kwargs)

    def _kill(self, timeout: float = 5.0) -> None:
        proc, self._proc = self._proc, None
        if proc is None:
            return
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout)

    def stop(self, timeout: float = 5.0) -> None:
        """Stop the server (terminate, then kill) and remove its temporary log."""
        self._kill(timeout)
        if self._own_log and self._log_path is not None:
            with contextlib.suppress(OSError):
                self._log_path.unlink()
            self._log_path = None

    def __enter__(self) -> Bridge:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()
