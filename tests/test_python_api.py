"""The Python API as a notebook user sees it (issue 15): ``import generator``, specs from a dict
or a TOML string, ``design.with_``, ``Controller.simulate``'s result object and its plot, the
betas, P and the free-space test of a design, and the README's worked example."""
from __future__ import annotations

import copy
import math
import re
import tomllib
from pathlib import Path

import matplotlib
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from matplotlib.figure import Figure

import test_fuzz_spec as fuzz_spec

import generator
from generator.checks.reference import Reference

ROOT = Path(__file__).resolve().parent.parent
UNICYCLE = ROOT / "tests" / "data" / "unicycle.toml"
HALFSPACE = ROOT / "tests" / "data" / "halfspace.toml"


def unicycle_dict() -> dict:
    return tomllib.loads(UNICYCLE.read_text())


@pytest.fixture(scope="module")
def unicycle():
    return generator.design(generator.load_spec(UNICYCLE))


@pytest.fixture(scope="module")
def unicycle_c(unicycle):
    return generator.build(unicycle)


@pytest.fixture(scope="module")
def unicycle_ref(unicycle):
    return Reference(unicycle)


# -- specs from a dict or a string ----------------------------------------------------------------
def test_public_names_are_exported():
    for name in ("Spec", "SpecError", "load_spec", "loads", "spec_from_dict", "design", "build",
                 "run", "Design", "Controller", "Simulation", "Status"):
        assert name in generator.__all__, name
        assert getattr(generator, name) is not None


def test_a_dict_and_a_string_give_the_file_s_spec():
    from_file = generator.load_spec(UNICYCLE)
    from_dict = generator.spec_from_dict(unicycle_dict())
    from_text = generator.loads(UNICYCLE.read_text())
    assert from_dict.content_sha256 == from_file.content_sha256 == from_text.content_sha256
    assert (from_dict.path, from_text.path) == ("<dict>", "<string>")
    assert from_text.sha256 == from_file.sha256            # the same bytes as the file
    assert from_dict.source_sha256 == from_dict.content_sha256
    named = generator.loads(UNICYCLE.read_text(), name="cell 3")
    assert named.path == "cell 3" and named.content_sha256 == from_file.content_sha256


def test_a_dict_may_hold_tuples_and_numpy_values():
    d = unicycle_dict()
    d["simulation"]["x0"] = np.array([-2.0, -0.5, 0.0])
    d["navigation"]["target"] = (np.float64(1.5), 0.5, np.int64(0))
    d["control"]["substeps"] = np.int64(50)
    spec = generator.spec_from_dict(d)
    assert spec.content_sha256 == generator.load_spec(UNICYCLE).content_sha256


def test_the_caller_s_dict_is_not_changed():
    d = unicycle_dict()
    before = copy.deepcopy(d)
    generator.spec_from_dict(d)
    assert d == before


# (path into the document, new value): each error as a file gives it
MUTATIONS = [
    (("control", "epsilon"), -1),
    (("control", "epsilon"), "0.1"),
    (("control", "substeps"), 2.5),
    (("control", "epsilom"), 0.1),
    (("navigation", "obstacles"), ["x +* 2"]),
    (("navigation", "target"), [1, 2]),
    (("simulation", "x0"), [-0.2, 0.1, 0]),             # inside obstacle 1
    (("system", "fields"), [["cos(theta)", "sin(phi)", "0"], ["0", "0", "1"]]),
    (("name",), "int"),
]


def toml_value(value) -> str:
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, list):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    return repr(value)


def mutated_text(path: tuple[str, ...], value) -> str:
    """The unicycle file with one key set (a line appended to or replaced in its table)."""
    lines = UNICYCLE.read_text().splitlines()
    key = path[-1]
    if len(path) == 1:
        lines = [f"{key} = {toml_value(value)}" if ln.startswith(f"{key} =") else ln
                 for ln in lines]
        return "\n".join(lines) + "\n"
    table = f"[{path[0]}]"
    out, inside = [], False
    for ln in lines:
        if inside and ln.startswith(f"{key} ="):
            continue
        out.append(ln)
        if ln.strip() == table:
            inside = True
            out.append(f"{key} = {toml_value(value)}")
        elif ln.startswith("["):
            inside = ln.strip() == table
    return "\n".join(out) + "\n"


