"""The safe step's keys of ``[control]`` (issue 14): defaults, values read, one-line errors."""
from __future__ import annotations

import math

import pytest

import cli
import generator
from conftest import EXAMPLES
from generator.spec.reader import Safeguard

BASE = (EXAMPLES / "rigid_body.toml").read_text()
SUBSTEPS = "substeps = 100\n"


def test_defaults_when_the_keys_are_absent():
    s = generator.load_spec(EXAMPLES / "rigid_body.toml")
    assert s.coefficients == "inverse"
    assert s.safeguard == Safeguard(mode="eps", floor=10, regrowth=4, margin=0.0, u_max=math.inf,
                                    near_boundary="s1")


def test_every_key_is_read(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(SUBSTEPS, SUBSTEPS + 'coefficients = "transpose"\n'
                                 'safeguard = "gain"\nfloor = 10\nregrowth = 8\nmargin = 0.25\n'
                                 'u_max = 20\nnear_boundary = "hold"\n'))
    s = generator.load_spec(path)
    assert s.coefficients == "transpose"
    assert s.safeguard == Safeguard(mode="gain", floor=10, regrowth=8, margin=0.25, u_max=20.0,
                                    near_boundary="hold")


def test_off_is_accepted(tmp_path):
    path = tmp_path / "s.toml"
    path.write_text(BASE.replace(SUBSTEPS, SUBSTEPS + 'safeguard = "off"\n'))
    assert generator.load_spec(path).safeguard.mode == "off"


# (id, keys added after substeps, what the one-line message must name)
BAD = [
    ("mode-unknown", 'safeguard = "on"', "control.safeguard: must be one of 'eps', 'gain', 'off', got 'on'"),
    ("mode-bool", "safeguard = true", "control.safeguard: must be one of 'eps', 'gain', 'off', got a boolean"),
    ("coefficients-unknown", 'coefficients = "pinv"', "control.coefficients: must be one of 'inverse', 'transpose'"),
    ("floor-negative", "floor = -1", "control.floor: must be between 0 and 60, got -1"),
    ("floor-huge", "floor = 61", "control.floor: must be between 0 and 60, got 61"),
    ("floor-float", "floor = 10.5", "control.floor: must be an integer"),
    ("regrowth-zero", "regrowth = 0", "control.regrowth: must be between 1 and 1000000, got 0"),
    ("regrowth-string", 'regrowth = "4"', "control.regrowth: must be an integer"),
    ("margin-one", "margin = 1.0", "control.margin: must be in [0, 1), got 1"),
    ("margin-negative", "margin = -0.1", "control.margin: must be in [0, 1), got -0.1"),
    ("margin-nan", "margin = nan", "control.margin: must be finite"),
    ("u-max-zero", "u_max = 0", "control.u_max: must be positive, got 0"),
    ("u-max-inf", "u_max = inf", "control.u_max: must be finite"),
    ("u-max-string", 'u_max = "big"', "control.u_max: must be a number"),
    ("near-boundary-unknown", 'near_boundary = "s2"', "control.near_boundary: must be one of 's1', 'hold', got 's2'"),
    ("unknown-key", "safeguard_floor = 3", "control.safeguard_floor: unknown key"),
]


@pytest.mark.parametrize("case, keys, message", BAD, ids=[b[0] for b in BAD])
def test_bad_setting_exits_2_with_one_line_naming_the_field(tmp_path, capsys, case, keys, message):
    path = tmp_path / f"{case}.toml"
    path.write_text(BASE.replace(SUBSTEPS, SUBSTEPS + keys + "\n", 1))
    before = sorted(tmp_path.iterdir())
    code = cli.main(["generate", str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0] and message in lines[0], lines[0]
    assert sorted(tmp_path.iterdir()) == before
