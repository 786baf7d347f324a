"""Shared fixtures: the paper's two examples, loaded and designed once per session."""
from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import pytest

import generator

ROOT = Path(__file__).resolve().parent.parent
EXAMPLES = ROOT / "examples"
REQUIRE_TOOLS = os.environ.get("NHOA_GEN_REQUIRE_TARGETS") == "1"   # set by .ci/run


def missing_tool(message: str) -> None:
    """A tool a test needs is missing: skip with the reason locally, fail on CI."""
    if REQUIRE_TOOLS:
        pytest.fail(f"NHOA_GEN_REQUIRE_TARGETS=1 but {message}")
    pytest.skip(message)


@pytest.fixture(scope="session")
def rigid_body():
    return generator.design(generator.load_spec(EXAMPLES / "rigid_body.toml"))


@pytest.fixture(scope="session")
def rolling_disc():
    return generator.design(generator.load_spec(EXAMPLES / "rolling_disc.toml"))


@pytest.fixture(scope="session")
def rigid_at_a_fifth(rigid_body):
    """The rigid body at eps = 0.2, no power of two (ten of it sum to 1.9999999999999998), and
    its controller."""
    d = rigid_body.with_(epsilon=0.2)
    return d, generator.build(d)


def plain(design):
    """The design with ``safeguard = "off"``: the paper's plain controller in simulate."""
    from generator.spec.reader import Safeguard
    return generator.design(dataclasses.replace(design.spec, safeguard=Safeguard(mode="off")))


@pytest.fixture(scope="session")
def rigid_body_plain(rigid_body):
    return plain(rigid_body)


@pytest.fixture(scope="session")
def rolling_disc_plain(rolling_disc):
    return plain(rolling_disc)


@pytest.fixture(scope="session")
def designs(rigid_body, rolling_disc):
    return {"rigid_body": rigid_body, "rolling_disc": rolling_disc}


@pytest.fixture(scope="session", autouse=True)
def build_cache(tmp_path_factory):
    """A per-session build cache, so the tests never write into ~/.cache."""
    saved = os.environ.get("NHOA_GEN_CACHE")
    path = tmp_path_factory.mktemp("nhoa-gen-cache")
    os.environ["NHOA_GEN_CACHE"] = str(path)
    yield path
    if saved is None:
        os.environ.pop("NHOA_GEN_CACHE", None)
    else:
        os.environ["NHOA_GEN_CACHE"] = saved
