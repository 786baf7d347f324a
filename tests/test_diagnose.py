"""generator.checks.diagnose: critical points, the ideal gradient flow, the kappa scan, the control
effort against eq. est_u and the largest eps for which P decreases.

The planted spec (tests/data/planted.toml) has a custom potential whose critical points are known
in closed form; the paper's examples are checked against independent evaluations (the float
expression back end, finite differences, the compiled C run directly)."""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest

import generator
from generator.checks import diagnose as dg
from generator.spec import expressions

DATA = Path(__file__).resolve().parent / "data"
ROOT = DATA.parents[1]

# -- the planted potential, by hand ---------------------------------------------------------------
# P = (3 x1^4 + 4 x1^3 - 12 x1^2 + 32)/32 + (x2 - x1^2/4)^2 + x3^2/2, zeros of grad P at
# x3 = 0, x2 = x1^2/4, x1 in {-2, 0, 1}. At a critical point the Hessian is
# [[3/8 (3 x1^2 + 2 x1 - 2) + x1^2/2, -x1, 0], [-x1, 2, 0], [0, 0, 1]].


def planted_hessian(x1: float) -> np.ndarray:
    return np.array([[3 / 8 * (3 * x1 ** 2 + 2 * x1 - 2) + x1 ** 2 / 2, -x1, 0.0],
                     [-x1, 2.0, 0.0], [0.0, 0.0, 1.0]])


PLANTED = [  # (x, kind, P, is_target), sorted by P
    ((-2.0, 1.0, 0.0), "minimum", 0.0, True),
    ((1.0, 0.25, 0.0), "minimum", 27 / 32, False),
    ((0.0, 0.0, 0.0), "saddle", 1.0, False),
]


@pytest.fixture(scope="module")
def planted():
    return generator.design(generator.load_spec(DATA / "planted.toml"))


@pytest.fixture(scope="module")
def planted_diagnosis(planted):
    return dg.diagnose(planted, grid=(0.2, 0.1))


def fd_hessian(design, x, h: float = 1e-5) -> np.ndarray:
    """Central differences of design.grad_P (not the CasADi Hessian diagnose uses)."""
    x = np.asarray(x, float)
    cols = []
    for i in range(len(x)):
        e = np.zeros_like(x)
        e[i] = h
        cols.append((design.grad_P(x + e) - design.grad_P(x - e)) / (2 * h))
    H = np.array(cols).T
    return 0.5 * (H + H.T)


# -- planted: critical points ---------------------------------------------------------------------
def test_planted_critical_points_are_exactly_the_planted_ones(planted_diagnosis):
    cps = planted_diagnosis.critical_points
    assert len(cps) == len(PLANTED), [(c.x, c.kind) for c in cps]
    assert [c.P for c in cps] == sorted(c.P for c in cps)
    for cp, (x, kind, P, is_target) in zip(cps, PLANTED):
        assert np.allclose(cp.x, x, atol=1e-6, rtol=0), (cp.x, x)
        assert cp.kind == kind
        assert cp.P == pytest.approx(P, abs=1e-10)
        assert cp.is_target is is_target
        expected = np.linalg.eigvalsh(planted_hessian(x[0]))
        assert np.allclose(sorted(cp.eigenvalues), expected, atol=1e-6)


def test_classify():
    assert dg.classify([1.0, 2.0]) == "minimum"
    assert dg.classify([-1.0, -2.0]) == "maximum"
    assert dg.classify([-1.0, 2.0]) == "saddle"
    assert dg.classify([1e-9, 2.0]) == "degenerate"
    assert dg.classify([0.0, 0.0]) == "degenerate"


# -- planted: the ideal flow ----------------------------------------------------------------------
def test_planted_flow_into_the_spurious_minimum(planted):
    flow = dg.gradient_flow(planted, (2.5, 1.0, 0.5))
    assert flow.kind == "minimum" and not flow.reaches_target
    assert np.allclose(flow.end, PLANTED[1][0], atol=1e-6)
    assert flow.P == pytest.approx(27 / 32, abs=1e-10)
    assert flow.perturbed == [] and flow.status == "converged" and flow.time > 0