@pytest.mark.parametrize("path,value", MUTATIONS)
def test_dict_and_string_errors_are_the_file_s(tmp_path, path, value):
    text = mutated_text(path, value)
    file = tmp_path / "u.toml"
    file.write_text(text)
    with pytest.raises(generator.SpecError) as from_file:
        generator.load_spec(file)
    d = tomllib.loads(text)
    with pytest.raises(generator.SpecError) as from_dict:
        generator.spec_from_dict(d)
    with pytest.raises(generator.SpecError) as from_text:
        generator.loads(text, name="mine")
    file_message = str(from_file.value)
    assert file_message.startswith(f"{file}: ") and from_file.value.field
    assert str(from_dict.value) == file_message.replace(str(file), "<dict>", 1)
    assert str(from_text.value) == file_message.replace(str(file), "mine", 1)
    assert from_dict.value.field == from_file.value.field


def with_epsilon(value) -> dict:
    d = unicycle_dict()
    d["control"]["epsilon"] = value
    return d


@pytest.mark.parametrize("doc,message", [
    ([1, 2], "<dict>: must be a table (a dict), got an array"),
    ({"name": "u", 3: "x"}, "<dict>: 3: keys must be strings, got an integer"),
    ({**unicycle_dict(), "brackets": {"S2": [{"pair": [1, 2], 5: 1}]}},
     "<dict>: brackets.S2[0].5: keys must be strings, got an integer"),
    (with_epsilon(object()), "<dict>: control.epsilon: must be a number, got object"),
    (with_epsilon({1.5}), "<dict>: control.epsilon: must be a number, got set"),
    (with_epsilon(np.array([0.1, 0.2])), "<dict>: control.epsilon: must be a number, got an "
                                         "array"),
])
def test_dict_only_errors_name_the_field(doc, message):
    with pytest.raises(generator.SpecError) as info:
        generator.spec_from_dict(doc)
    assert str(info.value) == message


def test_a_self_containing_dict_is_one_error():
    d = unicycle_dict()
    d["parameters"] = {}
    d["parameters"]["loop"] = d["parameters"]
    with pytest.raises(generator.SpecError) as info:
        generator.spec_from_dict(d)
    assert str(info.value) == "<dict>: nested too deeply"


@pytest.mark.parametrize("text,message", [
    ("name = ", "<string>: invalid TOML: "),
    ("x" * (1_000_001), "<string>: larger than 1000000 bytes"),
    ("name = '\ud800'", "<string>: not UTF-8 text"),
])
def test_string_errors_are_the_file_s(text, message):
    with pytest.raises(generator.SpecError) as info:
        generator.loads(text)
    assert str(info.value).startswith(message)


def test_a_name_with_a_line_break_is_refused():
    with pytest.raises(generator.SpecError) as info:
        generator.loads(UNICYCLE.read_text(), name="a\nb")
    assert "\n" not in str(info.value) and "non-printable" in str(info.value)


def toml_text(value) -> str:
    """``value`` as TOML (inline tables), strings written as they are (escaping only what TOML
    must: quotes, backslashes, control characters)."""
    if isinstance(value, dict):
        return "{" + ", ".join(f"{toml_text(k)} = {toml_text(v)}" for k, v in value.items()) + "}"
    if isinstance(value, list):
        return "[" + ", ".join(map(toml_text, value)) + "]"
    if isinstance(value, str):
        return '"' + "".join(f"\\u{ord(c):04x}" if ord(c) < 0x20 or ord(c) == 0x7F or c in '"\\'
                             else c for c in value) + '"'
    return fuzz_spec.toml_value(value)


@settings(max_examples=150, derandomize=True, deadline=None, database=None)
@given(st.lists(fuzz_spec.mutation, min_size=1, max_size=3))
def test_mutated_examples_read_alike_from_a_dict_and_a_string(mutations):
    """The fuzzer's mutations of the examples: the dict and its TOML text give the same spec
    or the same error (a string that is not UTF-8, a lone surrogate, is an error of both)."""
    doc = copy.deepcopy(fuzz_spec.EXAMPLE_DOCS[mutations[0][0]])
    for _, pick, how, new, junk in mutations:
        paths = fuzz_spec._paths(doc)
        if paths:
            fuzz_spec._mutate(doc, paths[pick % len(paths)], how, new, junk)
    text = "".join(f"{toml_text(k)} = {toml_text(v)}\n" for k, v in doc.items())
    outcomes = []
    for read in (lambda: generator.spec_from_dict(doc, name="x"),
                 lambda: generator.loads(text, name="x")):
        try:
            outcomes.append(read().content_sha256)
        except generator.SpecError as exc:
            outcomes.append(str(exc))
    try:
        text.encode("utf-8")
    except UnicodeEncodeError:
        assert all(o.startswith("x: ") and "not UTF-8" in o for o in outcomes), outcomes
    else:
        assert outcomes[0] == outcomes[1]


