"""Run an image on the target's emulated board."""
from __future__ import annotations

import subprocess
from pathlib import Path

from .base import Target

QEMU_TIMEOUT = 30.0                  # s; the harness runs in well under a second


def run_emulator(target: Target, elf: Path, timeout: float = QEMU_TIMEOUT) -> tuple[int, str]:
    """Run an image under the target's QEMU with semihosting: (exit code, console output)."""
    cmd = [target.emulator, "-M", target.machine, "-nographic", "-monitor", "none",
           "-serial", "none", "-semihosting-config", "enable=on,target=native",
           "-kernel", str(elf)]
    try:
        proc = subprocess.run(cmd, check=False, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired as exc:
        err = exc.stderr or b""
        out = err.decode(errors="replace") if isinstance(err, bytes) else err
        return -1, out + f"\n(timed out after {timeout:g} s)"
    # semihosting's SYS_WRITE0 goes to QEMU's stderr
    return proc.returncode, proc.stderr + proc.stdout
