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

from conftest import EXAMPLES, ROOT

# tqdm's bar: " 5%|#    | 50/1000 [00:01<00:19, 48.2 intervals/s]" (or "2.00s/ intervals")
PROGRESS = re.compile(rb"\| (\d+)/(\d+) \[[^\]]*intervals")
SWEEP_PROGRESS = re.compile(rb"\| (\d+)/(\d+) \[[^\]]*trajectories")
WAIT_S = 300          # a generous bound on waiting for the child, not an assertion on speed


def _interrupt_when_simulating(argv: list[str], progress: re.Pattern[bytes] = PROGRESS,
                               group: bool = False,
                               sig: signal.Signals = signal.SIGINT) -> tuple[int, str]:
    """Run ``cli.py argv`` with stderr on a terminal (so it draws its progress bar), send
    ``sig`` once the bar shows completed intervals, return the exit code and stderr. ``group``:
    the child in its own session, the signal to its whole process group (as a terminal's Ctrl-C)."""
    master, slave = pty.openpty()
    proc = subprocess.Popen([sys.executable, "cli.py", *argv], cwd=ROOT, stdin=subprocess.DEVNULL,
                            stdout=subprocess.DEVNULL, stderr=slave, start_new_session=group)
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
                done = [int(m.group(1)) for m in progress.finditer(seen)]
                if done and max(done) > 0:
                    if group:
                        os.killpg(proc.pid, sig)
                    else:
                        proc.send_signal(sig)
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


SWEEP_ARGS = ["sweep", str(EXAMPLES / "rigid_body.toml"), "--samples", "200000", "--duration",
              "500", "--workers", "2"]
KEPT = re.compile(r"nhoa-gen: interrupted: kept (\d+) of (\d+) batches \((\d+) trajectories\)")


