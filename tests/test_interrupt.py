"""Ctrl-C for real: the CLI in a subprocess, interrupted with SIGINT while it is demonstrably
simulating (its progress bar has moved), stops with exit code 130, one message, no traceback,
and leaves no file behind, half-written or temporary."""
from __future__ import annotations

import json
import os
import pty
import re
import select
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import EXAMPLES, ROOT

PROGRESS = re.compile(rb"\] (\d+)/(\d+) intervals")
WAIT_S = 300          # a generous bound on waiting for the child, not an assertion on speed


def _interrupt_when_simulating(argv: list[str]) -> tuple[int, str]:
    """Run ``cli.py argv`` with stderr on a terminal (so it draws its progress bar), send
    SIGINT once the bar shows completed intervals, return the exit code and stderr."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "cli.py", *argv], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=slave)
    os.close(slave)
    seen, sent = b"", False
    deadline = time.monotonic() + WAIT_S
    try:
        while time.monotonic() < deadline:
            ready, _, _ = select.select([master], [], [], 1.0)
            if ready:
                try:
                    chunk = os.read(master, 4096)
                except OSError:             # EIO: the child closed its terminal
                    break
                if not chunk:
                    break
                seen += chunk
            if not sent:
                done = [int(m.group(1)) for m in PROGRESS.finditer(seen)]
                if done and max(done) > 0:
                    proc.send_signal(signal.SIGINT)
                    sent = True
            elif proc.poll() is not None and not ready:
                break
        code = proc.wait(timeout=WAIT_S)
    finally:
        if proc.poll() is None:
            proc.kill()
        os.close(master)
    assert sent, f"the progress bar never showed completed intervals: {seen[-500:]!r}"
    return code, seen.decode(errors="replace")


def _last_line(text: str) -> str:
    return re.split(r"[\r\n]+", text.strip())[-1]


def test_ctrl_c_during_simulate_stops_cleanly_and_writes_no_csv(tmp_path):
    out = tmp_path / "traj.csv"
    code, err = _interrupt_when_simulating(
        ["simulate", str(EXAMPLES / "rolling_disc.toml"), "--duration", "1000000", "-o", str(out)])
    assert code == 130, err
    assert "Traceback" not in err
    assert _last_line(err) == "nhoa-gen: interrupted"
    assert err.count("nhoa-gen:") == 1
    assert list(tmp_path.iterdir()) == []          # no trajectory, complete or not; no temp file


def test_ctrl_c_during_run_leaves_no_output_directory(tmp_path):
    spec = tmp_path / "long.toml"
    spec.write_text((EXAMPLES / "rolling_disc.toml").read_text().replace(
        "duration = 2000", "duration = 1000000"))
    out = tmp_path / "out"
    code, err = _interrupt_when_simulating(["run", str(spec), "-o", str(out)])
    assert code == 130, err
    assert "Traceback" not in err
    assert _last_line(err) == "nhoa-gen: interrupted"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.toml"]   # no out/, no .out.*


def test_ctrl_c_during_run_keeps_the_previous_output_whole(tmp_path):
    """A run interrupted over an earlier run's directory (one with our run.json marker) leaves
    that directory byte for byte as it was."""
    spec = tmp_path / "long.toml"
    spec.write_text((EXAMPLES / "rolling_disc.toml").read_text().replace(
        "duration = 2000", "duration = 1000000"))
    out = tmp_path / "out"
    (out / "c").mkdir(parents=True)
    before = {"run.json": json.dumps({"nhoa_gen": "0.1.0", "files": [
                  "run.json", "report.md", "c/rolling_disc.c"]}).encode(),
              "report.md": b"# the previous report\n", "c/rolling_disc.c": b"/* previous */\n"}
    for name, data in before.items():
        (out / name).write_bytes(data)
    code, err = _interrupt_when_simulating(["run", str(spec), "-o", str(out)])
    assert code == 130 and _last_line(err) == "nhoa-gen: interrupted", err
    after = {p.relative_to(out).as_posix(): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert after == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["long.toml", "out"]
