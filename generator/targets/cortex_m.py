"""The Cortex-M targets, run on QEMU's MPS2 boards. A new Cortex-M target is one entry here."""
from __future__ import annotations

from .base import Memory, Target

#: MPS2 boards: 4 MiB of code at 0x0, 4 MiB of RAM at 0x20000000.
MPS2 = Memory(flash_origin=0x00000000, flash_kib=4096, ram_origin=0x20000000, ram_kib=4096)
PACKAGES = ("gcc-arm-none-eabi", "libnewlib-arm-none-eabi", "qemu-system-arm")


def _mps2(name: str, description: str, cflags: tuple[str, ...], machine: str, precision: str,
          fpu: bool) -> Target:
    """A Cortex-M target on an MPS2 board, built with arm-none-eabi-gcc and newlib-nano."""
    return Target(name=name, description=description, toolchain="arm-none-eabi-",
                  cflags=cflags, emulator="qemu-system-arm", machine=machine,
                  memory=MPS2, startup="target/startup.c.j2", linker="target/link.ld.j2",
                  precision=precision, fpu=fpu, packages=PACKAGES)


TARGETS = {t.name: t for t in (
    _mps2("cortex-m4f", "Cortex-M4 with the single-precision FPv4-SP FPU, hard-float ABI",
          ("-mcpu=cortex-m4", "-mthumb", "-mfpu=fpv4-sp-d16", "-mfloat-abi=hard"),
          "mps2-an386", "float", fpu=True),
    _mps2("cortex-m3", "Cortex-M3 without FPU, soft-float ABI",
          ("-mcpu=cortex-m3", "-mthumb", "-mfloat-abi=soft"), "mps2-an385", "double", fpu=False),
)}
