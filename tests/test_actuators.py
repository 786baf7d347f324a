"""What the safeguarded run demands of the actuators (issue 14): the smallest eps used, the
highest control frequency, the largest |u_i|, the floor and the safe-step counts, checked
against the sympy reference: its safe-step rule replayed from the same start, its control law
at the RK4 stage times, and the harmonics of its controls (FFT)."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

import cli
import generator
from conftest import EXAMPLES
from generator import pipeline
from generator.checks.reference import Reference, SafeState, safe_step
from generator.tools.simulate import simulate_safe

NEAR = 4000          # the rigid body's safe run from x0 shortens eps to 1/32 about here


@pytest.fixture(scope="module")
def window(rigid_body):
    """A short safe run from a state of the rigid body's run from x0 where eps shrinks."""
    c = generator.build(rigid_body)
    x, level, streak = np.array(rigid_body.spec.x0, float), 0, 0
    for _ in range(NEAR):
        x, level, streak, status, _ = c.safe_step(x, level, streak)
        assert status == 0
    return simulate_safe(rigid_body, c, x, 4.0)


def harmonics(ref: Reference, x: np.ndarray, eps: float) -> int:
    """The highest harmonic of 1/eps in the reference's controls over one interval (FFT)."""
    taus = np.arange(512) * (eps / 512)
    u = ref.controls(taus, ref.coefficients(x), eps)
    spectrum = np.abs(np.fft.rfft(u, axis=0)).max(axis=1)
    return int(np.nonzero(spectrum > 1e-9 * spectrum.max())[0].max())


def test_the_figures_match_the_reference(rigid_body, window):
    ref = Reference(rigid_body)
    guard = rigid_body.spec.safeguard
    lam_max = rigid_body.epsilon * rigid_body.gamma
    state, x = SafeState(lam_max), window.x[0]
    eps, peaks, predictions, kinds = [], [], 0, []
    for j in range(window.intervals):
        r = safe_step(ref, x, state, guard)
        assert r.decision in ("accepted", "descent")
        assert np.allclose(r.x, window.x[j + 1], rtol=1e-9, atol=1e-12)
        rule = "s1" if r.decision == "descent" else "inverse"
        a = ref.coefficients(x, r.gamma, rule)
        peaks.append(float(np.max(np.abs(ref.controls(ref.stage_times(r.epsilon), a,
                                                      r.epsilon)))))
        eps.append(r.epsilon)
        kinds.append(r.decision)
        predictions += r.attempts
        x, state = window.x[j + 1], r.state
    oscillating = [e for e, k in zip(eps, kinds) if k == "accepted"]
    assert min(eps) < rigid_body.epsilon / 4            # the window does shrink eps
    k_top = harmonics(ref, window.x[0], rigid_body.epsilon)
    assert k_top == 4                                   # cos(1 w t) sin(3 w t): harmonic 1 + 3

    act = pipeline.actuators(rigid_body, window)
    assert act is not None
    assert act.min_epsilon == min(eps)
    assert math.isclose(act.max_frequency, k_top / min(oscillating), rel_tol=1e-12)
    assert math.isclose(act.max_angular_frequency, 2 * math.pi * k_top / min(oscillating),
                        rel_tol=1e-12)
    assert math.isclose(act.max_abs_u, max(peaks), rel_tol=1e-9)
    assert act.floor == guard.floor
    assert act.floor_lambda == 0.5 * 0.5 * 2.0 ** -10
    assert act.steps == window.intervals
    assert act.oscillating == kinds.count("accepted") and act.descents == kinds.count("descent")
    assert act.predictions == predictions and act.held == 0
    assert act.predictions > act.steps                   # shortening took retries here


def test_a_plain_run_has_no_safe_step_figures(rigid_body_plain):
    from generator.tools.simulate import simulate_compiled

    plain = simulate_compiled(rigid_body_plain, generator.build(rigid_body_plain),
                              rigid_body_plain.spec.x0, 10)
    assert pipeline.actuators(rigid_body_plain, plain) is None


def test_run_shows_the_figures_in_every_output(tmp_path, capsys):
    out = tmp_path / "out"
    code = cli.main(["run", str(EXAMPLES / "rigid_body.toml"), "-o", str(out)])
    text = capsys.readouterr().out
    assert code == 0, text
    act = json.loads((out / "run.json").read_text())["result"]["actuators"]
    for key in ("min_epsilon", "max_frequency", "max_angular_frequency", "max_abs_u", "floor",
                "floor_lambda", "steps", "oscillating", "descents", "held", "predictions"):
        assert key in act
    assert act["max_frequency"] == 4 / act["min_epsilon"]          # harmonic 4 (see above)
    assert act["min_epsilon"] < 0.5 and act["floor_lambda"] == 0.25 / 1024
    assert act["oscillating"] + act["descents"] == act["steps"] <= act["predictions"]
    assert f"{act['max_frequency']:.4g}" in text and f"{act['max_abs_u']:.4g}" in text
    report = (out / "report.md").read_text()
    assert "## Actuators" in report and f"{act['max_abs_u']:.4g}" in report
    # a safe run counts safe steps, not the plain controller's intervals (was "9496 of 4000")
    assert f"after {act['steps']} safe steps (t = " in report and " of 4000 intervals" not in \
        report.split("## Actuators")[0].split("plain controller")[0]
    assert f"{act['max_frequency']:.4g}" in (out / "report.html").read_text()


def test_a_held_last_call_counts_as_held_not_applied(rigid_body, window):
    """A run that ends held at the floor: its last call's eps (the floor's) is not an interval
    applied, its predictions are counted; S1 descents have no oscillation (no frequency)."""
    import dataclasses

    steps = {"kind": np.array([0, 1, 2]), "epsilon": np.array([0.25, 0.125, 0.5 / 1024]),
             "gamma": np.full(3, 0.5), "attempts": np.array([2, 7, 22]),
             "substeps": np.array([200, 700, 2200]), "max_control": np.array([3.0, 0.5, 1.0]),
             "applied": np.array([True, True, False])}
    held = dataclasses.replace(window, steps=steps)
    act = pipeline.actuators(rigid_body, held)
    assert (act.steps, act.oscillating, act.descents, act.held) == (2, 1, 1, 1)
    assert act.predictions == 31 and act.min_epsilon == 0.125 and act.max_abs_u == 3.0
    assert act.max_frequency == 4 / 0.25                   # the descent does not oscillate
