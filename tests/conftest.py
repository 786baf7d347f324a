"""Shared fixtures: the paper's two examples, loaded and designed once per session."""
from __future__ import annotations

from pathlib import Path

import pytest

import generator

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"


@pytest.fixture(scope="session")
def rigid_body():
    return generator.design(generator.load_spec(EXAMPLES / "rigid_body.toml"))


@pytest.fixture(scope="session")
def rolling_disc():
    return generator.design(generator.load_spec(EXAMPLES / "rolling_disc.toml"))