def test_a_lone_surrogate_in_a_dict_is_refused():
    d = unicycle_dict()
    d["description"] = "bad \ud800"
    with pytest.raises(generator.SpecError) as info:
        generator.spec_from_dict(d)
    assert str(info.value) == "<dict>: description: not UTF-8 text (a lone surrogate)"


# -- design.with_ ---------------------------------------------------------------------------------
def test_with_changes_the_runtime_constants_and_keeps_the_columns(unicycle):
    x0, target = (-2.0, 0.5, 0.1), (1.0, 0.8, 0.0)
    d = unicycle.with_(epsilon=0.1, gamma=2.0, substeps=20, target=target, x0=x0, duration=10,
                       kappa=3)
    assert (d.epsilon, d.gamma, d.substeps) == (0.1, 2.0, 20)
    assert (d.spec.epsilon, d.spec.gamma, d.spec.substeps) == (0.1, 2.0, 20)
    assert (d.spec.x0, d.spec.target, d.spec.duration, d.spec.kappa) == (x0, target, 10.0, 3.0)
    assert d.columns == unicycle.columns
    assert unicycle.spec.epsilon == 0.2 and unicycle.spec.kappa == 2     # unchanged
    assert unicycle.with_() is unicycle
    # P of the new design is the reference's for the new target and kappa, not the old one's
    ref = Reference(d)
    x = np.array([0.3, -1.4, 0.4])
    assert d.potential(x) == pytest.approx(ref.potential(x), rel=1e-12)
    assert abs(d.potential(x) - unicycle.potential(x)) > 1e-5
    np.testing.assert_allclose(d.coefficients(x), ref.coefficients(x), rtol=1e-10)


def test_with_names_every_unknown_argument(unicycle):
    with pytest.raises(TypeError) as info:
        unicycle.with_(epsilom=0.1, gama=2, gamma=1)
    text = str(info.value)
    assert "'epsilom'" in text and "'gama'" in text
    assert text.count("'gamma'") == 1                     # the suggestion; gamma= is known
    assert "did you mean 'epsilon'" in text and "did you mean 'gamma'" in text
    assert "\n" not in text


@pytest.mark.parametrize("changes,message", [
    ({"epsilon": -1}, "with_(): epsilon: must be positive, got -1"),
    ({"epsilon": 1e4}, "with_(): epsilon: 10000 is outside [1e-06, 1000]"),
    ({"epsilon": "0.1"}, "with_(): epsilon: must be a number, got a string"),
    ({"gamma": 2e6}, "with_(): gamma: 2e+06 exceeds the limit 1e+06"),
    ({"substeps": 2.5}, "with_(): substeps: must be an integer, got a number"),
    ({"substeps": 0}, "with_(): substeps: must be between 1 and 100000, got 0"),
    ({"x0": [1, 2]}, "with_(): x0: must have 3 entries, has 2"),
    ({"x0": [-0.2, 0.1, 0]}, "with_(): x0: [-0.2, 0.1, 0.0] is inside obstacle 1 (beta_1 = "
                             "-0.25 <= 0)"),
    ({"target": [9, 0, 0]}, "with_(): target: [9.0, 0.0, 0.0] is outside the workspace"),
    ({"duration": math.inf}, "with_(): duration: must be finite, got inf"),
    ({"epsilon": 1e-6}, "with_(): epsilon: the duration 40 is too long: at most 1e+07 and "
                        "10000000 intervals of eps = 1e-06"),
    ({"kappa": 0}, "with_(): kappa: must be positive, got 0"),
])
def test_with_refuses_bad_values_in_one_line(unicycle, changes, message):
    with pytest.raises(generator.SpecError) as info:
        unicycle.with_(**changes)
    assert str(info.value).startswith(message), str(info.value)


def test_with_refuses_kappa_for_a_custom_potential():
    d = generator.design(generator.load_spec(ROOT / "tests" / "data" / "planted.toml"))
    with pytest.raises(generator.SpecError) as info:
        d.with_(kappa=3)
    assert str(info.value).startswith("with_(): kappa: the spec's potential (")


