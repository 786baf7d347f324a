"""verify on the paper's examples and on the three extra systems whose index sets and
frequencies nhoa-gen chooses itself."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

import cli
import generator
from conftest import EXAMPLES, ROOT
from generator.checks import verify as V


@pytest.mark.parametrize("name", ["kinematic_car", "chained_form", "nilpotent_235"])
def test_automatic_designs_pass_every_check(name):
    spec = generator.load_spec(EXAMPLES / f"{name}.toml")
    assert spec.given == frozenset()                    # nothing given: all chosen
    d = generator.design(spec)
    result = V.verify(d)
    assert result.ok, [(c.name, c.summary) for c in result.checks if not c.ok]
    order = next(c for c in result.checks if c.name == "order")
    assert order.details["slope"] >= V.ORDER_SLOPE


def test_verify_json_has_every_check(capsys):
    code = cli.main(["verify", str(EXAMPLES / "chained_form.toml"), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["ok"] is True
    assert set(out["checks"]) == {"rank", "frequencies", "order", "equivalence", "substeps",
                                  "monotone", "reaches"}
    assert all("ok" in c for c in out["checks"].values())
    assert "slope" in out["checks"]["order"]
    assert out["checks"]["equivalence"]["max_rel_err"] <= V.EQUIVALENCE_TOL


def test_the_paper_disc_resonates_and_K12_2_does_not(rolling_disc):
    freq = V.check_frequencies(rolling_disc)
    assert not freq.ok and "S2-S3-S3" in freq.summary and "7/6" in freq.summary
    fixed = generator.design(dataclasses.replace(rolling_disc.spec, K2=(2,)))
    assert V.check_frequencies(fixed).ok
    points = V._states(fixed, 48, 1)
    slope_fixed = V.check_order(fixed, points, 12).details["slope"]
    slope_paper = V.check_order(rolling_disc, points, 12).details["slope"]
    assert slope_fixed >= V.ORDER_SLOPE > slope_paper       # docs/paper-notes.md#rolling-disc


def test_the_rigid_body_leaves_the_free_space_at_the_papers_eps(rigid_body_plain):
    """The paper's plain controller (safeguard off); the safe step keeps it inside."""
    check = V.check_monotone(rigid_body_plain, generator.build(rigid_body_plain))
    assert not check.ok
    assert check.details["status"] == 5                     # STEP_LEFT_FREE_SPACE
    assert check.details["first_increase"] is None          # P fell until it left (Step 1 fails)
    assert check.details["min_beta"] <= 0


def test_the_safe_step_passes_the_monotone_check_on_the_rigid_body(rigid_body):
    check = V.check_monotone(rigid_body, generator.build(rigid_body))
    assert check.ok and check.details["status"] == 0 and check.details["min_beta"] > 0


