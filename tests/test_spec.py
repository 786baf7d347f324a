"""Spec loading: the paper's examples load exactly; malformed specs fail with exit code 2 and
one line naming the file and the field."""
from __future__ import annotations

import math
import subprocess
import sys

import pytest

import cli
import generator
from conftest import EXAMPLES, ROOT

BASE = (EXAMPLES / "rigid_body.toml").read_text()


def test_rigid_body_is_the_paper_example():
    s = generator.load_spec(EXAMPLES / "rigid_body.toml")
    assert (s.n, s.m) == (3, 2)
    assert s.S1 == (1, 2) and s.S2 == () and s.S3 == ((1, 2, 1),) and s.K3 == ((1, 3),)
    assert s.target == (0, 0, 3) and s.x0 == (0, 0, -3)
    assert (s.epsilon, s.gamma, s.kappa) == (0.5, 0.5, 2)
    assert len(s.obstacles) == 3


def test_rolling_disc_is_the_paper_example():
    s = generator.load_spec(EXAMPLES / "rolling_disc.toml")
    assert (s.n, s.m) == (4, 2)
    assert s.S2 == ((1, 2),) and s.K2 == (1,) and s.S3 == ((1, 2, 2),) and s.K3 == ((3, 7),)
    assert s.target == (2.5, 1.5, 0, math.pi / 4) and s.x0 == (-2.5, -2.5, 0, math.pi / 4)
    assert (s.epsilon, s.gamma, s.kappa) == (0.75, 0.5, 2)


def test_spec_hash_changes_with_the_text(tmp_path):
    p = tmp_path / "a.toml"
    p.write_text(BASE)
    h1 = generator.load_spec(p).sha256
    p.write_text(BASE.replace("gamma = 0.5", "gamma = 0.25"))
    assert generator.load_spec(p).sha256 != h1


def test_caret_power_and_parameters(tmp_path):
    text = BASE.replace('["0", "1", "x1**2"]', '["0", "1", "c*x1^2"]').replace(
        "[system]", "[parameters]\nc = \"2/2\"\n\n[system]")
    p = tmp_path / "p.toml"
    p.write_text(text)
    s = generator.load_spec(p)
    assert s.parameters == {"c": 1.0}
    d = generator.design(s)
    assert d.fmatrix([1.0, 2.0, 0.0])[2].tolist() == [-4.0, 1.0, -2.0]


# (id, text to replace, replacement, what the one-line message must name)
BAD = [
    ("missing-name", 'name = "rigid_body"\n', "", "name: missing"),
    ("missing-target", "target = [0, 0, 3]\n", "", "navigation.target: missing"),
    ("missing-table", "[control]\nepsilon = 0.5\ngamma = 0.5\nsubsteps = 100\n", "",
     "control: missing table"),
    ("target-length", "target = [0, 0, 3]", "target = [0, 3]", "navigation.target: must have 3"),
    ("field-length", '["0", "1", "x1**2"]', '["0", "1"]', "system.fields[1]: must have 3"),
    ("unknown-name", '"x1**2"]', '"y**2"]', "system.fields[1][2]: unknown name 'y'"),
    ("not-whitelisted", '"x1**2"]', '"floor(x1)"]', "system.fields[1][2]: call of 'floor'"),
    ("dunder-import", '"x1**2"]', "\"__import__('os')\"]", "system.fields[1][2]"),
    ("attribute", '"x1**2"]', '"x1.real"]', "system.fields[1][2]: attribute access"),
    ("kappa-text", "kappa = 2 ", 'kappa = "two" ', "navigation.kappa: must be a number"),
    ("x0-in-obstacle", "x0 = [0, 0, -3]", "x0 = [0, 0, 1.75]", "simulation.x0: [0.0, 0.0, 1.75] is inside obstacle 1"),
    ("x0-outside", "x0 = [0, 0, -3]", "x0 = [0, 0, -4]", "simulation.x0: [0.0, 0.0, -4.0] is outside the workspace"),
    ("target-in-obstacle", "target = [0, 0, 3]", "target = [-2, 0, 0]", "navigation.target: "),
    ("count", "S1 = [1, 2]", "S1 = [1]", "brackets: |S1|+|S2|+|S3| = 2"),
    ("index-range", "S1 = [1, 2]", "S1 = [1, 3]", "brackets.S1[1]: input index 3 out of range"),
    ("triple-range", "triple = [1, 2, 1]", "triple = [1, 2, 5]", "brackets.S3[0].triple[2]"),
    ("rank-deficient", "S1 = [1, 2]\nS2 = []", "S1 = [1]\nS2 = [[1, 2]]",
     "brackets: F(x) is singular"),
    ("duplicate-state", 'states = ["x1", "x2", "x3"]', 'states = ["x1", "x2", "x1"]',
     "system.states[2]: duplicate state name 'x1'"),
    ("reserved-state", 'states = ["x1", "x2", "x3"]', 'states = ["x1", "x2", "pi"]',
     "system.states[2]: 'pi' is reserved"),
    ("bad-name", 'name = "rigid_body"', 'name = "rigid body"', "name: 'rigid body' is not a C identifier"),
    ("unknown-key", "kappa = 2 ", "kapa = 2 ", "navigation.kapa: unknown key"),
    ("epsilon-negative", "epsilon = 0.5", "epsilon = -0.5", "control.epsilon: must be positive"),
    ("substeps-float", "substeps = 100", "substeps = 1.5", "control.substeps: must be an integer"),
    ("K-equal", "K = [1, 3]", "K = [2, 2]", "brackets.S3[0].K: K1 and K2 must differ"),
    ("self-bracket", "S3 = [{ triple = [1, 2, 1], K = [1, 3] }]",
     "S3 = [{ triple = [1, 1, 2], K = [1, 3] }]", "brackets.S3[0]: "),
    ("toml-syntax", "epsilon = 0.5", "epsilon = = 0.5", "invalid TOML"),
    ("nan", "gamma = 0.5", "gamma = nan", "control.gamma: must be finite"),
    ("obstacle-syntax", '"(x1 + 2)**2 + x2**2 + x3**2 - 0.36"', '"(x1 + 2)**2 +"',
     "navigation.obstacles[2]: syntax error"),
    ("unknown-control-key", "gamma = 0.5", 'gamma = 0.5\nsubsteps_note = 1', "control.substeps_note: unknown key"),
    ("epsilon-tiny", "epsilon = 0.5", "epsilon = 1e-300", "control.epsilon: 1e-300 is outside"),
    ("gamma-huge", "gamma = 0.5", "gamma = 1e308", "control.gamma: 1e+308 exceeds"),
    ("too-many-intervals", "duration = 2000", "duration = 9e6", "simulation.duration: 9e+06 is too long"),
    ("big-literal", '"x1**2"]', '"1' + "0" * 400 + '*x1"]', "system.fields[1][2]: literal"),
    ("field-not-finite-at-x0", '"x1**2"]', '"1/x1"]', "system.fields: F(x) is not finite"),
    ("potential-not-finite", "kappa = 2 ", 'potential = "1/x1"\nkappa = 2 ', "navigation: P(x) is not finite at simulation.x0"),
    ("bounds-miss-x0", "# bounds = [[-3.5, 3.5], [-3.5, 3.5], [-3.5, 3.5]]",
     "bounds = [[-3.5, 3.5], [-3.5, 3.5], [0, 3.5]]", "navigation.bounds: do not contain simulation.x0"),
]


