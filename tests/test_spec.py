"""Spec loading: the paper's examples load exactly; malformed specs fail with exit code 2 and
one line naming the file and the field."""
from __future__ import annotations

import math
import re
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
    # the name prefixes every C symbol and names the files: a C identifier, nothing else
    ("name-escape", 'name = "rigid_body"', 'name = "../x"', "name: '../x' is not a C identifier"),
    ("name-absolute", 'name = "rigid_body"', 'name = "/tmp/x"', "name: '/tmp/x' is not a C identifier"),
    ("name-c-keyword", 'name = "rigid_body"', 'name = "switch"', "name: 'switch' is a C keyword"),
    ("name-c-header", 'name = "rigid_body"', 'name = "math"', "name: 'math' names a C standard header"),
    ("name-c-header-stdint", 'name = "rigid_body"', 'name = "stdint"', "name: 'stdint' names a C standard header"),
    ("name-system-header", 'name = "rigid_body"', 'name = "features"', "name: 'features' names a system header"),
    ("name-python-header", 'name = "rigid_body"', 'name = "Python"', "name: 'Python' names a system header"),
    ("name-underscore", 'name = "rigid_body"', 'name = "_Rigid"', "name: '_Rigid' may not start with '_'"),
    ("name-long", 'name = "rigid_body"', 'name = "' + "r" * 41 + '"', "name: is 41 characters long"),
    ("name-unicode", 'name = "rigid_body"', 'name = "r\u00e9gion"', "name: 'région' is not a C identifier"),
    # expressions: nothing outside the whitelist, nothing executed
    ("subscript", '"x1**2"]', '"x1[0]"]', "system.fields[1][2]: subscripts not allowed"),
    ("lambda", '"x1**2"]', '"(lambda: 1)()"]', "system.fields[1][2]: calls are not allowed"),
    ("comprehension", '"x1**2"]', '"[x1 for x1 in x2]"]', "system.fields[1][2]: comprehensions"),
    ("f-string", '"x1**2"]', "\"f'{x1}'\"]", "system.fields[1][2]: f-strings"),
    ("open-call", '"x1**2"]', "\"open('/etc/passwd')\"]", "system.fields[1][2]: call of 'open'"),
    ("null-byte", '"x1**2"]', '"x1\\u0000"]', "system.fields[1][2]: syntax error"),
    # resource limits
    ("exponent", '"x1**2"]', '"x1**100000000"]', "system.fields[1][2]: exponent 1e+08 is too large"),
    ("nested-powers", '"x1**2"]', '"(x1**64)**64"]', "system.fields[1][2]: '(x1**64)**64' has degree up to 4096"),
    ("product-of-powers", '"x1**2"]', '"' + "*".join(["x1**60"] * 5) + '"]', "has degree up to 300"),
    ("computed-exponent", '"x1**2"]', '"x1**(10**8)"]', "has degree up to 1e+08"),
    ("expression-length", '"x1**2"]', '"' + "+".join(["x1"] * 7000) + '"]',
     "system.fields[1][2]: expression is 20999 characters long"),
    ("nesting-depth", '"x1**2"]', '"' + "-" * 300 + 'x1"]', "system.fields[1][2]: expression nests deeper"),
    ("too-many-states", 'states = ["x1", "x2", "x3"]', "states = [" + ", ".join(f'"s{i}"' for i in range(33)) + "]",
     "system.states: must list 2 to 32 states, has 33"),
    ("too-many-inputs", '  ["0", "1", "x1**2"],\n', '  ["0", "1", "x1**2"],\n  ["0", "0", "1"],\n  ["1", "1", "1"],\n',
     "system.fields: must list 1 to 3 vector fields"),
    ("too-many-obstacles", '  "(x1 + 2)**2 + x2**2 + x3**2 - 0.36",\n',
     '  "(x1 + 2)**2 + x2**2 + x3**2 - 0.36",\n' + '  "x1**2 + x2**2 + x3**2 + 1",\n' * 254,
     "navigation.obstacles: more than 256 obstacles"),
    ("substeps-huge", "substeps = 100", "substeps = 100001", "control.substeps: must be between 1 and 100000"),
    ("substeps-zero", "substeps = 100", "substeps = 0", "control.substeps: must be between 1 and 100000"),
    ("duration-inf", "duration = 2000", "duration = inf", "simulation.duration: must be finite"),
    ("duration-long", "duration = 2000", "duration = 1e8", "simulation.duration: 1e+08 is too long"),
    ("kappa-huge-int", "kappa = 2 ", "kappa = 1" + "0" * 400 + " ", "navigation.kappa: must be a finite double"),
    ("toml-int-digits", "kappa = 2 ", "kappa = 1" + "0" * 5000 + " ", "invalid TOML: Exceeds the limit"),
    ("toml-nesting", "kappa = 2 ", "kappa = " + "[" * 3000 + "]" * 3000 + " ", "invalid TOML: nested too deeply"),
    ("key-with-newline", "kappa = 2 ", '"kap\\npa" = 2 ', "navigation.kap\\npa: unknown key"),
    ("too-many-parameters", "[system]", "[parameters]\n" + "".join(f"p{i} = {i}\n" for i in range(257)) + "[system]",
     "parameters: more than 256 parameters"),
]


