"""What an embedded target is: toolchain, CPU flags, emulator, memory map, start-up and linker
templates and the precision it computes natively. The entries live in one table per family
(:mod:`generator.targets.cortex_m`)."""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Memory:
    """The board's memory map: code in flash, data and the stack in RAM."""

    flash_origin: int
    flash_kib: int
    ram_origin: int
    ram_kib: int


@dataclass(frozen=True)
class Target:
    """One embedded target: how to build for it and the emulated board that runs it."""

    name: str
    description: str
    toolchain: str              # the cross tools' prefix: f"{toolchain}gcc", f"{toolchain}nm"
    cflags: tuple[str, ...]     # CPU and ABI flags, given to every compile and link
    emulator: str               # the emulator binary
    machine: str                # its board (-M)
    memory: Memory
    startup: str                # template (under the C backend's templates) of the start-up code
    linker: str                 # template of the linker script
    precision: str              # the default precision: what the hardware computes natively
    fpu: bool                   # the start-up code must enable the FPU
    packages: tuple[str, ...]   # what provides the toolchain and the emulator (apt)

    def tool(self, name: str) -> str:
        """A cross tool's command: ``tool("gcc")`` is ``arm-none-eabi-gcc`` for Cortex-M."""
        return self.toolchain + name

    @property
    def tools(self) -> tuple[str, ...]:
        """Every program target-test runs for this target."""
        return (self.tool("gcc"), self.tool("size"), self.tool("nm"), self.emulator)

    @property
    def install_hint(self) -> str:
        return f"apt-get install -y --no-install-recommends {' '.join(self.packages)}"


class ToolchainError(RuntimeError):
    """The cross toolchain or the emulator is not installed."""


class TargetError(RuntimeError):
    """target-test could not get as far as comparing numbers (no usable states)."""


class TargetBuildError(RuntimeError):
    """The cross build failed: the generated C does not build for the target."""
