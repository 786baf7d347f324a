"""End-to-end tests of the CLI's good paths: check and simulate, text, JSON and CSV."""
from __future__ import annotations

import csv
import json
import math

import pytest

import cli
from conftest import EXAMPLES, ROOT

RIGID = str(EXAMPLES / "rigid_body.toml")
DISC = str(EXAMPLES / "rolling_disc.toml")


def test_check_json_has_the_documented_keys(capsys):
    assert cli.main(["check", DISC, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    for key in ["name", "n", "m", "S1", "S2", "S3", "frequencies", "rank_ok",
                "min_singular_value", "alpha", "samples"]:
        assert key in report
    assert report["S1"] == [1, 2] and report["S2"] == [[1, 2]] and report["S3"] == [[1, 2, 2]]
    assert report["frequencies"] == {"S2": [1], "S3": [[3, 7]]}
    assert report["rank_ok"] is True
    # closed form: the disc's F^T F is block-diagonal with [[2, -1], [-1, 1]] on (f1, [[f1,f2],f2])
    # and 1 on f2 and [f1, f2], so sigma_min = sqrt((3 - sqrt 5)/2) = (sqrt 5 - 1)/2 everywhere
    assert math.isclose(report["min_singular_value"], (math.sqrt(5) - 1) / 2, rel_tol=1e-12)
    assert math.isclose(report["alpha"], 1 / report["min_singular_value"], rel_tol=1e-12)


def test_check_reports_the_assumption_1_violation_of_the_rigid_body(capsys):
    assert cli.main(["check", RIGID]) == 0
    out = capsys.readouterr().out
    assert "S3 = [[1, 2, 1]]" in out
    assert ("warning: Assumption 1 does not hold literally: in the S3 triple (1, 2, 1), the "
            "cosine on input 1 at K1 = 1 twice equals the product on input 1 at K4 = K2 - K1 = 2 "
            "(K1121 + K1121 = K4121: 1 + 1 = 2)") in out
    assert ("the product on input 1 at K3 = K1 + K2 = 4 minus the product on input 1 at "
            "K4 = K2 - K1 = 2 equals the product on input 1 at K4 = K2 - K1 = 2") in out
    # why it may matter, and that it does not here: docs/paper-notes.md#rigid-body
    assert ("can average to a motion along an unintended bracket; harmless here: the exact "
            "frequency check finds no unintended bracket term") in out
    assert "exact frequency check: ok" in out


def test_check_flags_the_resonance_of_the_paper_disc(capsys):
    assert cli.main(["check", DISC, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["resonance"]["ok"] is False
    (term,) = report["resonance"]["harmful"]
    assert term["kinds"] == "S2-S3-S3" and term["order"] == "7/6"
    # in words: which inputs, which frequencies, why (docs/paper-notes.md#rolling-disc)
    (warning,) = [w for w in report["warnings"] if w.startswith("harmful resonance")]
    assert warning.startswith(
        "harmful resonance: the S2 pair (1, 2) at K = 1 (cosine on input 1, sine on input 2) "
        "and the S3 triple (1, 2, 2) at (K1, K2) = (3, 7) (cosine on input 1 at 3, sine on "
        "input 2 at 7, their product on input 2 at 10 and 4) twice excite the unintended "
        "bracket [[f1, f2], f2] through the frequencies 1 + 3 = 4 (the sine on input 2 at 1, "
        "the cosine on input 1 at 3, the product on input 2 at 4), at order eps^(7/6)")
    assert "lowering the one-step accuracy to eps^(1/6)" in warning


def test_simulate_json_and_csv(tmp_path, capsys):
    out = tmp_path / "traj.csv"
    assert cli.main(["simulate", RIGID, "--duration", "5", "--json", "-o", str(out)]) == 0
    result = json.loads(capsys.readouterr().out)
    for key in ["backend", "final_x", "final_distance", "min_beta", "min_boundary_distance",
                "intervals", "wall_s"]:
        assert key in result
    assert result["intervals"] == 10
    rows = list(csv.DictReader(out.open()))
    assert list(rows[0]) == ["t", "x1", "x2", "x3", "distance", "P", "min_beta",
                             "boundary_distance"]
    assert len(rows) == 11
    assert [float(r["x3"]) for r in rows][0] == -3.0
    last = rows[-1]
    assert math.isclose(float(last["distance"]), result["final_distance"], rel_tol=1e-12)
    # min_beta covers every substep, so it cannot exceed min_j beta_j at the samples
    assert result["min_beta"] <= min(float(r["min_beta"]) for r in rows)


def test_simulate_x0_override_and_text_output(capsys):
    assert cli.main(["simulate", RIGID, "--duration", "1", "--x0", "0.1, 0, -pi"]) == 0
    out = capsys.readouterr().out
    assert "2 of 2 intervals" in out and "ok" in out


def test_the_three_backends_agree_over_short_runs(capsys):
    finals = {}
    for backend in ["c", "casadi", "reference"]:
        assert cli.main(["simulate", DISC, "--duration", "15", "--json",
                         "--backend", backend]) == 0
        result = json.loads(capsys.readouterr().out)
        assert result["backend"] == backend and result["intervals"] == 20
        finals[backend] = result["final_x"]
    for backend in ["casadi", "reference"]:
        assert max(abs(a - b) for a, b in zip(finals["c"], finals[backend])) < 1e-9, finals


def test_generate_writes_the_package_and_refuses_a_foreign_directory(tmp_path, capsys):
    out = tmp_path / "pkg"
    assert cli.main(["generate", RIGID, "-o", str(out), "--precision", "float"]) == 0
    assert (out / "rigid_body.h").read_text().count("typedef float rigid_body_real;") == 1
    foreign = tmp_path / "foreign"
    foreign.mkdir()
    (foreign / "notes.txt").write_text("mine")
    capsys.readouterr()
    assert cli.main(["generate", RIGID, "-o", str(foreign)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "--force" in err
    assert sorted(p.name for p in foreign.iterdir()) == ["notes.txt"]


def _refuse(name: str) -> None:
    raise ValueError(f"not strict JSON: {name}")


def test_a_nan_beta_along_the_run_stops_every_backend(tmp_path, capsys):
    """beta_4 = 1 + 1e-9 sqrt(x1 + 1) is NaN for x1 < -1: the run must stop there, in every
    backend, and never report a positive clearance for it."""
    text = (EXAMPLES / "rigid_body.toml").read_text().replace(
        '"(x1 + 2)**2 + x2**2 + x3**2 - 0.36",',
        '"(x1 + 2)**2 + x2**2 + x3**2 - 0.36",\n  "1 + 1e-9*sqrt(x1 + 1)",').replace(
        "substeps = 100", 'substeps = 100\nsafeguard = "off"')   # the plain step in every backend
    spec = tmp_path / "nanbeta.toml"
    spec.write_text(text)
    stopped = {}
    for backend in ["c", "casadi", "reference"]:
        assert cli.main(["simulate", str(spec), "--duration", "800", "--json",
                         "--backend", backend]) == 1
        result = json.loads(capsys.readouterr().out, parse_constant=_refuse)
        assert result["status"] != "ok"
        stopped[backend] = result["intervals"]
        if backend != "reference":                    # the reference raises a domain error
            assert result["min_beta"] is None, result               # strict JSON: null,
            assert result["non_finite"]["min_beta"] == "nan"        # and why
    assert len(set(stopped.values())) == 1, stopped   # the same interval everywhere


def test_regenerating_refuses_to_drop_a_file_the_user_added(tmp_path, capsys):
    out = tmp_path / "fw"
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 0
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 0       # our own output: replaced
    (out / "app.c").write_text("int main(void) { return 0; }\n")
    capsys.readouterr()
    assert cli.main(["generate", RIGID, "-o", str(out)]) == 2
    err = capsys.readouterr().err
    assert "app.c" in err and "--force" in err and len(err.strip().splitlines()) == 1
    assert cli.main(["generate", RIGID, "-o", str(out), "--force"]) == 0
    assert (out / "app.c").read_text().startswith("int main")       # nothing deleted


def test_a_negative_x0_is_a_value_not_an_option(tmp_path, capsys):
    out = tmp_path / "t.csv"
    assert cli.main(["simulate", RIGID, "--duration", "1", "--x0", "-0.3,0.2,-2", "-o",
                     str(out)]) == 0       # the paper's plain step would leave at once
    first = out.read_text().splitlines()[1].split(",")
    assert [float(v) for v in first[1:4]] == [-0.3, 0.2, -2.0]
    assert "expected one argument" not in capsys.readouterr().err


PLANTED = str(ROOT / "tests" / "data" / "planted.toml")


def test_verify_and_diagnose_take_the_overrides(capsys):
    """--eps/--duration on the planted double well give what editing the file gives
    (tests/test_run.py: eps 0.05, duration 100 ends at the spurious minimum (1, 1/4, 0))."""
    assert cli.main(["verify", PLANTED, "--eps", "0.05", "--duration", "100", "--json"]) == 1
    checks = json.loads(capsys.readouterr().out)["checks"]
    assert abs(checks["reaches"]["final_distance"] - 3.0923) < 1e-3
    assert checks["reaches"]["intervals"] == 2000 and checks["monotone"]["ok"]
    assert cli.main(["verify", PLANTED, "--eps", "0.05", "--duration", "100", "--gamma", "0.4",
                     "--x0", "-1.5,1,0", "--json"]) == 0       # from the target's well
    assert json.loads(capsys.readouterr().out)["ok"] is True
    assert cli.main(["diagnose", PLANTED, "--eps", "0.1", "--x0", "-1.5,1,0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["epsilon"] == 0.1 and out["flow"]["reaches_target"] is True


@pytest.mark.parametrize("argv, message", [
    (["--eps", "0"], "--eps: "), (["--eps", "1e9"], "--eps: "), (["--gamma", "-1"], "--gamma: "),
    (["--kappa", "3"], "--kappa: "),                  # the planted spec's potential is custom
    (["--eps", "0.5", "--duration", "0.1"], "--duration: "), (["--x0", "9,9,9"], "--x0: ")])
@pytest.mark.parametrize("command", ["run", "verify", "diagnose", "simulate"])
def test_a_bad_override_is_one_line_naming_the_option(tmp_path, capsys, command, argv, message):
    extra = ["-o", str(tmp_path / "out")] if command == "run" else []
    assert cli.main([command, PLANTED, *argv, *extra]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"nhoa-gen: error: {PLANTED}: {message}") and err.count("\n") == 1
    assert not (tmp_path / "out").exists()


def test_command_results_share_to_json_and_summary(rigid_body):
    """check's and simulate's results are library objects with the protocol of run's result."""
    import numpy as np

    import generator
    from generator.output import json_text
    from generator.pipeline import DesignReport, Simulation
    from generator.tools.simulate import simulate_compiled

    traj = simulate_compiled(rigid_body, generator.build(rigid_body),
                             np.array(rigid_body.spec.x0), 2)
    for result in (DesignReport(rigid_body), Simulation(rigid_body, traj, "c")):
        data = json.loads(json_text(result.to_json()))
        lines = result.summary()
        assert lines[0].startswith("rigid_body: ") and all(isinstance(t, str) for t in lines)
        assert data
    assert DesignReport(rigid_body).to_json()["S3"] == [[1, 2, 1]]       # the paper's S3
    assert Simulation(rigid_body, traj, "c").to_json()["intervals"] == 2


# -- progress and logging -------------------------------------------------------------------------
class _Terminal:
    """A stderr that says it is a terminal (so the CLI draws its progress bar)."""

    def __init__(self) -> None:
        import io
        self.buffer = io.StringIO()

    def isatty(self) -> bool:
        return True

    def write(self, text: str) -> int:
        return self.buffer.write(text)

    def flush(self) -> None:
        pass


def _sweep(monkeypatch, before: tuple[str, ...] = (), after: tuple[str, ...] = (),
           terminal: bool = True) -> tuple[int, str]:
    """A small sweep with options ``before`` and ``after`` the command; the exit code and what
    went to the fake terminal (empty with ``terminal=False``: stderr is then capsys')."""
    import sys
    err = _Terminal()
    if terminal:
        monkeypatch.setattr(sys, "stderr", err)
    code = cli.main([*before, "sweep", PLANTED, "--samples", "70", "--workers", "1",
                     "--duration", "5", *after])
    return code, err.buffer.getvalue()


def test_progress_bar_on_a_terminal_has_a_rate_and_the_time_left(monkeypatch, capsys):
    import re
    code, err = _sweep(monkeypatch)
    assert code in (0, 1)
    assert re.search(r"\| 70/70 \[\d\d:\d\d<\d\d:\d\d, [^\]]*trajectories", err), err
    assert "nhoa-gen:" not in err                  # no log lines by default (level WARNING)


def test_no_progress_bar_off_a_terminal_or_with_q(monkeypatch, capsys):
    _, err = _sweep(monkeypatch, after=("-q",))
    assert err == ""
    _, err = _sweep(monkeypatch, terminal=False)
    assert capsys.readouterr().err == "" and err == ""


def test_verbose_logs_the_stages_and_vv_the_details(monkeypatch, capsys):
    """-v: INFO lines of the sweep module's logger on stderr (before or after the command);
    -vv: DEBUG too; nothing of it without -v."""
    for where in ({"before": ("-v",)}, {"after": ("--verbose",)}):
        _sweep(monkeypatch, **where, terminal=False)
        err = capsys.readouterr().err.splitlines()
        assert "nhoa-gen: planted: drawing 70 starts in the free space (seed 0)" in err
        assert "nhoa-gen: planted: 70 trajectories (70 starts x 1 grid points) in 2 batches " \
               "of up to 64" in err
        assert not any("batches on 1 worker(s)" in line for line in err)
    _sweep(monkeypatch, before=("-vv",), terminal=False)
    err = capsys.readouterr().err
    assert "nhoa-gen: planted: 2 of 2 batches on 1 worker(s) (serial) in " in err
    assert "drawing 70 starts" in err
    import logging
    assert logging.getLogger("generator").handlers == []     # the CLI's handler is gone


def test_progress_bar_for_a_library_caller():
    """generator.tools.progress.bar: the callback the library's progress= takes; it closes at
    the total and starts a new bar when a new run begins."""
    import io
    from generator.tools import progress

    out = io.StringIO()
    bar = progress.bar("intervals", file=out)
    for done in (0, 5, 10):
        bar(done, 10)
    for done in (0, 3):
        bar(done, 3)
    text = out.getvalue()
    assert "10/10 [" in text and "3/3 [" in text and text.count("\n") == 2
    assert progress.close_all() == 0
    half = progress.bar("intervals", file=out)
    half(1, 4)
    assert progress.close_all() == 1 and progress.close_all() == 0