def test_ctrl_c_during_sweep_keeps_the_finished_batches_whole(tmp_path):
    """A terminal's Ctrl-C (SIGINT to the process group: the pool's workers too) once some
    batches are done: exit 130, the message, and a complete CSV of exactly the trajectories it
    says it kept (no temp files)."""
    import csv
    out = tmp_path / "r.csv"
    code, err = _interrupt_when_simulating([*SWEEP_ARGS, "-o", str(out)], SWEEP_PROGRESS,
                                           group=True)
    assert code == 130, err
    assert "Traceback" not in err and err.count("nhoa-gen:") == 1, err
    kept = KEPT.search(_last_line(err))
    assert kept, err
    assert 0 < int(kept.group(1)) < int(kept.group(2))
    with out.open(newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == int(kept.group(3))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.png"]


def test_sigterm_during_sweep_keeps_the_finished_batches_whole(tmp_path):
    """SIGTERM (a supervisor stopping the job) once some batches are done: as Ctrl-C, but exit
    143 and the message says terminated; the CSV holds exactly the trajectories it names."""
    import csv
    out = tmp_path / "r.csv"
    code, err = _interrupt_when_simulating([*SWEEP_ARGS, "-o", str(out)], SWEEP_PROGRESS,
                                           sig=signal.SIGTERM)
    assert code == 143, err
    assert "Traceback" not in err and err.count("nhoa-gen:") == 1, err
    kept = TERMINATED.search(_last_line(err))
    assert kept, err
    with out.open(newline="") as f:
        assert len(list(csv.DictReader(f))) == int(kept.group(3))


TERMINATED = re.compile(r"nhoa-gen: terminated: kept (\d+) of (\d+) batches \((\d+) trajectories\)")


def test_ctrl_c_while_the_sweep_workers_start_is_exit_130():
    """SIGINT to the process group just as the pool's workers appear (they are still
    importing): the workers have SIGINT blocked from their start (the parent blocked it while
    spawning them), and the sweep ends with exit 130, one message, no traceback, whichever
    moment it hits."""
    import psutil                       # installed with dask.distributed (the test extra)
    for delay in (0.0, 0.1, 0.2, 0.3):
        proc = subprocess.Popen([sys.executable, "cli.py", *SWEEP_ARGS], cwd=ROOT,
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True, start_new_session=True)
        try:
            parent = psutil.Process(proc.pid)
            deadline = time.monotonic() + WAIT_S
            workers: list[int] = []
            while time.monotonic() < deadline and proc.poll() is None and not workers:
                workers = [c.pid for c in parent.children()
                           if "spawn_main" in " ".join(_cmdline(c))]
                time.sleep(0.005)
            assert workers and all(_blocked(pid) & (1 << (signal.SIGINT - 1)) for pid in workers)
            time.sleep(delay)             # when to interrupt, not an assertion on speed
            os.killpg(proc.pid, signal.SIGINT)
            _, err = proc.communicate(timeout=WAIT_S)
        finally:
            if proc.poll() is None:
                proc.kill()
        assert proc.returncode == 130, (delay, proc.returncode, err)
        assert "Traceback" not in err and err.count("nhoa-gen:") == 1, (delay, err)
        kept = KEPT.match(err.strip())
        assert kept, (delay, err)
        tail = err.strip()[kept.end():]       # how the finished batches were kept
        assert tail == (" (nothing written)" if kept.group(1) == "0" else ""), (delay, err)


def _blocked(pid: int) -> int:
    """The blocked-signal mask of process ``pid`` (Linux: /proc/<pid>/status SigBlk)."""
    with open(f"/proc/{pid}/status") as f:
        return next(int(line.split()[1], 16) for line in f if line.startswith("SigBlk:"))


def _cmdline(process) -> list[str]:
    import psutil
    try:
        return process.cmdline()
    except psutil.Error:                # gone, or not yet readable
        return []


# Runs cli.py as __main__ after saying "ready": the interpreter's own start-up (site, reading
# and compiling cli.py) comes before any line of nhoa-gen and is not what this tests.
_AS_MAIN = ("import sys, __future__; code = compile(open('cli.py').read(), 'cli.py', 'exec'); "
            "sys.argv = ['cli.py', *sys.argv[1:]]; sys.stderr.write('ready\\n'); "
            "sys.stderr.flush(); exec(code, {'__name__': '__main__', '__file__': 'cli.py'})")


def test_ctrl_c_at_any_moment_of_check_is_exit_130_or_done():
    """SIGINT at spread-out moments of a `check` (imports, CasADi, numpy, printing): whatever
    it hits, the outcome is a finished check (0) or one message (130), never a traceback.
    Both outcomes are allowed, so this does not depend on the machine's speed."""
    outcomes = set()
    for delay in (0.02, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.6):
        proc = subprocess.Popen([sys.executable, "-c", _AS_MAIN, "check",
                                 str(EXAMPLES / "chained_form.toml")], cwd=ROOT,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        assert proc.stderr.readline() == "ready\n"
        time.sleep(delay)                 # when to interrupt, not an assertion on speed
        proc.send_signal(signal.SIGINT)
        out, err = proc.communicate(timeout=WAIT_S)
        assert "Traceback" not in err, (delay, err)
        assert proc.returncode in (0, 130), (delay, proc.returncode, err)
        if proc.returncode == 130:
            assert err == "nhoa-gen: interrupted\n", (delay, err)
        outcomes.add(proc.returncode)
    assert 130 in outcomes


def test_an_interrupt_that_casadi_turns_into_another_error_is_still_an_interrupt(monkeypatch,
                                                                                  capsys):
    """CasADi's SWIG wrappers turn a KeyboardInterrupt raised inside a Python callback into
    NotImplementedError or SystemError (seen for real); after a SIGINT those mean Ctrl-C."""
    import cli
    import generator

    def design(spec):
        try:
            signal.raise_signal(signal.SIGINT)      # runs cli's handler: KeyboardInterrupt
        except KeyboardInterrupt:
            raise SystemError("<function DM.__array__> returned a result with an exception set")
        raise AssertionError("the SIGINT handler did not run")
    monkeypatch.setattr(generator, "design", design)
    assert cli.main(["check", str(EXAMPLES / "chained_form.toml")]) == 130
    assert capsys.readouterr().err == "nhoa-gen: interrupted\n"
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