def test_planted_flow_from_the_other_side_reaches_the_target(planted):
    flow = dg.gradient_flow(planted, (-1.0, -1.0, 1.0))
    assert flow.reaches_target and flow.kind == "minimum"
    assert np.allclose(flow.end, PLANTED[0][0], atol=1e-6)


def test_planted_flow_on_the_stable_manifold_ends_at_the_saddle(planted):
    # x1 = 0 is invariant (dP/dx1 = 0 there exactly) and flows to the saddle at the origin
    flow = dg.gradient_flow(planted, (0.0, 1.5, -1.0))
    assert flow.kind == "saddle" and not flow.reaches_target
    assert np.allclose(flow.end, (0, 0, 0), atol=1e-6)
    assert len(flow.perturbed) == 6
    offsets = set()
    for p in flow.perturbed:
        offsets.add(p["offset"])
        assert np.linalg.norm(p["direction"]) == pytest.approx(1.0)
        # the sign of the x1 offset decides the side of the invariant plane, hence the basin
        side = PLANTED[0] if p["direction"][0] < 0 else PLANTED[1]
        assert p["kind"] == "minimum"
        assert np.allclose(p["end"], side[0], atol=1e-6), (p["direction"], p["end"])
        assert p["reaches_target"] is side[3]
    assert len(offsets) == 1 and 0 < offsets.pop() < 1e-4


def test_planted_diagnosis(planted_diagnosis, planted):
    d = planted_diagnosis
    assert d.kappa is None                       # a custom potential: no kappa scan
    assert d.flow.kind == "minimum" and not d.flow.reaches_target   # spec x0 is in x1 > 0
    assert np.allclose(d.flow.end, PLANTED[1][0], atol=1e-6)
    js = d.to_json()
    json.dumps(js)
    assert set(js) >= {"critical_points", "flow", "kappa", "effort", "eps"}
    assert set(js["critical_points"][0]) >= {"x", "kind", "P", "eigenvalues"}
    assert set(js["flow"]) >= {"reaches_target", "end", "kind"}
    text = "\n".join(d.summary())
    assert "spurious local minimum" in text and "saddle" in text and "not at the target" in text
    # the eps grid: each flag agrees with the status and the P sequence of a run made here
    for row in d.eps["grid"]:
        traj, _, done, status = _run(planted, row["epsilon"], row["intervals"])
        assert row["completed"] == done
        assert row["decreasing"] == (status == 0 and _increases(planted, traj) == 0)
    assert d.eps["largest"] == max([r["epsilon"] for r in d.eps["grid"] if r["decreasing"]],
                                   default=None)


# -- the rigid body of the paper ------------------------------------------------------------------
def test_rigid_body_critical_points(rigid_body):
    cps = dg.critical_points(rigid_body, samples=300)
    assert [c.P for c in cps] == sorted(c.P for c in cps)
    targets = [c for c in cps if c.is_target]
    assert len(targets) == 1 and targets[0].kind == "minimum" and targets[0].P == 0.0
    for c in cps:
        assert np.linalg.norm(rigid_body.grad_P(c.x)) < 1e-9
        assert rigid_body.min_beta(c.x) > 1e-3
        lam = np.linalg.eigvalsh(fd_hessian(rigid_body, c.x))
        assert np.allclose(sorted(c.eigenvalues), lam, atol=1e-5)
        assert dg.classify(lam) == c.kind
    # what we find: no spurious minimum, five saddles, all in the symmetry plane x2 = 0
    others = [c for c in cps if not c.is_target]
    assert [c.kind for c in others] == ["saddle"] * 5
    assert all(abs(c.x[1]) < 1e-8 for c in others)


