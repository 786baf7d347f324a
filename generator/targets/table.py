"""Every embedded target, by name: the CLI's ``--target`` choices. A new family of targets adds
its table here; a new Cortex-M target is one entry in :mod:`generator.targets.cortex_m`."""
from __future__ import annotations

from . import cortex_m
from .base import Target

TARGETS: dict[str, Target] = {**cortex_m.TARGETS}


def lookup(name: str) -> Target:
    """The target called ``name``."""
    if name not in TARGETS:
        raise ValueError(f"unknown target {name!r}: one of {', '.join(TARGETS)}")
    return TARGETS[name]
