"""Every shell command quoted in README.md and docs/*.md is run here, so a doc cannot drift
from the tool (issue 13, item 7).

Commands are read from the docs themselves: ```sh blocks, indented blocks, and inline code
that starts with a command (`cdrpr …`, `cantools …`, `rerun …`, `python -m …`, …). Each is

* **run** — cdrpr in this process (cli.main), others as subprocesses — and must exit 0, or
  with the documented outcome when the doc shows one (`# cdrpr: safe_stop: …`, exit 1) — a
  benchmark may exit 1 when one of its PASS/FAIL checks fails under the test's load, its
  figures printed;
  servers (`python -m can_remote`, `python -m cdrpr.sim.relay`) must be up and serving
  after 2 s and are then stopped; a client of the emulator's own server (`--interface
  remote --channel ws://127.0.0.1:PORT/` where the doc says `cdrpr emulate --serve`) runs
  against `cdrpr emulate --serve PORT --lockstep` started for it; a chain `A && B` runs
  its parts in order in the same working directory (a file A writes is there for B), and
  a file a doc command writes (`hs.csv`) is written by it first when another command
  reads it; the reader's own config (`rig.yaml`) is the shipped one;
* or, a **synopsis** (placeholders such as FILE, `[...]`, `…`) or a bare command name: the
  command must exist and every option it names must be one of that command's options;
* or marked in the doc as needing what a test machine has not: "needs the rig" (a CAN
  interface, `--arm`), "needs a display" (the Rerun viewer), "terminal UI" (`cantools
  monitor`, whose arguments are still checked by its own parser through `--help`).

Each command line runs once: two quotations that run as the same command line after the
shortenings below are one run.

Not executed, as the issue allows: the README's two set-up commands (venv + pip install).

Honest shortenings (`SHORTER`), so that the whole file stays near a minute on one core:
wall-clock runs, benchmarks and the soak get smaller sizes or durations through their own
options (`cdrpr soak --minutes 10` runs 0.05 min: one run; `cdrpr bench loop --duration 20`
runs 2 s, as the plain `cdrpr bench loop` does; the whole sway run runs the first 8 s, as
`--duration 8` elsewhere in the docs; the 20 s wall-clock `wave` run runs 2 s); the
experiments run with the options as written but with fewer cases and shorter runs
(`_short_experiments`: the sweeps' two end values, one direction and one comparison
trajectory, every run cut at 2.5 s of emulator time); `cdrpr bench faults` runs the first row
of its matrix.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
import re
import shlex
import signal
import socket
import subprocess
import sys
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest
from cdrpr.tools import cli
from cdrpr.tools.experiments import common

pytestmark = pytest.mark.xdist_group("wall_clock")   # wall-clock runs and benchmarks

ROOT = Path(__file__).resolve().parents[1]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
COMMAND_WORDS = ("cdrpr", "cantools", "rerun", "candump", "python", "python3", "sudo", "ip",
                 "ssh", ".venv/bin/cdrpr", ".venv/bin/rerun")
SETUP = ("python3 -m venv",)              # README's set-up: not executed
RIG = re.compile(r"\bv?can0\b|--arm\b|^sudo |^ip |^candump |^ssh ")
DISPLAY = re.compile(r"^(\.venv/bin/)?rerun( [^ ]+\.rrd$| rerun\+http|$)")
TERMINAL_UI = re.compile(r"^cantools monitor ")
PLACEHOLDER = re.compile(r"…|\.\.\.|\[|\||(?<![-\w])[A-Z][A-Z0-9_]*(?:\.[a-z]+)?\b")
MARKS = {"rig": "needs the rig", "display": "needs a display", "terminal": "terminal UI"}

#: (pattern, replacement) applied to a command before it runs: see the module docstring
SHORTER: list[tuple[str, str]] = [
    (r"^cdrpr run --emulate$", "cdrpr run --emulate --duration 2"),
    (r"^(cdrpr run --emulate --config config/(crane_8|six_cable|twelve_cable)\.yaml "
     r"--lockstep .*)$", r"\1 --duration 2"),
    (r"^cdrpr run --emulate --lockstep$", "cdrpr run --emulate --lockstep --duration 2"),
    (r"^cdrpr run --emulate --trajectory wave --duration 20$",
     "cdrpr run --emulate --trajectory wave --duration 2"),
    (r"^cdrpr soak --minutes 10$", "cdrpr soak --minutes 0.05"),
    (r"^cdrpr bench host$", "cdrpr bench host --duration 1"),
    (r"^cdrpr bench can-codec$", "cdrpr bench can-codec --calls 500"),
    (r"^cdrpr bench tension$", "cdrpr bench tension --duration 1 --random 20"),
    (r"^cdrpr bench emulator( --bridge)?$",
     r"cdrpr bench emulator\1 --wall-seconds 1 --lockstep-cycles 100 --plant-periods 100"),
    (r"^cdrpr bench loop( --duration (20|60))?( --json)?$",
     "cdrpr bench loop --duration 2 --baseline 1"),
    (r"^cdrpr run --emulate --lockstep --trajectory sway$",     # the 8 s that control.md quotes
     "cdrpr run --emulate --lockstep --trajectory sway --duration 8"),
    (r"^cdrpr bench telemetry$",
     "cdrpr bench telemetry --cycles 200 --rounds 1 --baseline-cycles 50"),
    (r"^cdrpr bench fk$", "cdrpr bench fk --samples 200 --cold-samples 20"),
    (r"^cdrpr bench plant$", "cdrpr bench plant --steps 1000 --baseline-steps 100"),
    (r"^cdrpr bench trajectory$", "cdrpr bench trajectory --calls 200"),
    (r"^python -m cdrpr.tools.compare_presets$",
     "python -m cdrpr.tools.compare_presets --presets default --trajectories heave "
     "--duration 4"),
]


@dataclass(frozen=True)
class Quoted:
    doc: str
    line: int
    text: str
    context: str          # the block or paragraph around it (marks, documented outcome)

    def __str__(self) -> str:
        return f"{self.doc}:{self.line}: {self.text}"


def _commands_in(path: Path) -> list[Quoted]:
    lines = path.read_text(encoding="utf-8").splitlines()
    out: list[Quoted] = []
    prose: list[tuple[int, str]] = []
    i = 0
    while i < len(lines):
        m = re.match(r"^(\s*)```(\w*)", lines[i])
        if not m:
            prose.append((i, lines[i]))
            i += 1
            continue
        j = i + 1
        while j < len(lines) and not re.match(r"^\s*```", lines[j]):
            j += 1
        if m.group(2) == "sh":
            out += _block(path, i + 1, lines[i + 1:j])
        i = j + 1
    # indented blocks (4+ spaces after a blank line) and inline code in the prose
    for k, (n, text) in enumerate(prose):
        if text.startswith("    ") and _is_command(text.strip()) and (
                k == 0 or not prose[k - 1][1].strip() or prose[k - 1][1].startswith("    ")):
            cmd = text.strip().split("  #")[0].strip()
            out.append(Quoted(path.name, n + 1, cmd, _paragraph(prose, k)))
    text = "\n".join(t for _, t in prose)
    for m in re.finditer(r"`([^`]+)`", text):
        span = " ".join(m.group(1).split())
        if _is_command(span):
            k = text.count("\n", 0, m.start())
            out.append(Quoted(path.name, prose[k][0] + 1, span, _paragraph(prose, k)))
    return out


def _block(path: Path, first: int, body: list[str]) -> list[Quoted]:
    context = "\n".join(body)
    out, buf, start = [], "", first
    for n, raw in enumerate(body):
        line = raw.strip()
        if not buf:
            start = first + n + 1
        if not line or line.startswith("#"):
            continue
        buf += line.split("  #")[0].strip()
        if buf.endswith("\\"):
            buf = buf[:-1].rstrip() + " "
            continue
        following = "\n".join(b.strip() for b in body[n + 1:n + 3])
        out.append(Quoted(path.name, start, " ".join(buf.split()), f"{context}\n{following}"))
        buf = ""
    return out


def _paragraph(prose: list[tuple[int, str]], k: int) -> str:
    a = k
    while a > 0 and prose[a - 1][1].strip():
        a -= 1
    b = k
    while b + 1 < len(prose) and prose[b + 1][1].strip():
        b += 1
    return "\n".join(t for _, t in prose[a:b + 1])


def _is_command(text: str) -> bool:
    word = text.split(" ")[0]
    return word in COMMAND_WORDS and (" " in text or word in ("cdrpr", "rerun",
                                                              ".venv/bin/rerun"))


ALL = [q for doc in DOCS for q in _commands_in(doc)]


def test_the_docs_quote_commands() -> None:
    """The extraction itself: the README's main job and the rig guide's are found."""
    texts = {q.text for q in ALL}
    assert "cdrpr run --emulate" in texts
    assert any(t.startswith("cdrpr run --interface socketcan --channel can0 --arm")
               for t in texts)
    assert len(ALL) > 50


# -- how each kind is checked ---------------------------------------------------------------
def _kind(q: Quoted) -> str:
    t = q.text
    if t.startswith(SETUP):
        return "setup"
    if RIG.search(t):
        return "rig"
    if TERMINAL_UI.search(t):
        return "terminal"
    if DISPLAY.search(t) and t not in ("rerun", ".venv/bin/rerun"):
        return "display"
    words = _substitute(t, dict.fromkeys(FILES, "x")).split()
    if PLACEHOLDER.search(" ".join(words)) or _reference(words):
        return "synopsis"
    return "run"


def _reference(words: list[str]) -> bool:
    """A command named in prose, not a command line: `cdrpr run`, `cdrpr run --fault`,
    `rerun rrd verify` (no file)."""
    if words[0] in ("rerun", ".venv/bin/rerun"):
        return not any(w.endswith(".rrd") or w == "analytics" for w in words)
    if words[0] != "cdrpr" or words[1:] in (["--help"], ["--version"]):
        return False
    parser, path = _subparser(words[1:])
    rest = words[1 + len(path):]
    subs = [a for a in parser._actions if isinstance(a, cli.argparse._SubParsersAction)]
    if subs:                                     # `cdrpr bench`: a target is missing
        return True
    if not rest:                                 # `cdrpr run`; a benchmark target runs
        return path[0] != "bench"
    last = next((a for a in parser._actions if rest[-1] in a.option_strings), None)
    return last is not None and last.nargs != 0  # ends with an option lacking its value


#: the docs' placeholders that the run test fills in (a run's recording, a free port, the
#: reader's config)
FILES = ("FILE.blf", "FILE.rrd", "F.rrd", "run.rrd", "PORT", "rig.yaml")
#: a file one doc command writes and another reads: its writer, run first when it is missing
WRITTEN_BY = {"hs.csv": "cdrpr trajectory heave-step --export hs.csv"}
#: a client of the emulator's own bus server (the doc names `cdrpr emulate --serve`)
SERVED = re.compile(r"--interface remote --channel ws://127\.0\.0\.1:PORT/")


def _substitute(text: str, files: dict[str, str]) -> str:
    text = re.sub(r"\bC[1-8]\b", "1000", text)
    for k, v in files.items():
        text = re.sub(rf"(?<![\w/]){re.escape(k)}\b", v, text)
    return text


def _subparser(words: list[str]):
    parser = cli.build_parser()
    path = []
    for w in words:
        subs = [a for a in parser._actions if isinstance(a, cli.argparse._SubParsersAction)]
        if not subs or w not in subs[0].choices:
            break
        parser = subs[0].choices[w]
        path.append(w)
    return parser, path


@pytest.mark.parametrize("q", [q for q in ALL
                               if _kind(q) in ("rig", "display", "terminal")], ids=str)
def test_what_needs_hardware_says_so(q: Quoted) -> None:
    kind = _kind(q)
    assert MARKS[kind] in q.context, f"{q}: mark it in the doc ({MARKS[kind]!r})"
    words = q.text.split()
    if words[0] == "cdrpr":
        _check_synopsis(words)
    if kind == "terminal":   # cantools' own parser judges the arguments
        p = subprocess.run([sys.executable, "-m", "cantools", *words[1:], "--help"],
                           cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, f"{q}: {p.stderr.strip()}"


def _check_synopsis(words: list[str]) -> None:
    parser, path = _subparser(words[1:])
    assert path or all(w.startswith("-") for w in words[1:]), f"no such command: {words}"
    known = {o for a in parser._actions for o in a.option_strings}
    for w in words[1 + len(path):]:
        for opt in re.findall(r"(?<![\w-])(--?[a-z][\w-]*)", w):
            base = opt.replace("--no-", "--") if opt.startswith("--no-") else opt
            assert opt in known or base in known, f"{' '.join(words)}: no option {opt}"


@pytest.mark.parametrize("q", [q for q in ALL if _kind(q) == "synopsis"], ids=str)
def test_synopses_name_real_commands_and_options(q: Quoted) -> None:
    words = q.text.split()
    if words[0].endswith("cdrpr"):
        _check_synopsis(["cdrpr", *words[1:]])
    elif words[0] in ("rerun", ".venv/bin/rerun") and len(words) > 1:
        exe = str(Path(sys.executable).with_name("rerun"))
        p = subprocess.run([exe, *words[1:], "--help"], capture_output=True, text=True,
                           timeout=60)
        assert p.returncode == 0, f"{q}: {p.stderr.strip()[-300:]}"
    elif words[0] == "python" and words[1] == "-m":
        p = subprocess.run([sys.executable, "-m", words[2], "--help"], cwd=ROOT,
                           capture_output=True, text=True, timeout=60)
        assert p.returncode == 0, f"{q}: {p.stderr.strip()[-300:]}"
        for opt in re.findall(r"(?<![\w-])(--?[a-zA-Z][\w-]*)", " ".join(words[3:])):
            assert opt in p.stdout, f"{q}: {words[2]} has no option {opt}"
    else:
        assert words[0] in ("rerun", ".venv/bin/rerun", "cantools"), q


# -- running them --------------------------------------------------------------------------
_RUN_CASE = common.run_case


def _short_case(case):  # picklable (a module function): the experiments' workers run it
    duration = case.duration_s if case.duration_s is not None else math.inf
    return _RUN_CASE(dataclasses.replace(case, duration_s=min(duration, 2.5)))


@pytest.fixture()
def _short_experiments(monkeypatch):
    from cdrpr.tools.experiments import feedback, six_directions, sweeps

    monkeypatch.setattr(sweeps, "C3_VALUES", (15.0, 40.0))
    monkeypatch.setattr(sweeps, "Q3_VALUES", (8.0, 28.0))
    one = ("heave",)
    cases = six_directions.direction_cases
    monkeypatch.setattr(six_directions, "direction_cases",
                        lambda **kw: cases(**{**kw, "directions": one}))
    comparison = feedback.comparison_cases
    monkeypatch.setattr(feedback, "comparison_cases",
                        lambda **kw: comparison(**{**kw, "trajectories": one,
                                                   "feedbacks": ("fk",)}))
    monkeypatch.setattr(common, "run_case", _short_case)
    import cdrpr.tools.bench_faults as bench_faults

    monkeypatch.setattr(bench_faults, "MATRIX", bench_faults.MATRIX[:1])


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def workdir(tmp_path_factory) -> Path:
    """A run's BLF and RRD files for the commands that read one; HOME here (rerun's
    analytics opt-out and config stay in it)."""
    d = tmp_path_factory.mktemp("docs")
    (d / "config").symlink_to(ROOT / "config")   # the docs' paths are the repository's
    code = cli.main(["run", "--emulate", "--lockstep", "--trajectory", "hold", "--duration",
                     "0.5", "--can-log", str(d / "bus.blf"), "--rerun-save", str(d / "run.rrd")])
    assert code == 0
    return d


def _env(workdir: Path) -> dict[str, str]:
    return dict(os.environ, HOME=str(workdir), XDG_CONFIG_HOME=str(workdir / ".config"),
                XDG_DATA_HOME=str(workdir / ".local"), CI="1")


def _expected(q: Quoted) -> str | None:
    """The outcome the doc shows right after the command (`# cdrpr: KIND: DETAIL`)."""
    after = q.context.split(q.text.split()[-1], 1)[-1]
    m = re.search(r"#\s*(cdrpr: \w+: \w+)", after)
    return m.group(1) if m else None


def _shortened(text: str) -> str:
    for pattern, repl in SHORTER:
        text = re.sub(pattern, repl, text)
    return text


def _unique_runs() -> list[Quoted]:
    """Each command line once (the README and a doc may quote the same, and two quotations
    may be the same run once shortened)."""
    seen: dict[str, Quoted] = {}
    for q in ALL:
        if _kind(q) == "run":
            seen.setdefault(_shortened(q.text), q)
    return list(seen.values())


@contextlib.contextmanager
def _emulator_serving(port: str) -> Iterator[None]:
    """`cdrpr emulate --serve PORT` (lockstep: it waits for its client's SYNCs), up to its
    ready line."""
    cmd = [sys.executable, "-m", "cdrpr.tools.cli", "emulate", "--serve", port, "--lockstep",
           "--wall-timeout", "90", "--idle-timeout", "60"]
    proc = subprocess.Popen(cmd, cwd=ROOT, text=True, stdout=subprocess.PIPE,
                            stderr=subprocess.DEVNULL)
    try:
        for line in proc.stdout:   # type: ignore[union-attr]
            if line.startswith("{") and json.loads(line).get("event") == "ready":
                break
        else:
            raise AssertionError(f"cdrpr emulate --serve {port}: ended ({proc.wait()})")
        yield
    finally:
        proc.terminate()
        proc.wait(timeout=20)


def _run(text: str, q: Quoted, workdir: Path, port: str, capsys) -> tuple[int, str, str] | None:
    """One command line: (exit status, stdout, stderr), or None for a server that served."""
    words = shlex.split(text)
    if words[0] == "cdrpr":
        try:
            code = cli.main(words[1:])
        except SystemExit as exc:   # --help
            code = int(exc.code or 0)
        captured = capsys.readouterr()
        return code, captured.out, captured.err
    if words[0] == "python":
        words[0] = sys.executable
    elif words[0] == "rerun":
        words[0] = str(Path(sys.executable).with_name("rerun"))
    elif words[0] == "cantools":
        words[:1] = [sys.executable, "-m", "cantools"]
    proc = subprocess.Popen(words, cwd=workdir, env=_env(workdir), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    server = "-p" in words and ("can_remote" in text or "relay" in text)
    try:
        out, err = proc.communicate(timeout=2.0 if server else 120)
    except subprocess.TimeoutExpired:
        assert server, f"{q}: still running after 120 s"
        with socket.create_connection(("127.0.0.1", int(port)), timeout=5):
            pass                     # serving
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=20)
        return None
    assert not server, f"{q}: the server ended ({proc.returncode}): {err[-300:]}"
    return proc.returncode, out, err


@pytest.mark.parametrize("q", _unique_runs(), ids=str)
def test_quoted_commands_run(q: Quoted, workdir: Path, capsys, monkeypatch,
                             _short_experiments) -> None:
    port = str(_free_port())
    files = {"FILE.blf": str(workdir / "bus.blf"), "FILE.rrd": str(workdir / "run.rrd"),
             "F.rrd": str(workdir / "run.rrd"), "run.rrd": str(workdir / "run.rrd"),
             "PORT": port, "rig.yaml": str(ROOT / "config" / "prototype.yaml")}
    monkeypatch.chdir(workdir)
    monkeypatch.setenv("HOME", str(workdir))
    monkeypatch.setenv("CI", "1")
    for name, writer in WRITTEN_BY.items():
        if name in q.text.split() and not (workdir / name).exists() and writer not in q.text:
            assert _run(writer, q, workdir, port, capsys)[0] == 0, f"{q}: {writer} failed"
    served = SERVED.search(q.text) is not None and "cdrpr emulate --serve" in q.context
    expected = _expected(q)
    with _emulator_serving(port) if served else contextlib.nullcontext():
        parts = q.text.split(" && ")
        for n, part in enumerate(parts):
            text = _shortened(_substitute(part, files))
            result = _run(text, q, workdir, port, capsys)
            if result is None:
                return
            code, out, err = result
            if n < len(parts) - 1:
                assert code == 0 and "Traceback" not in err, f"{q}: {text}: exit {code}: {err}"
    words = text.split()
    assert "Traceback" not in err, f"{q}: {err[-600:]}"
    if expected is not None:
        assert code == 1 and expected in err, f"{q}: exit {code}, wanted {expected!r}: {err}"
    elif words[:2] == ["cdrpr", "bench"]:   # figures printed; a PASS/FAIL check may fail
        assert code in (0, 1) and out.strip(), f"{q} (ran as: {text}): exit {code}: {err[-600:]}"
    else:
        assert code == 0, f"{q} (ran as: {text}): exit {code}: {err[-600:]}"


def test_the_whole_file_stays_short() -> None:
    """A guard on what this file runs: a new long command needs a line in `SHORTER`.
    36: the rig guide's commissioning against `cdrpr emulate --serve` (~2 s on an idle core)
    came with the CANopen work; the bench-loop and sway duplicates are one run each. 37: the
    rig guide's `cdrpr listen` against `cdrpr emulate --serve` (its default 2 s). 38: the crane's
    lockstep run on the emulated CANopen network (README, 2 s of its tour, ~5 s)."""
    assert len(_unique_runs()) <= 38
