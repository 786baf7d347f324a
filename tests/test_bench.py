"""``nhoa-gen bench`` in its short smoke mode: the report's keys, and that the five backends
simulate the same thing (each final state agrees with ours). No timing thresholds: wall times
are not tested. Also the generated table of the integrator's sines and cosines."""
from __future__ import annotations

import json
import re
import shutil

import mpmath
import numpy as np
import pytest

import cli
from conftest import EXAMPLES
from generator.tools import bench
from generator.codegen import package as codegen

INTERVALS = 3


@pytest.fixture(scope="module")
def result(rigid_body):
    """``bench.bench`` on the rigid body, 3 intervals, 1 repeat: a :class:`BenchResult`."""
    return bench.bench(rigid_body, intervals=INTERVALS, repeats=1)


@pytest.fixture(scope="module")
def report(result):
    """What ``nhoa-gen bench ... --json`` prints: the result's ``to_json()``, strict JSON."""
    from generator.output import json_text
    return (0 if result.agree else 1), json.loads(json_text(result.to_json()))


def test_bench_json_has_the_documented_keys(report):
    code, r = report
    assert code == 0, r
    assert {"intervals", "substeps", "results", "ops_per_substep",
            "instructions_per_substep"} <= set(r)
    assert r["intervals"] == INTERVALS and r["substeps"] == 100
    assert set(r["results"]) == {"ours", "casadi_vm", "casadi_codegen", "reference", "scipy"}
    for name, entry in r["results"].items():
        assert {"wall_s", "ns_per_substep", "ratio_to_ours"} <= set(entry), name
        if entry["wall_s"] is None:                      # scipy not installed
            assert name == "scipy" and entry["status"].startswith("skipped"), entry
            continue
        assert entry["wall_s"] > 0 and entry["ns_per_substep"] > 0, (name, entry)
        assert entry["ns_per_substep"] == pytest.approx(
            entry["wall_s"] / (INTERVALS * 100) * 1e9)
        assert entry["ratio_to_ours"] == pytest.approx(
            entry["wall_s"] / r["results"]["ours"]["wall_s"])
    assert r["results"]["ours"]["ratio_to_ours"] == 1.0
    assert r["ops_per_substep"] > 0
    if shutil.which("valgrind"):
        assert r["instructions_per_substep"] > r["ops_per_substep"] / 2
        assert r["results"]["casadi_codegen"]["instructions_per_substep"] > 0
    else:
        assert r["instructions_per_substep"] is None
    assert "noisy" in r["warning"] and "ratios" in r["warning"]
    assert r["source_bytes"]["ours"] > 0 and r["source_bytes"]["casadi_codegen"] > 0


def test_every_backend_ends_where_ours_does(report):
    """Like with like: the same intervals, the same final state (round-off for the CasADi
    versions and the reference, RK4's truncation error against scipy's RK45 at rtol 1e-8)."""
    _, r = report
    ours = np.array(r["results"]["ours"]["final_x"])
    assert r["results"]["ours"]["intervals"] == INTERVALS
    for name, tol in (("casadi_vm", 1e-12), ("casadi_codegen", 1e-12), ("reference", 1e-12),
                      ("scipy", 1e-5)):
        entry = r["results"][name]
        if entry["wall_s"] is None:
            continue
        x = np.array(entry["final_x"])
        err = float(np.linalg.norm(x - ours) / np.linalg.norm(ours))
        assert entry["intervals"] == INTERVALS and entry["status"] == "ok", (name, entry)
        assert err <= tol, (name, err)
        assert entry["agrees"] and entry["rel_diff_to_ours"] == pytest.approx(err, abs=1e-15)
    assert r["agree"]


def test_text_output_warns_about_noise(result):
    text = "\n".join(result.summary())
    for name in ("ours", "casadi_vm", "casadi_codegen", "reference", "scipy"):
        assert name in text
    assert "ratio_to_ours" in text and "noisy" in text


@pytest.mark.parametrize("as_json", [True, False])
def test_cli_prints_the_result_and_exits_1_when_a_backend_differs(result, monkeypatch, capsys,
                                                                   as_json):
    """The CLI shows the library's result (``to_json()`` with --json, else ``summary()``); a
    backend ending 1 % away from ours (beyond every tolerance) makes ``agree`` false: exit 1."""
    import dataclasses

    far = dataclasses.replace(result.results["casadi_vm"],
                              final_x=[1.01 * v for v in result.results["ours"].final_x])
    differs = dataclasses.replace(result, results=result.results | {"casadi_vm": far})
    for shown, code in ((result, 0), (differs, 1)):
        monkeypatch.setattr(bench, "bench", lambda *a, **k: shown)
        args = ["bench", str(EXAMPLES / "rigid_body.toml")] + (["--json"] if as_json else [])
        assert cli.main(args) == code
        out = capsys.readouterr().out
        if as_json:
            got = json.loads(out)
            assert got["agree"] is (code == 0) and got["results"]["casadi_vm"]["agrees"] is (
                code == 0)
            assert set(got) == set(result.to_json())
        else:
            assert out.splitlines() == shown.summary()
            assert ("DIFFERS" in out) is (code == 1)