def test_rigid_body_flow_from_x0_ends_at_the_saddle(rigid_body):
    flow = dg.gradient_flow(rigid_body)
    # x2 = 0 is invariant (P depends on x2 through x2^2 only) and x0 = (0, 0, -3) lies in it
    assert flow.kind == "saddle" and not flow.reaches_target
    assert flow.end[1] == 0.0
    assert flow.P == pytest.approx(0.58006, abs=1e-4)
    assert np.allclose(flow.end, (-1.6725, 0.0, -2.2346), atol=1e-3)
    assert np.linalg.norm(rigid_body.grad_P(flow.end)) < 1e-8
    lam, vec = np.linalg.eigh(fd_hessian(rigid_body, flow.end))
    assert np.sum(lam < 0) == 1 and abs(vec[1, 0]) > 0.99      # unstable along x2 only
    assert 100 < flow.time < 2000
    assert len(flow.perturbed) == 6
    assert all(p["reaches_target"] for p in flow.perturbed)
    # the controlled system (C, eps = 0.5) lingers at that saddle, as the README says
    traj, _, done, _ = generator.build(rigid_body).run(rigid_body.spec.x0, 1500)
    assert done == 1500
    P = np.array([rigid_body.potential(x) for x in traj[600:]])
    near = np.linalg.norm(traj[600:] - np.array(flow.end), axis=1)
    assert np.min(np.abs(P - flow.P)) < 1e-3 and np.min(near) < 0.05


def test_rolling_disc_flow_and_spurious_minima(rolling_disc):
    flow = dg.gradient_flow(rolling_disc)
    assert flow.kind == "minimum" and not flow.reaches_target
    assert flow.P == pytest.approx(0.8255, abs=1e-3)
    distance = np.linalg.norm(np.array(flow.end) - np.array(rolling_disc.spec.target))
    assert distance == pytest.approx(3.40, abs=0.01)            # README: stops about 3.4 away
    cps = dg.critical_points(rolling_disc, samples=200)
    minima = [c for c in cps if c.kind == "minimum" and not c.is_target]
    assert len(minima) >= 2
    assert any(np.allclose(c.x, flow.end, atol=1e-6) for c in minima)
    for c in cps:          # no boundary "corners" where two obstacle surfaces meet (P = 1)
        assert rolling_disc.min_beta(c.x) > 1e-3 and c.P < 1 - 1e-6
        assert np.linalg.norm(rolling_disc.grad_P(c.x)) < 1e-9


# -- kappa ----------------------------------------------------------------------------------------
def nav_numpy(spec, x, kappa: float) -> float:
    """Eq. p_nav evaluated with the float expression back end (no CasADi)."""
    env = dict(spec.parameters) | dict(zip(spec.states, map(float, x)))
    prod = 1.0
    for text in spec.betas:
        prod *= expressions.evaluate_float(expressions.parse(text), env)
    d2 = float(np.sum((np.asarray(x, float) - np.array(spec.target)) ** 2))
    return d2 / (d2 ** kappa + prod) ** (1.0 / kappa)


def test_kappa_scan_rigid_body(rigid_body):
    kappas = (1, 2, 3, 4, 6, 8)
    rows = dg.kappa_scan(rigid_body, kappas, samples=150)
    assert [r["kappa"] for r in rows] == list(kappas)
    spec, x0 = rigid_body.spec, np.array(rigid_body.spec.x0)
    h = 1e-4
    grads = []
    for r in rows:
        k = r["kappa"]
        assert r["target_found"]
        assert r["P_x0"] == pytest.approx(nav_numpy(spec, x0, k), rel=1e-12)
        g = [(nav_numpy(spec, x0 + h * e, k) - nav_numpy(spec, x0 - h * e, k)) / (2 * h)
             for e in np.eye(3)]
        grads.append(np.linalg.norm(g))
        assert r["grad_norm_x0"] == pytest.approx(grads[-1], rel=1e-4, abs=1e-12)
        assert r["spurious_minima"] == []
        assert len(r["saddles"]) >= 3
    P0 = [r["P_x0"] for r in rows]
    G0 = [r["grad_norm_x0"] for r in rows]
    # P(x0) rises toward 1 with kappa; |grad P(x0)| shrinks from kappa = 2 on, but not from 1 to 2
    assert all(a < b for a, b in zip(P0, P0[1:])) and P0[-1] < 1 and 1 - P0[-1] < 1e-9
    assert all(a > b for a, b in zip(G0[1:], G0[2:]))
    assert G0[0] < G0[1]
    k2 = rows[1]
    assert k2["flow_kind"] == "saddle" and k2["flow_P"] == pytest.approx(0.58006, abs=1e-4)
    assert rows[-1]["flat_fraction"] > rows[0]["flat_fraction"]