def test_with_x0_or_target_in_vectors_of_numpy_and_expressions(unicycle):
    d = unicycle.with_(x0=np.array([-2.0, -0.5, 0.25]), target=("1.5", 0.5, "pi/100"))
    assert d.spec.x0 == (-2.0, -0.5, 0.25)
    assert d.spec.target == (1.5, 0.5, math.pi / 100)


# -- the betas, P and the free-space test ---------------------------------------------------------
def box_rows(design, count: int, seed: int) -> np.ndarray:
    box = np.array(design.rank.box)
    return np.random.default_rng(seed).uniform(box[:, 0], box[:, 1], size=(count, design.n))


def test_betas_potential_and_free_space_over_rows_match_the_reference(unicycle, unicycle_ref):
    rows = box_rows(unicycle, 300, seed=3)
    betas = unicycle.betas(rows)
    assert betas.shape == (300, 1 + len(unicycle.spec.obstacles))
    want = np.array([unicycle_ref.betas(x) for x in rows])
    np.testing.assert_allclose(betas, want, rtol=1e-13, atol=1e-13)
    free = unicycle.in_free_space(rows)
    assert free.dtype == bool and free.shape == (300,)
    assert np.array_equal(free, (want > 0).all(axis=1))
    assert 30 < free.sum() < 270                     # both kinds of points are tested
    inside = rows[free]
    P = unicycle.potential(inside)
    assert P.shape == (len(inside),)
    np.testing.assert_allclose(P, [unicycle_ref.potential(x) for x in inside], rtol=1e-12)
    np.testing.assert_allclose(unicycle.min_beta(inside),
                               [unicycle_ref.clearance(x) for x in inside], rtol=1e-13)


def test_one_state_gives_scalars(unicycle, unicycle_ref):
    x = np.array(unicycle.spec.x0)
    assert isinstance(unicycle.potential(x), float)
    assert unicycle.potential(x) == pytest.approx(unicycle_ref.potential(x), rel=1e-12)
    assert unicycle.betas(x).shape == (3,)
    assert unicycle.in_free_space(x) is True
    assert unicycle.in_free_space([-0.2, 0.1, 0.0]) is False          # inside obstacle 1
    assert unicycle.betas(np.zeros((0, 3))).shape == (0, 3)


def test_a_nan_beta_is_not_free_space():
    d = generator.design(generator.load_spec(HALFSPACE))
    rows = np.array([[-2.5, 0.0, 0.0], d.spec.x0])
    assert math.isnan(d.betas(rows)[0, 2])
    assert d.in_free_space(rows).tolist() == [False, True]


def test_a_wrong_shape_is_one_clear_error(unicycle):
    for bad in ([1.0, 2.0], np.zeros((4, 2)), np.zeros((2, 3, 3))):
        with pytest.raises(ValueError, match=r"3 entries"):
            unicycle.betas(bad)


# -- Controller.simulate ------------------------------------------------------------------------
def test_simulate_returns_a_result_object(unicycle, unicycle_c, unicycle_ref):
    r = unicycle_c.simulate()
    spec = unicycle.spec
    k = round(spec.duration / spec.epsilon)
    assert isinstance(r, generator.Simulation)
    assert r.t.shape == (k + 1,) and r.x.shape == (k + 1, 3)
    assert r.t[-1] == pytest.approx(spec.duration) and np.array_equal(r.x[0], spec.x0)
    assert (r.status.code, r.status.name, r.status.message) == (0, "OK", "ok")
    rows = r.x[::20]
    np.testing.assert_allclose(r.P[::20], [unicycle_ref.potential(x) for x in rows], rtol=1e-11)
    np.testing.assert_allclose(r.min_beta[::20], [unicycle_ref.clearance(x) for x in rows],
                               rtol=1e-12)
    # reached: within 1 % of the sampling box's diagonal of the target
    tol = 0.01 * np.linalg.norm(np.diff(np.array(unicycle.rank.box), axis=1))
    assert np.linalg.norm(r.x[-1] - np.array(spec.target)) < tol and r.reached is True
    # the first 10 intervals are the reference's (the safe step accepts them at full eps)
    np.testing.assert_allclose(r.x[10], unicycle_ref.simulate(spec.x0, 10)[-1], rtol=1e-9,
                               atol=1e-12)