@pytest.mark.parametrize("case, old, new, message", BAD, ids=[b[0] for b in BAD])
def test_bad_spec_exits_2_with_one_line_naming_the_field(tmp_path, capsys, case, old, new, message):
    assert old in BASE, f"the catalogue entry {case} no longer matches the example"
    path = tmp_path / f"{case}.toml"
    path.write_text(BASE.replace(old, new, 1))
    before = sorted(tmp_path.iterdir())
    code = cli.main(["generate", str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert str(path) in lines[0]
    assert message in lines[0], lines[0]
    assert "Traceback" not in err
    assert sorted(tmp_path.iterdir()) == before       # nothing written: no out/, no temp files


def hostile_brackets(n: int = 8, m: int = 4, depth: int = 90) -> str:
    """A spec whose fields are deeply nested products: each field is under 800 characters,
    but their order-3 brackets would make a symbolic graph of tens of millions of nodes."""
    e = "x1"
    for k in range(depth):
        e = f"sin(x{k % n + 1}*{e})"
    states = [f"x{i}" for i in range(1, n + 1)]
    fields = []
    for j in range(m):
        f = ["0"] * n
        f[j] = "1"
        for k in range(m, n):
            f[k] = f"x{(j + k) % n + 1}*{e}"
        fields.append(f)
    q = lambda items: "[" + ", ".join(f'"{i}"' for i in items) + "]"   # noqa: E731
    return (f'name = "hostile"\n[system]\nstates = {q(states)}\n'
            f"fields = [{', '.join(q(f) for f in fields)}]\n"
            f'[navigation]\ntarget = {[0.1] * n}\nworkspace = "1"\nbounds = {[[-1, 1]] * n}\n'
            f"[control]\nepsilon = 0.5\ngamma = 0.5\n[simulation]\nx0 = {[0.2] * n}\n")


def test_brackets_that_blow_up_are_refused_before_they_are_built(tmp_path, capsys):
    """The symbolic-work budget of the bracket computation (generator.brackets.Budget): the
    spec fails with a one-line error on brackets, in seconds, instead of building the graph."""
    path = tmp_path / "hostile.toml"
    path.write_text(hostile_brackets())
    code = cli.main(["generate", str(path), "-o", str(tmp_path / "out")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert f"{path}: brackets: the Lie brackets of the fields would take more than" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hostile.toml"]


def test_given_brackets_are_charged_too(monkeypatch):
    """Listing the brackets skips the search, not the budget: their columns are estimated
    before they are built (the rigid body lists S1, S2 and S3)."""
    from generator.symbolic import brackets
    spec = generator.load_spec(EXAMPLES / "rigid_body.toml")
    monkeypatch.setattr(brackets, "MAX_NODES", 100)
    with pytest.raises(generator.SpecError, match="brackets: the Lie brackets of the fields "
                                                  "would take more than 100 symbolic"):
        generator.design(spec, samples=50)


def test_one_budget_caps_the_sum_of_the_bracket_stages(monkeypatch):
    """The search (brackets.choose), its candidates and the columns design() builds draw on one
    budget: with MAX_NODES below their sum but above each stage alone, the spec is refused."""
    from generator.symbolic import brackets
    spec = generator.load_spec(EXAMPLES / "kinematic_car.toml")     # brackets chosen
    stages: dict[str, int] = {}
    charge = brackets.Budget.charge

    def spy(self, nodes):
        frame = sys._getframe(1)
        while frame.f_code.co_name not in ("candidates", "choose", "design"):
            frame = frame.f_back
        stages[frame.f_code.co_name] = stages.get(frame.f_code.co_name, 0) + nodes
        charge(self, nodes)
    monkeypatch.setattr(brackets.Budget, "charge", spy)
    generator.design(spec, samples=200)
    total = sum(stages.values())
    assert set(stages) == {"candidates", "choose", "design"} and min(stages.values()) > 0
    limit = max(max(stages.values()), total - min(stages.values()) // 2)
    assert max(stages.values()) <= limit < total, stages
    monkeypatch.setattr(brackets, "MAX_NODES", limit)
    with pytest.raises(generator.SpecError, match=re.escape(
            f"brackets: the Lie brackets of the fields would take more than {limit:.3g} symbolic")):
        generator.design(spec, samples=200)
    monkeypatch.setattr(brackets, "MAX_NODES", total)                # the sum itself fits
    generator.design(spec, samples=200)


def test_the_input_graph_cap_names_the_field(tmp_path, monkeypatch):
    from generator.symbolic import designer as symbolic
    monkeypatch.setattr(symbolic, "MAX_INPUT_NODES", 30)
    path = tmp_path / "big.toml"
    many = "+".join(f"sin({k}*x1)" for k in range(20))
    path.write_text(BASE.replace('"x1**2"]', '"' + many + '"]'))
    with pytest.raises(generator.SpecError, match=r"system\.fields: the expressions make a "
                                                   r"symbolic graph of \d+ nodes \(limit 30\)"):
        generator.design(generator.load_spec(path))


def test_an_oversized_file_is_refused_unread(tmp_path):
    path = tmp_path / "huge.toml"
    path.write_text(BASE + "#" * 1_000_001 + "\n")
    with pytest.raises(generator.SpecError, match="huge.toml: larger than 1000000 bytes"):
        generator.load_spec(path)


def bad_arguments(tmp_path):
    """(argv, the spec file the line must name or None, words): bad CLI arguments."""
    spec = str(EXAMPLES / "rigid_body.toml")
    afile = tmp_path / "afile"
    afile.write_text("x")
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    return [
        (["check", str(tmp_path / "nope.toml")], "nope.toml", "nope.toml: cannot read"),
        (["check", str(tmp_path)], str(tmp_path), "cannot read"),
        (["simulate", spec, "--x0", "1,2"], spec, "--x0: expected 3"),
        (["simulate", spec, "--x0", "0,0,1.75"], spec, "--x0: [0.0, 0.0, 1.75] is inside obstacle 1"),
        (["simulate", spec, "--x0", "0,0,import"], spec, "--x0:"),
        (["simulate", spec, "--x0", "0,0,__import__('os')"], spec, "--x0: call of '__import__' is not allowed"),
        (["simulate", spec, "--x0", "nan,0,0"], spec, "--x0: unknown name 'nan'"),
        (["simulate", spec, "--duration", "-1"], spec, "--duration: must be between eps"),
        (["simulate", spec, "--duration", "1e-9"], spec, "--duration: must be between eps"),
        (["simulate", spec, "--duration", "inf"], spec, "--duration: must be between eps"),
        (["simulate", spec, "--duration", "nan"], spec, "--duration: must be between eps"),
        (["simulate", spec, "--duration", "1e9"], spec, "--duration: must be between eps"),
        (["simulate", spec, "-o", str(tmp_path)], spec, "is a directory, not a file name"),
        (["simulate", spec, "--x0", "1" + "0" * 400 + ",0,0"], spec, "not a finite double"),
        (["simulate", spec, "--duration", "abc"], None, "--duration: invalid float value"),
        (["simulate", spec, "--backend", "gpu"], None, "--backend: invalid choice"),
        (["simulate", spec, "-o", str(tmp_path / "no" / "dir.csv")], spec, "-o: directory"),
        (["generate", spec, "-o", str(afile)], spec, "exists and is not a directory"),
        (["generate", spec, "-o", str(foreign)], spec, "use --force"),
        (["generate", spec, "--precision", "half"], None, "--precision: invalid choice"),
        (["run", str(EXAMPLES / "chained_form.toml"), "-o", str(foreign)], "chained_form.toml",
         "use --force"),
        (["bench", spec, "--intervals", "0"], spec, "--intervals: must be between 1 and"),
        (["bench", spec, "--repeats", "100000"], spec, "--repeats: must be between 1 and"),
        (["target-test", spec], None, "--target"),
        (["frobnicate"], None, "invalid choice"),
        (["check"], None, "spec"),
    ]


def test_bad_arguments_exit_2_with_one_line_and_write_nothing(tmp_path, capsys):
    cases = bad_arguments(tmp_path)
    before = sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*"))
    for argv, names, words in cases:
        assert _run(argv) == 2, argv
        err = capsys.readouterr().err
        lines = err.strip().splitlines()
        assert len(lines) == 1 and "Traceback" not in err, (argv, err)
        assert words in lines[0], (argv, err)
        if names is not None:
            assert names in lines[0], (argv, err)
    assert sorted(p.relative_to(tmp_path) for p in tmp_path.rglob("*")) == before
    assert len(cases) + len(BAD) >= 30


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


def test_loading_a_spec_opens_only_that_file_and_imports_nothing(tmp_path, monkeypatch):
    """TOML has no include or import, and the loader adds none: a spec naming other files and
    modules everywhere opens exactly one file and loads no module."""
    import builtins
    import io

    other = tmp_path / "secret.toml"
    other.write_text('name = "secret"\n')
    text = (BASE.replace('description = "', f'description = "{other} ')
            .replace('"x1**2"]', "\"__import__('antigravity')\"]"))
    path = tmp_path / "spec.toml"
    path.write_text('include = "' + str(other) + '"\n' + text)
    opened = []
    real_open = builtins.open

    def spy(file, *args, **kwargs):
        opened.append(str(file))
        return real_open(file, *args, **kwargs)
    monkeypatch.setattr(builtins, "open", spy)
    monkeypatch.setattr(io, "open", spy)
    modules = set(sys.modules)
    with pytest.raises(generator.SpecError, match="include: unknown key"):
        generator.load_spec(path)
    path.write_text(text)
    del opened[1:]                                    # the test's own write
    with pytest.raises(generator.SpecError, match=r"system\.fields\[1\]\[2\]: call of "
                                                  r"'__import__' is not allowed"):
        generator.load_spec(path)
    assert opened == [str(path), str(path)]
    assert set(sys.modules) == modules


def test_a_changed_spec_names_the_hash_of_what_it_now_says():
    """dataclasses.replace on a Spec: the package's provenance line is the sha256 of the changed
    spec's canonical content, not the file's; an unchanged spec keeps the file's sha256."""
    import dataclasses
    import hashlib

    from generator.codegen import package
    from generator.symbolic.designer import with_runtime

    path = EXAMPLES / "chained_form.toml"
    spec = generator.load_spec(path)
    file_sha = hashlib.sha256(path.read_bytes()).hexdigest()
    assert spec.sha256 == spec.source_sha256 == file_sha
    assert dataclasses.replace(spec, gamma=spec.gamma).source_sha256 == file_sha
    changed = dataclasses.replace(spec, gamma=spec.gamma / 2)
    assert changed.source_sha256 not in (file_sha, spec.content_sha256)
    assert len(changed.source_sha256) == 64
    d = with_runtime(generator.design(spec), gamma=spec.gamma / 2)
    files = package.render(d)
    assert file_sha not in files[f"{spec.name}.h"]
    assert f"sha256 {changed.source_sha256}" in files[f"{spec.name}.h"]