def test_with_kappa_keeps_automatically_chosen_sets():
    """chained_form leaves [brackets] out: the chosen sets and frequencies must survive a kappa
    change (they once were read back from the spec, whose sets are empty then)."""
    from generator.checks.reference import Reference, Settings

    d = generator.design(generator.load_spec(ROOT / "examples" / "chained_form.toml"))
    assert not d.spec.has_brackets
    d3 = dg.with_kappa(d, 3.0)
    x = np.array(d.spec.x0)
    assert d3.fmatrix(x).shape == (4, 4)
    spec3 = dataclasses.replace(d.spec, kappa=3.0)
    ref = Reference(dataclasses.replace(Settings.of(d), spec=spec3))
    np.testing.assert_allclose(d3.coefficients(x), ref.coefficients(x), rtol=1e-10, atol=1e-14)
    assert d3.potential(x) == pytest.approx(nav_numpy(spec3, x, 3.0), rel=1e-12)


def test_kappa_scan_refuses_a_custom_potential(planted):
    with pytest.raises(ValueError):
        dg.kappa_scan(planted)


# -- control effort against eq. est_u -------------------------------------------------------------
def est_u_first_line(design, a) -> float:
    """First line of est_u: sum |a_i| + 4 sum sqrt(pi K |a_ij| / eps)
    + 6 cbrt(2 pi^2 / eps^2) sum cbrt(|K2^2 - K1^2| |a_l|)."""
    eps, col, total, c = design.epsilon, 0, 0.0, design.columns
    for _ in c.S1:
        total += abs(a[col])
        col += 1
    for K in c.K2:
        total += 4 * math.sqrt(math.pi * K * abs(a[col]) / eps)
        col += 1
    for K1, K2 in c.K3:
        total += 6 * (2 * math.pi ** 2 / eps ** 2) ** (1 / 3) * (abs(K2 ** 2 - K1 ** 2)
                                                                 * abs(a[col])) ** (1 / 3)
        col += 1
    return total


@pytest.mark.parametrize("example", ["rigid_body", "rolling_disc"])
def test_control_effort_within_est_u(example, request):
    design = request.getfixturevalue(example)
    traj = generator.build(design).simulate(design.spec.x0, intervals=200).x[::10]
    T = 128
    effort = dg.control_effort(design, traj, tau_points=T)
    taus = np.arange(T) * design.epsilon / T
    U = []
    for x in traj:
        a = design.coefficients(x)
        u = np.array([design.control(t, a) for t in taus])
        U.append(np.abs(u).sum(axis=1).max())
        assert U[-1] <= est_u_first_line(design, a) * (1 + 1e-12)   # est_u at x's own state
    assert effort["bound_holds"] and effort["max_ratio_to_bound"] <= 1
    assert effort["max_sum_abs_u"] == pytest.approx(max(U), rel=1e-9)
    a0 = design.coefficients(design.spec.x0)
    assert effort["bound_x0"] == pytest.approx(est_u_first_line(design, a0), rel=1e-12)
    # a lower bound: the tau-average of u_k is its S1 coefficient, so max |u_k| >= |a_k|
    assert effort["max_abs_u"] >= max(abs(a0[0]), abs(a0[1])) > 0
    K = max([*design.columns.K2, *(k for pair in design.columns.K3 for k in pair)])
    assert effort["max_frequency_rad_s"] == pytest.approx(2 * math.pi * K / design.epsilon)


