"""Embedded targets: the package cross-compiled for an embedded target and run in its emulator.

The targets (:mod:`.table`, Cortex-M entries in :mod:`.cortex_m`) are :class:`.base.Target`
values; :func:`.runner.target_test` runs the comparison, from the cases (:mod:`.cases`) through
the harness (:mod:`.harness`), the toolchain (:mod:`.toolchain`), the emulator (:mod:`.qemu`),
the objects' sizes and stack (:mod:`.elf`) to the comparison (:mod:`.compare`) against the bounds
of :mod:`.tolerances`.
"""
from .base import Memory, Target, TargetBuildError, TargetError, ToolchainError
from .table import TARGETS, lookup

__all__ = [
           "TARGETS",
           "Memory",
           "Target",
           "TargetBuildError",
           "TargetError",
           "ToolchainError",
           "lookup",
]