def test_simulate_from_another_start_and_duration(unicycle, unicycle_c):
    r = unicycle_c.simulate([-2.0, 0.5, 0.1], duration=2.0)
    assert r.t.shape == (11,) and r.x[0].tolist() == [-2.0, 0.5, 0.1]
    assert r.reached is False and r.status.name == "OK"
    by_count = unicycle_c.simulate([-2.0, 0.5, 0.1], intervals=10)
    assert np.array_equal(by_count.x, r.x)


def test_simulate_reports_a_failure_in_its_status(unicycle):
    from generator.spec.reader import Safeguard
    import dataclasses
    plain = generator.design(dataclasses.replace(unicycle.spec, safeguard=Safeguard(mode="off"),
                                                 epsilon=1.0))
    r = generator.build(plain).simulate(intervals=200)
    assert (r.status.code, r.status.name) == (5, "STEP_LEFT_FREE_SPACE")
    assert r.status.message.startswith("left the free space in interval ")
    assert r.reached is False and len(r.t) < 201
    assert np.all(r.min_beta > 0)          # every sample kept is inside; the next step was not


@pytest.mark.parametrize("call,error", [
    (lambda c: c.simulate([0, 0, 0], 100), TypeError),            # the old (x0, intervals)
    (lambda c: c.simulate(duration=1.0, intervals=5), ValueError),
    (lambda c: c.simulate(duration=-1.0), ValueError),
    (lambda c: c.simulate(intervals=-1), ValueError),
    (lambda c: c.simulate([1.0, 2.0]), ValueError),
])
def test_simulate_refuses_bad_arguments(unicycle_c, call, error):
    with pytest.raises(error):
        call(unicycle_c)


def test_plot_is_a_figure_and_leaves_the_backend_alone(unicycle_c):
    backend = matplotlib.get_backend()
    r = unicycle_c.simulate(duration=4.0)
    fig = r.plot()
    assert isinstance(fig, Figure)
    assert fig.axes and fig.axes[0].get_lines()                 # the trajectory is drawn
    line, = [ln for ln in fig.axes[0].get_lines() if ln.get_label() == "x(t_j)"]
    assert len(line.get_xdata()) == len(r.t)
    assert matplotlib.get_backend() == backend
    named = r.plot(states=["x", "y"])
    assert named.axes[0].get_xlabel() == "x" and named.axes[0].get_ylabel() == "y"


def test_the_result_follows_the_result_protocol(unicycle_c):
    r = unicycle_c.simulate(duration=1.0)
    assert r.to_json()["status"] == "ok" and r.summary()[0].startswith("unicycle: 5 of 5 ")
    assert repr(r) == ("<Simulation of unicycle (c): 6 samples to t = 1, status OK, reached "
                       "False>")


# -- the README's worked example ---------------------------------------------------------------
def readme_example() -> str:
    text = (ROOT / "README.md").read_text()
    section = text.split("\n## Python API\n", 1)[1].split("\n## ", 1)[0]
    blocks = re.findall(r"```python\n(.*?)```", section, flags=re.S)
    assert len(blocks) == 1, "the Python API section has one python block"
    return blocks[0]


def test_the_readme_example_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(readme_example(), "README.md", "exec"), namespace)
    result = namespace["result"]
    assert isinstance(result, generator.Simulation) and result.reached
    assert (tmp_path / "unicycle.png").stat().st_size > 10_000


def test_held_at_the_target_is_reached():
    """The safe step holds (NO_SAFE_STEP) once no interval lowers P: at the target that is an
    arrival, as verify counts it, not an error."""
    d = generator.design(generator.load_spec(ROOT / "examples" / "chained_form.toml"))
    r = generator.build(d).simulate(duration=5 * d.spec.duration)
    assert r.status.name == "NO_SAFE_STEP" and r.status.code == 8
    assert np.linalg.norm(r.x[-1] - np.array(d.spec.target)) < 1e-9
    assert r.reached and r.outcome.kind == "reached"
    assert "holds" in r.outcome.message


def test_held_away_from_the_target_is_not_reached(unicycle):
    from generator.pipeline import outcome
    from generator.tools.simulate import Trajectory

    x = np.array([unicycle.spec.x0, [-1.9, -0.5, 0.0]])
    held = Trajectory("c", np.array([0.0, 0.2]), x, 0.5, 1, 200,
                      "no safe step at the floor: state held at t = 0.2", 0.0, code=8)
    assert outcome(unicycle, held).kind == "error" and not outcome(unicycle, held).reached