# -- eps ------------------------------------------------------------------------------------------
def _run(design, eps, intervals):
    """The paper's plain controller at eps (the eps grid's; the safe step would never let P
    rise)."""
    from generator.spec.reader import Safeguard
    d = generator.design(dataclasses.replace(design.spec, epsilon=eps,
                                             safeguard=Safeguard(mode="off")))
    return generator.build(d).run(design.spec.x0, intervals)


def _increases(design, traj) -> int:
    P = np.array([design.potential(x) for x in traj])
    dP = np.diff(P)
    return int(np.sum(dP > 1e-13 * np.maximum(np.abs(P[:-1]), np.abs(P[1:]))))


def test_largest_decreasing_eps_consistent_with_the_runs(rigid_body):
    """The rigid body's spec has the safe step on; the grid runs the plain controller, whose P
    rises at eps 0.5 (it leaves the free space in interval 2333) but not at 0.125."""
    grid, duration = (0.5, 0.125), 1200.0
    result = dg.largest_decreasing_eps(rigid_body, grid, duration=duration, max_intervals=10_000)
    rows = result["grid"]
    assert [r["epsilon"] for r in rows] == sorted(grid, reverse=True)
    for r in rows:
        wanted = round(duration / r["epsilon"])
        assert r["intervals"] == min(wanted, 10_000) and r["capped"] == (wanted > 10_000)
        traj, _, done, status = _run(rigid_body, r["epsilon"], r["intervals"])
        assert r["completed"] == done and (r["status"] == "ok") == (status == 0)
        assert r["increases"] == _increases(rigid_body, traj)
        assert r["decreasing"] == (status == 0 and r["increases"] == 0)
        assert r["P_end"] == pytest.approx(rigid_body.potential(traj[-1]), rel=1e-12)
    assert result["largest"] == max([r["epsilon"] for r in rows if r["decreasing"]], default=None)
    assert [r["decreasing"] for r in rows] == [False, True], rows
    capped = dg.largest_decreasing_eps(rigid_body, (0.5,), duration=duration, max_intervals=300)
    assert capped["grid"][0]["intervals"] == 300 and capped["grid"][0]["capped"]


def test_decrease_flags():
    flags = dg.decrease_flags(np.array([1.0, 0.5, 0.5 + 1e-17, 0.6, 0.2]))
    assert flags["increases"] == 1 and flags["first_increase"] == 2
    assert flags["raw_increases"] == 1           # 0.5 + 1e-17 == 0.5 in double
    assert flags["max_increase"] == pytest.approx(0.1)


def test_default_eps_grid_searches_both_ways_from_the_spec(planted):
    """At eps 0.05 (planted's spec: 0.2) the default grid goes up to 16 x and down to 1/16 x;
    0.1 keeps P decreasing while 0.2 leaves the free space (each row checked by a run made
    here), so the largest is 0.1, above the spec's eps: a grid going only down would say 0.05."""
    d = generator.design(dataclasses.replace(planted.spec, epsilon=0.05))
    result = dg.largest_decreasing_eps(d)
    rows = result["grid"]
    assert [r["epsilon"] for r in rows] == [0.05 * 2.0 ** k for k in range(4, -5, -1)]
    for r in rows[:4]:                      # 0.8 .. 0.1: the runs above the spec's eps
        traj, _, done, status = _run(d, r["epsilon"], r["intervals"])
        assert r["completed"] == done
        assert r["decreasing"] == (status == 0 and _increases(d, traj) == 0)
    assert [r["decreasing"] for r in rows[:5]] == [False, False, False, True, True]
    assert result["largest"] == 0.1


def _planted_flow(x, t):
    """x' = -gamma grad P of planted.toml by hand (gamma = 0.2)."""
    x1, x2, x3 = x
    g = (3 / 8 * x1 * (x1 - 1) * (x1 + 2) - x1 * (x2 - x1 ** 2 / 4), 2 * (x2 - x1 ** 2 / 4), x3)
    return [-0.2 * v for v in g]