def test_bad_intervals_exit_2(capsys):
    assert cli.main(["bench", str(EXAMPLES / "rigid_body.toml"), "--intervals", "0"]) == 2
    assert "--intervals" in capsys.readouterr().err


def test_the_c_timing_driver(rigid_body):
    times = bench.time_package(rigid_body, calls=20, intervals=2, rounds=1)
    assert all(times[k] > 0 for k in ("coefficients_ns", "step_ns", "substep_ns"))
    assert times["coefficients_status"] == times["step_status"] == 0
    assert times["simulate_status"] == 0 and times["completed"] == 2


# -- the integrator's table ------------------------------------------------------------------
def table_values(source: str, name: str) -> list[str]:
    body = re.search(rf"static const real {name}\[PHASES\] = \{{(.*?)\}};", source, re.S)
    assert body, name
    return [v.strip() for v in body.group(1).split(",")]


@pytest.mark.parametrize("precision", ["double", "float"])
def test_phase_table_is_correctly_rounded(rigid_body, precision):
    """cos(2 pi j / (2 SUBSTEPS)) correctly rounded to double (mpmath at 40 digits), and for
    float the double value rounded to float32; sin is read a quarter period earlier."""
    files = codegen.render(rigid_body, precision)
    sim = files["rigid_body_sim.c"]
    values = table_values(sim, "phase_cos")
    phases = 2 * rigid_body.substeps
    assert len(values) == phases
    for j, text in enumerate(values):
        with mpmath.workdps(40):
            exact = mpmath.cospi(mpmath.mpf(2 * j) / phases)
        expected = float(exact)
        if precision == "float":
            assert text.endswith("f"), text
            assert np.float32(text[:-1]) == np.float32(expected), (j, text)
        else:
            assert float(text) == expected, (j, text)
    assert "phase_sin" not in sim                      # 2 SUBSTEPS = 200 is a multiple of 4
    assert "(3 * s + PHASES - 50) % PHASES" in sim      # sin(3 w tau): a quarter period earlier


def test_odd_substeps_get_a_sine_table(rigid_body):
    import dataclasses

    odd = dataclasses.replace(rigid_body, substeps=7)
    sim = codegen.render(odd)["rigid_body_sim.c"]
    sines = [float(v) for v in table_values(sim, "phase_sin")]
    assert len(sines) == 14
    assert np.allclose(sines, np.sin(2 * np.pi * np.arange(14) / 14), rtol=0, atol=1e-15)
    assert "phase_sin[(3 * s) % PHASES]" in sim


def test_scaling_script_smoke(tmp_path):
    """``benchmarks/scaling.py --quick``: two sizes per family, the tables and the plot."""
    import importlib.util

    from conftest import ROOT

    spec = importlib.util.spec_from_file_location("scaling", ROOT / "benchmarks" / "scaling.py")
    scaling = importlib.util.module_from_spec(spec)
    assert spec.loader is not None
    spec.loader.exec_module(scaling)
    assert scaling.main(["--quick", "-o", str(tmp_path)]) == 0
    data = json.loads((tmp_path / "scaling.json").read_text())
    assert set(data["results"]) == {"obstacles", "substeps", "copies", "brockett"}
    for rows in data["results"].values():
        assert len(rows) == 2
        for r in rows:
            assert r["generation_s"] <= 10 and r["source_bytes"] > 0
            assert r["coefficients_status"] == 0 and r["step_status"] == 0, r
    assert "Fitted exponents" in (tmp_path / "scaling.md").read_text()
    assert (tmp_path / "scaling.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_lane_row_times_the_lanes_against_the_scalar_batch(result, report):
    """The lanes row: LANES copies of x0, the same outcomes as the scalar batch bit for bit."""
    _, r = report
    lane = r["lanes"]
    assert lane["lanes"] == 8 and lane["bit_for_bit"] is True
    assert lane["wall_s"] > 0 and lane["batch_wall_s"] > 0
    assert lane["ratio_to_batch"] == pytest.approx(lane["batch_wall_s"] / lane["wall_s"])
    assert "trajectories per second of the scalar batch (bit for bit)" in "\n".join(
        result.summary())


def test_lanes_that_differ_from_the_batch_fail_the_bench(result, monkeypatch, capsys):
    """Lanes whose outcomes are not the scalar batch's make ``agree`` false (exit 1), as a
    backend ending elsewhere does; a lane row without a ratio still prints."""
    import dataclasses

    lane = result.lanes
    assert lane is not None
    broken = dataclasses.replace(lane, extra=lane.extra | {"bit_for_bit": False,
                                                           "agrees": False})
    differs = dataclasses.replace(result, lanes=broken)
    assert result.agree and not differs.agree
    monkeypatch.setattr(bench, "bench", lambda *a, **k: differs)
    assert cli.main(["bench", str(EXAMPLES / "rigid_body.toml")]) == 1
    assert "OUTCOMES DIFFER" in capsys.readouterr().out
    untimed = dataclasses.replace(result, lanes=dataclasses.replace(
        lane, extra=lane.extra | {"ratio_to_batch": None}))
    assert any(line.lstrip().startswith("lanes") for line in untimed.summary())