@pytest.mark.parametrize("case, old, new, message", BAD, ids=[b[0] for b in BAD])
def test_bad_spec_exits_2_with_one_line_naming_the_field(tmp_path, capsys, case, old, new, message):
    assert old in BASE, f"the catalogue entry {case} no longer matches the example"
    path = tmp_path / f"{case}.toml"
    path.write_text(BASE.replace(old, new, 1))
    before = sorted(tmp_path.iterdir())
    code = cli.main(["check", str(path)])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    assert message in lines[0], lines[0]
    assert sorted(tmp_path.iterdir()) == before       # nothing written


def test_missing_file_and_bad_arguments(tmp_path, capsys):
    assert cli.main(["check", str(tmp_path / "nope.toml")]) == 2
    assert "nope.toml: cannot read" in capsys.readouterr().err
    spec = str(EXAMPLES / "rigid_body.toml")
    for argv, words in [
        (["simulate", spec, "--x0", "1,2"], "--x0: expected 3"),
        (["simulate", spec, "--x0", "0,0,1.75"], "--x0: [0.0, 0.0, 1.75] is inside obstacle 1"),
        (["simulate", spec, "--x0", "0,0,import"], "--x0:"),
        (["simulate", spec, "--duration", "-1"], "--duration: must be between eps"),
        (["simulate", spec, "--duration", "1e-9"], "--duration: must be between eps"),
        (["simulate", spec, "-o", str(tmp_path)], "is a directory, not a file name"),
        (["simulate", spec, "--x0", "1" + "0" * 400 + ",0,0"], "not a finite double"),
        (["simulate", spec, "--duration", "abc"], "invalid float value"),
        (["simulate", spec, "-o", str(tmp_path / "no" / "dir.csv")], "-o: directory"),
        (["frobnicate"], "invalid choice"),
    ]:
        assert _run(argv) == 2, argv
        err = capsys.readouterr().err
        assert len(err.strip().splitlines()) == 1, err
        assert words in err, (argv, err)


def _run(argv: list[str]) -> int:
    """cli.main's exit code, whether it returns it or argparse raises SystemExit."""
    try:
        return cli.main(argv)
    except SystemExit as exc:
        return int(exc.code)


def test_no_traceback_from_the_console_entry_point(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text(BASE.replace('"x1**2"]', "\"__import__('os').system('touch pwned')\"]"))
    proc = subprocess.run([sys.executable, "cli.py", "check", str(bad)], cwd=ROOT,
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (ROOT / "pwned").exists() and not (tmp_path / "pwned").exists()