def test_flow_time_to_target_and_a_too_short_duration(planted, planted_diagnosis):
    """The ideal flow's first time within 1 % of the box diagonal of the target, against
    scipy's solve_ivp on the gradient written out by hand (an event at that distance); a
    duration below it is flagged in words, one above it is not."""
    from scipy.integrate import solve_ivp
    from generator.tools.sweep import default_tolerance

    start, target = np.array([-1.0, -1.0, 1.0]), np.array([-2.0, 1.0, 0.0])
    tol = default_tolerance(planted)

    def near(t, x):
        return float(np.linalg.norm(x - target)) - tol
    near.terminal = True
    sol = solve_ivp(lambda t, x: _planted_flow(x, t), (0, 1e4), start, events=near,
                    rtol=1e-11, atol=1e-13)
    expected = float(sol.t_events[0][0])
    flow = dg.gradient_flow(planted, start)
    assert flow.reaches_target
    assert flow.time_to_target == pytest.approx(expected, rel=1e-4)
    assert flow.to_json()["time_to_target"] == flow.time_to_target
    short = dataclasses.replace(planted_diagnosis, flow=flow, duration=0.5 * expected)
    long = dataclasses.replace(planted_diagnosis, flow=flow, duration=2 * expected)
    assert short.duration_too_short and not long.duration_too_short
    line = [s for s in short.summary() if "duration" in s]
    assert len(line) == 1 and "too short" in line[0] and f"{0.5 * expected:g}" in line[0]
    assert f"{flow.time_to_target:.4g}" in line[0] and "--duration" in line[0]
    assert not any("too short" in s for s in long.summary())
    assert short.to_json()["duration"] == {"value": 0.5 * expected,
                                           "flow_time_to_target": flow.time_to_target,
                                           "too_short": True}
    assert any("too short" in s for s in short.headlines())    # run's summary shows it too


def test_critical_points_outside_the_bounds_are_listed_apart(tmp_path):
    """planted.toml with x0 = (0.5, 0, 0.3) and navigation.bounds x1 <= 0.6: the flow from x0
    runs out of the box to the spurious minimum at (1, 1/4, 0). It is not listed among the
    critical points (nor escaped from) but apart, marked outside; the saddle at the origin,
    inside, stays listed."""
    text = (DATA / "planted.toml").read_text()
    text = text.replace("x0 = [1.5, -0.5, 0.5]", "x0 = [0.5, 0.0, 0.3]").replace(
        "\n[control]", "bounds = [[-3, 0.6], [-3, 3], [-3, 3]]\n\n[control]")
    (tmp_path / "pb.toml").write_text(text)
    d = generator.design(generator.load_spec(tmp_path / "pb.toml"))
    diagnosis = dg.diagnose(d, grid=(0.2,), trials=0)
    inside = [(c.kind, c.x) for c in diagnosis.critical_points]
    assert all(c.x[0] <= 0.6 for c in diagnosis.critical_points), inside
    assert [k for k, _ in inside] == ["minimum", "saddle"]           # the target, the origin
    assert np.allclose(inside[1][1], (0, 0, 0), atol=1e-6)
    [out] = diagnosis.outside_bounds
    assert out.kind == "minimum" and np.allclose(out.x, (1, 0.25, 0), atol=1e-6)
    assert diagnosis.escapes == []
    lines = diagnosis.summary()
    assert lines[0].startswith("2 critical point(s)")
    assert any(s.startswith("outside navigation.bounds") and "[1, 0.25, 0]" in s for s in lines)
    assert any("ends at a minimum at [1, 0.25, 0] (outside navigation.bounds)" in s
               for s in lines)
    assert diagnosis.to_json()["outside_bounds"][0]["kind"] == "minimum"
    assert dg.outside_bounds(d, (0.7, 0, 0)) and not dg.outside_bounds(d, (0.6, 0, 0))