def test_a_system_needing_a_fourth_order_bracket_is_refused(capsys):
    assert cli.main(["check", str(ROOT / "tests" / "data" / "chained_r5.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "brackets:" in err and "rank 4" in err


def test_a_sign_change_of_det_F_fails_the_rank_check(capsys):
    path = ROOT / "tests" / "data" / "detsign.toml"
    d = generator.design(generator.load_spec(path))
    assert d.rank.ok and d.rank.det_changes_sign        # no sample is singular ...
    assert any("det F(x) changes sign" in w for w in d.warnings)
    check = V.check_rank(d)                             # ... but F is singular on x1 + x2 = 0
    assert not check.ok and check.details["det_changes_sign"]
    assert abs(np.linalg.det(d.fmatrix([0.3, -0.3, 0.0]))) < 1e-12


def test_the_paper_examples_keep_the_sign_of_det_F(rigid_body, rolling_disc):
    assert not rigid_body.rank.det_changes_sign and not rolling_disc.rank.det_changes_sign


FULLY_ACTUATED = """
name = "plane"
[system]
states = ["x1", "x2"]
fields = [["1", "0"], ["0", "1"]]
[brackets]
S1 = [1, 2]
S2 = []
S3 = []
[navigation]
target = [0, 0]
workspace = "9 - x1**2 - x2**2"
obstacles = ["(x1 - 1)**2 + (x2 - 1)**2 - 0.09"]
kappa = 2
[control]
epsilon = 0.1
gamma = 0.5
substeps = 20
[simulation]
x0 = X0
duration = 50                  # long enough to reach the target (verify's "reaches")
"""


@pytest.mark.parametrize("x0", ["[-2, -1]", "[0, 0]"], ids=["x0", "x0_at_target"])
def test_an_exact_one_step_map_passes_the_order_check(tmp_path, x0):
    """x' = u (fully actuated): u = -gamma grad P(x0) held over the interval moves x by exactly
    -eps gamma grad P(x0), so (x(eps)-x0)/eps has round-off error only (1e-12..1e-10, growing
    like 1/eps): there is no slope to fit, and the check passes the states as exact."""
    path = tmp_path / "plane.toml"
    path.write_text(FULLY_ACTUATED.replace("X0", x0))
    d = generator.design(generator.load_spec(path))
    points = V._states(d, 48, 1)
    x = points[0]
    exact = x - 0.1 * d.gamma * d.grad_P(x)                   # the closed form of one interval
    step = generator.build(with_eps(d, 0.1)).step(x)
    assert np.linalg.norm(step - exact) <= 1e-12 * np.linalg.norm(x)
    check = V.check_order(d, points, 12)
    assert check.ok, check.summary
    assert check.details["exact_states"] == 12 and check.details["slope"] is None
    assert check.details["max_error"] <= V.ORDER_FLOOR
    assert "exact" in check.summary and "floor" in check.details["rule"]
    result = V.verify(d)
    assert result.ok, [(c.name, c.summary) for c in result.checks if not c.ok]
    json.loads(json.dumps(result.to_json(), allow_nan=False))


def test_a_state_above_the_floor_still_needs_the_slope(rolling_disc):
    """The floor does not excuse a real O(eps^(1/3)) remainder: the paper's disc still fails."""
    points = V._states(rolling_disc, 48, 1)
    check = V.check_order(rolling_disc, points, 12)
    assert not check.ok and check.details["exact_states"] == 0
    assert check.details["slope"] < V.ORDER_SLOPE


def with_eps(d, eps):
    from generator.symbolic.designer import with_runtime
    return with_runtime(d, epsilon=eps, substeps=max(400, d.substeps))


def _transpose(d):
    return generator.design(dataclasses.replace(d.spec, coefficients="transpose"))


def test_the_order_check_uses_the_transpose_rules_averaged_field(rigid_body):
    """With a = -gamma F^T grad P one interval moves x by eps F a = -eps gamma F F^T grad P
    (+ O(eps^(4/3))): the check passes against that field, and fed the inverse rule's
    -gamma grad P (the wrong averaged field for this rule) it fails."""
    d = _transpose(rigid_body)
    points = V._states(d, 48, 1)
    x = points[0]
    F, g = d.fmatrix(x), d.grad_P(x)
    assert np.linalg.norm(F @ F.T @ g - g) > 0.1 * np.linalg.norm(g)   # the fields differ here
    right = V.check_order(d, points, 12)
    assert right.ok and right.details["slope"] >= V.ORDER_SLOPE, right.summary
    assert "F F^T" in right.summary and right.details["field"] == "-gamma F F^T grad P"
    wrong = V.check_order(d, points, 12, averaged=lambda x: -d.gamma * d.grad_P(x))
    assert not wrong.ok and wrong.details["slope"] < V.ORDER_SLOPE


def test_the_averaged_field_of_each_rule_in_closed_form(rigid_body):
    """The rigid body: f1 = (1, 0, -x2^2), f2 = (0, 1, x1^2), F = (f1, f2, [[f1, f2], f1]) with
    [[f1, f2], f1] = (0, 0, -2) (the bracket convention of docs/paper-notes.md): the averaged
    fields written out by hand at one state."""
    x = np.array([0.3, -0.7, 1.1])
    F = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-x[1] ** 2, x[0] ** 2, -2.0]])
    g = rigid_body.grad_P(x)
    gamma = rigid_body.gamma
    assert np.allclose(V.averaged_field(rigid_body, x), -gamma * g)
    assert np.allclose(V.averaged_field(_transpose(rigid_body), x), -gamma * F @ F.T @ g)
