"""Monte Carlo sweeps: the generated C's batch entry point, the sampler, the backends, the CLI."""
from __future__ import annotations

import csv
import dataclasses
import json
import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import cli
import generator
from generator.runtime import bindings
from generator.tools import sweep
from generator.checks.reference import Reference, Settings

from conftest import ROOT, plain

PLANTED = ROOT / "tests" / "data" / "planted.toml"
SPURIOUS = np.array([1.0, 0.25, 0.0])          # planted.toml's closed-form spurious minimum


@pytest.fixture(scope="module")
def planted():
    return generator.design(generator.load_spec(PLANTED))


@pytest.fixture(scope="module")
def planted_c(planted):
    return generator.build(planted)


@pytest.fixture(scope="module")
def planted_serial(planted):
    """The reference run of the backend tests: 200 starts, seed 7, in this process."""
    return sweep.run(planted, 200, seed=7, workers=1)


def _same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# -- the batch entry point ------------------------------------------------------------------------
@pytest.mark.parametrize("example, precision", [("rigid_body", "double"),
                                               ("rolling_disc", "double"), ("rigid_body", "float")])
def test_batch_equals_simulate_bitwise(example, precision, request):
    d = request.getfixturevalue(example + "_plain")      # simulate is the plain step's
    ctl = generator.build(d, precision)
    starts = sweep.sample_starts(d, 24, seed=3)
    out = ctl.simulate_batch(starts, 150, tolerance=0.1)
    for i, x0 in enumerate(starts):
        traj, clearance, completed, status = ctl.run(x0, 150)
        assert out["status"][i] == status
        assert out["completed"][i] == completed
        assert _same_bits(out["x"][i], traj[-1].astype(ctl.dtype))
        assert _same_bits(out["min_clearance"][i:i + 1], np.array([clearance], ctl.dtype))


@pytest.mark.parametrize("settings", [{}, {"coefficients": "transpose", "u_max": 30.0},
                                      {"safeguard": "gain", "floor": 4}])
def test_safeguarded_batch_equals_a_loop_of_safe_steps(rigid_body, settings):
    """With the safe step, each outcome is bit for bit a loop of <name>_safe_step from the zero
    state until the time reaches intervals * eps: time, attempts, substeps, smallest eps, the
    first time within the tolerance and the status (OK or NO_SAFE_STEP)."""
    d = rigid_body
    spec = dataclasses.replace(d.spec, coefficients=settings.get("coefficients", "inverse"),
                               safeguard=dataclasses.replace(
                                   d.spec.safeguard, mode=settings.get("safeguard", "eps"),
                                   u_max=settings.get("u_max", math.inf),
                                   floor=settings.get("floor", 10)))
    d = generator.design(spec)
    ctl = generator.build(d)
    starts = sweep.sample_starts(d, 12, seed=4)
    intervals, tol = 40, 0.5
    out = ctl.simulate_batch(starts, intervals, tolerance=tol)
    for i, x in enumerate(starts):
        level = streak = attempts = substeps = 0
        t, elapsed, t_within, smallest, status, done = 0.0, 0.0, -1.0, d.epsilon, 0, 0
        if np.linalg.norm(x - np.array(d.spec.target)) < tol:
            t_within = 0.0
        while elapsed < intervals:                               # time in intervals of eps
            x, level, streak, status, report = ctl.safe_step(x, level, streak)
            attempts, substeps = attempts + report["attempts"], substeps + report["substeps"]
            if status != 0:
                break
            done, elapsed = done + 1, elapsed + report["epsilon"] / d.epsilon   # 2^-k: exact
            t = d.epsilon * elapsed
            smallest = min(smallest, report["epsilon"])
            if t_within < 0 and np.linalg.norm(x - np.array(d.spec.target)) < tol:
                t_within = t
        assert (out["status"][i], out["completed"][i]) == (status, done)
        assert (out["attempts"][i], out["substeps"][i]) == (attempts, substeps)
        assert _same_bits(out["x"][i], x) and out["time"][i] == t
        assert out["min_epsilon"][i] == smallest and out["time_within"][i] == t_within
    if settings.get("safeguard", "eps") == "eps":
        assert np.any(out["completed"] > intervals)  # some intervals were shorter than eps
    else:
        assert np.all(out["completed"] <= intervals) and np.all(out["min_epsilon"] == d.epsilon)


@pytest.mark.parametrize("lanes", [False, True])
def test_a_safe_batch_at_a_non_dyadic_eps_ends_at_its_horizon(rigid_at_a_fifth, lanes):
    """The batch counts its time in intervals of eps (the safe step's are eps 2^-k: an exact
    sum), as ``run`` does (``simulate_safe``): a run of whole intervals ends at the horizon, not
    one interval past it, and each outcome's intervals, status and time are simulate_safe's."""
    from generator.tools.simulate import simulate_safe

    d, ctl = rigid_at_a_fifth
    starts = sweep.sample_starts(d, 16, seed=5)
    budget = 2**31 - 1                                     # the two budgets' rules differ
    out = ctl.simulate_batch(starts, 10, lanes=lanes, budget=budget)
    for i, x0 in enumerate(starts):
        traj = simulate_safe(d, ctl, x0, 10 * d.epsilon, budget=budget)
        assert (out["completed"][i], out["status"][i]) == (traj.intervals, traj.code), i
        assert out["time"][i] == traj.t[-1] >= 2.0, i
    assert np.count_nonzero(out["completed"] == 10) >= 4   # whole intervals: time exactly 2


@pytest.mark.parametrize("lanes", [False, True])
def test_the_plain_batch_s_time_is_its_intervals_times_eps(rigid_at_a_fifth, lanes):
    """Without the safe step the time of a run is its completed intervals times eps (the same
    count), not a sum of eps that drifts below it."""
    d, ctl = rigid_at_a_fifth
    out = ctl.simulate_batch(sweep.sample_starts(d, 16, seed=5), 10, safeguard="off", lanes=lanes)
    assert np.array_equal(out["time"], out["completed"] * 0.2) and np.any(out["completed"] == 10)


def test_batch_first_within_and_max_control_from_control_calls(planted, planted_c):
    """At the default constants: the first sample within the tolerance from the trajectory, and
    max |u_i| from a Python loop over <name>_control at the stage times s h / 2."""
    d, ctl = planted, planted_c
    starts = sweep.sample_starts(d, 40, seed=11)
    intervals, tol = 120, 0.3
    out = ctl.simulate_batch(starts, intervals, tolerance=tol)
    ok = np.flatnonzero(out["status"] == 0)
    assert len(ok) >= 5 and np.any(out["first_within"][ok] > 0)
    taus = np.arange(2 * d.substeps) * d.epsilon / (2 * d.substeps)   # tau = eps is tau = 0
    for i in ok[:8]:
        traj = ctl.simulate(starts[i], intervals=intervals).x
        dist = np.linalg.norm(traj - np.array(d.spec.target), axis=1)
        within = np.flatnonzero(dist < tol)
        assert out["first_within"][i] == (within[0] if len(within) else -1)
        assert out["distance"][i] == pytest.approx(dist[-1], rel=1e-14, abs=1e-300)
        largest = max(np.max(np.abs(ctl.control(t, ctl.coefficients(x)))) for x in traj[:-1]
                      for t in taus)
        assert out["max_control"][i] == pytest.approx(largest, rel=1e-12)


def test_batch_runtime_constants_against_reference(planted, planted_c):
    """eps, gamma and substeps at run time: the final state and max |u_i| agree with the
    sympy/numpy reference built for those constants."""
    d, ctl = planted, planted_c
    eps, gamma, substeps = 0.13, 0.35, 25          # 25 divides the package's 50
    ref = Reference(dataclasses.replace(Settings.of(d), epsilon=eps, gamma=gamma,
                                        substeps=substeps))
    starts = sweep.sample_starts(d, 12, seed=5)
    intervals = 15
    out = ctl.simulate_batch(starts, intervals, epsilon=eps, gamma=gamma, substeps=substeps,
                             tolerance=0.1)
    taus = np.arange(2 * substeps) * eps / (2 * substeps)
    checked = 0
    for i in np.flatnonzero(out["status"] == 0)[:4]:
        traj = ref.simulate(starts[i], intervals)
        assert np.allclose(out["x"][i], traj[-1], rtol=1e-9, atol=1e-11)
        largest = max(np.max(np.abs(ref.controls(taus, ref.coefficients(x)))) for x in traj[:-1])
        assert out["max_control"][i] == pytest.approx(largest, rel=1e-9)
        checked += 1
    assert checked >= 2
    default = ctl.simulate_batch(starts, intervals, tolerance=0.1)
    assert not np.allclose(default["x"], out["x"])      # the constants did change the run


def test_batch_runtime_constants_match_a_regenerated_package(planted, planted_c):
    """A runtime substeps (a divisor) is bit for bit the package generated with it (the table
    entries are the same correctly rounded numbers); runtime eps and gamma agree with the package
    generated with them to round-off (their constants are rounded differently)."""
    from generator.symbolic.designer import with_runtime

    starts = sweep.sample_starts(planted, 16, seed=9)
    halved = generator.build(with_runtime(planted, substeps=25))
    out = planted_c.simulate_batch(starts, 40, substeps=25, tolerance=0.1)
    other = with_runtime(planted, epsilon=0.13, gamma=0.35, substeps=25)
    moved = planted_c.simulate_batch(starts, 40, epsilon=0.13, gamma=0.35, substeps=25,
                                     tolerance=0.1)
    regenerated = generator.build(other)
    for i, x0 in enumerate(starts):
        traj, clearance, completed, status = halved.run(x0, 40)
        assert (out["status"][i], out["completed"][i]) == (status, completed)
        assert _same_bits(out["x"][i], traj[-1])
        traj, clearance, completed, status = regenerated.run(x0, 40)
        assert (moved["status"][i], moved["completed"][i]) == (status, completed)
        assert np.allclose(moved["x"][i], traj[-1], rtol=1e-11, atol=1e-13)
    assert np.any(out["status"] == 0) and np.any(moved["status"] == 0)


@pytest.mark.parametrize("change", [{"substeps": 7}, {"substeps": 0}, {"epsilon": 0.0},
                                    {"gamma": -1.0}, {"tolerance": float("nan")}])
def test_batch_rejects_bad_constants(planted_c, change):
    with pytest.raises(bindings.ControllerError) as err:
        planted_c.simulate_batch(np.zeros((1, 3)), 5, **change)
    assert err.value.status == bindings.BAD_ARGUMENT


# -- the sampler ----------------------------------------------------------------------------------
@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), count=st.integers(1, 40))
def test_sampler_stays_in_the_free_space(rigid_body, seed, count):
    starts = sweep.sample_starts(rigid_body, count, seed)
    ref = Reference(rigid_body)
    box = np.array(rigid_body.rank.box)
    assert starts.shape == (count, 3)
    assert np.all((starts >= box[:, 0]) & (starts <= box[:, 1]))
    assert all(ref.clearance(x) > 0 for x in starts)
    assert np.array_equal(starts, sweep.sample_starts(rigid_body, count, seed))


# -- the backends ---------------------------------------------------------------------------------
def _assert_same_records(a: sweep.Sweep, b: sweep.Sweep) -> None:
    ra, rb = sweep.records(a), sweep.records(b)
    assert list(ra) == list(rb)
    for key in ra:
        if ra[key].dtype == object:
            assert list(ra[key]) == list(rb[key]), key
        else:
            assert _same_bits(ra[key], rb[key]), key
    sa, sb = sweep.SweepResult(a, ra).to_json(), sweep.SweepResult(b, rb).to_json()
    for key in list(sa)[:7]:
        assert sa[key] == sb[key], key


def test_local_pool_matches_one_worker(planted, planted_serial):
    pooled = sweep.run(planted, 200, seed=7, workers=2)
    assert pooled.backend == "local" and pooled.workers == 2
    assert planted_serial.finished == len(planted_serial.jobs) == 4
    _assert_same_records(planted_serial, pooled)


def test_dask_local_cluster_matches_one_worker(planted, planted_serial):
    import dask.distributed as distributed   # a test dependency (pyproject.toml)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, \
            distributed.Client(cluster) as client:
        remote = sweep.run(planted, 200, seed=7, client=client)
    assert remote.backend == "dask" and remote.workers == 2
    _assert_same_records(planted_serial, remote)


def test_lanes_and_the_scalar_batch_give_the_same_sweep(rigid_body):
    """The safeguarded rigid body swept in SIMD lanes and with the scalar batch: the same
    records bit for bit (statuses, ends, times, attempts, substeps, smallest eps)."""
    lanes = sweep.run(rigid_body, 100, seed=16, duration=40.0, workers=1)
    scalar = sweep.run(rigid_body, 100, seed=16, duration=40.0, workers=1, lanes=False)
    assert lanes.lanes and not scalar.lanes
    assert sweep.SweepResult.of(lanes).to_json()["lanes"] is True
    rec = sweep.records(scalar)
    assert rec["attempts"].sum() > rec["completed"].sum() > 0     # the safe step rejected some
    _assert_same_records(lanes, scalar)


def test_cli_no_lanes_reaches_the_scalar_batch(capsys, monkeypatch):
    """``--no-lanes`` runs the sweep's two batches through ``<name>_simulate_batch``; by default
    they run in ``<name>_simulate_lanes`` (the C entry points called, counted in this process
    with ``--workers 1``; the failure grouping's own scalar batches are the same in both)."""
    calls: list[str] = []
    real = bindings.Controller._check

    def spy(self, entry, code):
        calls.append(entry)
        return real(self, entry, code)

    monkeypatch.setattr(bindings.Controller, "_check", spy)
    counts, shown = [], []
    for flag in ([], ["--no-lanes"]):
        calls.clear()
        cli.main(["sweep", str(ROOT / "examples" / "rigid_body.toml"), "--samples", "70",
                  "--workers", "1", "--duration", "5", "--json", *flag])
        shown.append(json.loads(capsys.readouterr().out)["lanes"])
        counts.append((calls.count("simulate_lanes"), calls.count("simulate_batch")))
    (lanes, scalar), (no_lanes, no_lanes_scalar) = counts
    assert (lanes, no_lanes) == (2, 0) and no_lanes_scalar == scalar + 2, counts
    assert shown == [True, False]


def test_the_pool_batches_carry_the_lanes_switch(planted, monkeypatch):
    """The switch travels with each batch to the pool's workers (dask's submit takes the same
    arguments, ``_args``): False with ``lanes=False``, True by default."""
    flags: list[bool] = []

    class Spy(sweep.ProcessPoolExecutor):
        def submit(self, fn, *args, **kwargs):
            flags.append(args[-1])
            return super().submit(fn, *args, **kwargs)

    monkeypatch.setattr(sweep, "ProcessPoolExecutor", Spy)
    sweep.run(planted, 100, seed=7, workers=2, duration=5.0, lanes=False)
    assert flags == [False, False]
    flags.clear()
    sweep.run(planted, 100, seed=7, workers=2, duration=5.0)
    assert flags == [True, True]


def test_planted_spurious_minimum_is_a_failure_group(planted, planted_serial):
    rec = sweep.records(planted_serial)
    summary = sweep.SweepResult(planted_serial, rec).to_json()
    groups = {g["outcome"]: g["count"] for g in summary["failure_groups"]}
    label = "spurious minimum at (1, 0.25, 0)"
    assert groups.get(label, 0) >= 5
    ends = np.stack([rec[f"final_{s}"] for s in planted.spec.states], axis=1)
    mine = rec["outcome"] == label
    assert np.all(np.linalg.norm(ends[mine] - SPURIOUS, axis=1) < planted_serial.tolerance)
    others = ~mine & (rec["status"] == 0)
    assert not np.any(np.linalg.norm(ends[others] - SPURIOUS, axis=1) < planted_serial.tolerance)


def test_interrupt_keeps_the_finished_batches(planted, planted_serial):
    def stop_after_two(done, total):
        if done >= 2 * sweep.BATCH:
            raise KeyboardInterrupt

    cut = sweep.run(planted, 200, seed=7, workers=1, progress=stop_after_two)
    assert cut.interrupted and cut.finished == 2
    part, full = sweep.records(cut), sweep.records(planted_serial)
    assert len(part["status"]) == 2 * sweep.BATCH
    for key in ("sample", "status", "final_x1", "min_beta", "max_control"):
        assert _same_bits(part[key], full[key][: 2 * sweep.BATCH]), key


@pytest.mark.parametrize("backend", ["local", "dask"])
def test_a_real_sigint_on_a_pool_or_cluster_keeps_the_finished_batches(planted, backend):
    """SIGINT (delivered to this process, as Ctrl-C is) once a batch is in: the sweep stops
    with what it has, the kept batches equal a one-process run, nothing hangs."""
    import signal

    def interrupt_once(done, total):
        if done > 0:
            signal.raise_signal(signal.SIGINT)

    serial = sweep.run(planted, 2000, seed=3, workers=1)
    if backend == "local":
        cut = sweep.run(planted, 2000, seed=3, workers=2, progress=interrupt_once)
    else:
        import dask.distributed as distributed
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                      dashboard_address=None) as cluster, \
                distributed.Client(cluster) as client:
            cut = sweep.run(planted, 2000, seed=3, client=client, progress=interrupt_once)
    assert cut.interrupted and 0 < cut.finished < len(cut.jobs), (cut.finished, len(cut.jobs))
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler   # restored
    for mine, full in zip(cut.done, serial.done):
        if mine is not None:
            for key in ("status", "x", "min_clearance", "max_control"):
                assert _same_bits(mine[key], full[key]), key


def test_vary_grid_is_crossed(planted):
    points = sweep.parse_vary("eps=0.1:0.2:3,substeps=25", planted)
    assert [(p.epsilon, p.substeps) for p in points] == [(0.1, 25), (0.15000000000000002, 25),
                                                         (0.2, 25)]
    assert all(p.gamma == planted.gamma for p in points)


# -- the command line -----------------------------------------------------------------------------
JSON_KEYS = ["trajectories", "reached", "collisions", "min_beta",
             "final_distance_quantiles", "time_to_target_quantiles", "failure_groups",
             "trajectories_per_s", "wall_s", "workers"]


def test_cli_json_keys(capsys):
    code = cli.main(["sweep", str(PLANTED), "--samples", "70", "--seed", "2", "--workers", "1",
                     "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == (1 if out["collisions"] else 0)
    assert list(out)[:10] == JSON_KEYS and "samples" not in out
    assert out["trajectories"] == out["starts"] == 70 and out["workers"] == 1


def test_vary_accepts_a_list(planted):
    points = sweep.parse_vary("eps=0.1,0.2,0.5,gamma=0.3:0.4:2,substeps=25", planted)
    assert [(p.epsilon, p.gamma, p.substeps) for p in points] == [
        (e, g, 25) for e in (0.1, 0.2, 0.5) for g in (0.3, 0.4)]
    assert [p.gamma for p in sweep.parse_vary("gamma = 0.3, 0.5", planted)] == [0.3, 0.5]
    with pytest.raises(sweep.SweepError, match="0.2 is given more than once"):
        sweep.parse_vary("eps=0.1,0.2,0.2", planted)
    for bad in ("0.1,eps=0.2", "eps=0.1,,0.2", "eps=0.1,x"):
        with pytest.raises(sweep.SweepError, match="--vary"):
            sweep.parse_vary(bad, planted)


def test_cli_starts_and_trajectories_are_named_apart(tmp_path, capsys):
    """--samples 30 under a list of 2 gammas: 30 starts, 60 trajectories, in the JSON (and per
    grid point) and in the text summary; -o into a directory that does not exist creates it."""
    out = tmp_path / "sw" / "deeper" / "u3.csv"
    args = ["sweep", str(PLANTED), "--samples", "30", "--workers", "1", "--vary",
            "gamma=0.4,0.5", "--duration", "5"]
    code = cli.main(args + ["-o", str(out), "--json"])
    s = json.loads(capsys.readouterr().out)
    assert code == (1 if s["collisions"] else 0)
    assert s["starts"] == 30 and s["trajectories"] == 60
    assert [(p["gamma"], p["trajectories"]) for p in s["grid"]] == [(0.4, 30), (0.5, 30)]
    with open(out, newline="") as fh:
        assert len(list(csv.DictReader(fh))) == 60
    assert sorted(p.name for p in out.parent.iterdir()) == ["u3.csv", "u3.png"]
    cli.main(args)
    text = capsys.readouterr().out.splitlines()
    assert text[0].startswith("planted: 60 trajectories (30 starts x 2 grid points"), text[0]
    assert "reached " in text[-1] and "/30, left the free space" in text[-1], text[-1]


def test_cli_output_below_a_file_exits_2(tmp_path, capsys):
    (tmp_path / "f").write_text("a file")
    code = cli.main(["sweep", str(PLANTED), "--samples", "10", "-o", str(tmp_path / "f" / "r.csv")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "-o" in err[0] and "is not a directory" in err[0]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f"]


@pytest.mark.parametrize("vary, word", [("kappa=1:3:3", "kappa"), ("obstacles=1", "obstacles"),
                                        ("substeps=7", "substeps"), ("eps=1:2", "eps"),
                                        ("speed=3", "speed"), ("eps=1e-320", "eps"),
                                        ("eps=0.5:2000:2", "eps"), ("gamma=2e6", "gamma")])
def test_cli_bad_vary_exits_2(tmp_path, capsys, vary, word):
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "10", "--vary", vary, "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1
    assert "--vary" in err[0] and word in err[0] and "Traceback" not in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_csv_and_parquet_round_trip(planted, tmp_path, capsys):
    import pyarrow.parquet as pq             # a test dependency (pyproject.toml)
    args = ["sweep", str(PLANTED), "--samples", "70", "--seed", "4", "--workers", "1",
            "--vary", "gamma=0.1:0.2:2"]
    cli.main(args + ["-o", str(tmp_path / "r.csv")])
    cli.main(args + ["-o", str(tmp_path / "r.parquet")])
    capsys.readouterr()
    assert (tmp_path / "r.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    expected = sweep.records(sweep.run(planted, 70, seed=4, workers=1,
                                       points=sweep.parse_vary("gamma=0.1:0.2:2", planted)))
    table = pq.read_table(tmp_path / "r.parquet").to_pydict()
    with open(tmp_path / "r.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(table) == list(expected) == list(rows[0])
    assert len(rows) == len(table["status"]) == 140
    for key, want in expected.items():
        got_pq = np.array(table[key], dtype=want.dtype)
        text = [r[key] for r in rows]
        if want.dtype == object:
            got_csv = np.array(text, dtype=object)
        elif want.dtype == bool:
            got_csv = np.array([t == "true" for t in text])
        else:
            got_csv = np.array([float(t) for t in text]).astype(want.dtype)
        if want.dtype == object:
            assert list(got_pq) == list(got_csv) == list(want), key
        else:
            np.testing.assert_array_equal(got_pq, want, err_msg=key)
            np.testing.assert_array_equal(got_csv, want, err_msg=key)


@pytest.mark.parametrize("how", ["KeyboardInterrupt", "SIGINT"])
def test_cli_ctrl_c_writes_the_finished_batches(tmp_path, capsys, monkeypatch, how):
    """Ctrl-C after two batches, as a KeyboardInterrupt where the progress bar is drawn or as a
    real SIGINT (with --workers 1 it stops there: it is not only a flag): exit 130, the two
    batches written, one line saying so."""
    import signal

    def interrupt(done, total):
        if done >= 2 * sweep.BATCH:
            if how == "SIGINT":
                signal.raise_signal(signal.SIGINT)   # must stop the run by itself
            else:
                raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_bar", lambda unit: interrupt)
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "300", "--workers", "1", "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130
    assert err == [f"nhoa-gen: interrupted: kept 2 of 5 batches ({2 * sweep.BATCH} trajectories) "
                   f"in {out}"]
    with open(out, newline="") as fh:
        assert [int(r["sample"]) for r in csv.DictReader(fh)] == list(range(2 * sweep.BATCH))


def test_cli_ctrl_c_before_any_batch_keeps_the_earlier_outputs(tmp_path, capsys, monkeypatch):
    """Ctrl-C before the first batch is in: exit 130 and the outputs of an earlier sweep stay
    as they were (an empty CSV would otherwise replace them)."""
    def interrupt(done, total):
        raise KeyboardInterrupt

    out, png = tmp_path / "r.csv", tmp_path / "r.png"
    out.write_text("an earlier sweep\n")
    png.write_bytes(b"an earlier figure")
    monkeypatch.setattr(cli, "_bar", lambda unit: interrupt)
    code = cli.main(["sweep", str(PLANTED), "--samples", "300", "--workers", "1", "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130
    assert err == ["nhoa-gen: interrupted: kept 0 of 5 batches (0 trajectories) (nothing written)"]
    assert out.read_text() == "an earlier sweep\n" and png.read_bytes() == b"an earlier figure"


def test_cli_a_dying_worker_is_one_line_and_exit_1(tmp_path, capsys, monkeypatch):
    """Pool workers that cannot build the package (their build cache is a file) break the pool:
    one error line, exit 1, no traceback, nothing written."""
    cache = tmp_path / "cache"
    cache.write_text("not a directory")
    monkeypatch.setenv("NHOA_GEN_CACHE", str(cache))
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "300", "--workers", "2", "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 1, err
    assert len(err) == 1 and err[0].startswith("nhoa-gen: error: a worker process died (")
    assert "kept the 0 batches" in err[0] and not out.exists()


@pytest.mark.parametrize("option, module", [(["-o", "r.parquet"], "pyarrow"),
                                            (["--scheduler", "tcp://127.0.0.1:8786"],
                                             "distributed")])
def test_cli_missing_optional_dependency_exits_2(tmp_path, capsys, monkeypatch, option, module):
    import importlib.util
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == module else real(name, *a))
    monkeypatch.chdir(tmp_path)
    code = cli.main(["sweep", str(PLANTED), "--samples", "10", *option])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and module in err[0] and "nhoa-gen[sweep]" in err[0]
    assert list(tmp_path.iterdir()) == []


# -- review fixes (issue 8) -----------------------------------------------------------------------
@pytest.mark.parametrize("extra, words", [
    (["--seed", "-1"], ["--seed", "-1"]),
    (["--scheduler", "localhost:notaport"], ["--scheduler", "notaport"]),
    (["--scheduler", "foo://x:1"], ["--scheduler", "foo://x:1"]),
    (["--vary", "gamma=0.3:0.3:2"], ["--vary", "gamma = 0.3"]),
    (["--vary", "substeps=50:50:1000"], ["--vary", "substeps = 50"]),
    (["--samples", "100000", "--vary", "eps=0.1:1:200"], ["--samples", "20000000"]),
])
def test_cli_bad_sweep_arguments_exit_2(tmp_path, capsys, extra, words):
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "10", *extra, "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert all(w in err[0] for w in words) and "Traceback" not in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_duplicate_grid_points_are_refused(planted):
    with pytest.raises(sweep.SweepError, match="0.3"):
        sweep.parse_vary("eps=0.2:0.3:2,gamma=0.3:0.3:2", planted)
    assert len(sweep.parse_vary("eps=0.2:0.3:2,gamma=0.3:0.4:2", planted)) == 4


def test_cli_sampler_out_of_draws_exits_2(tmp_path, capsys, monkeypatch):
    """More starts than the rejection sampler can draw: exit 2 naming --samples."""
    import types

    from generator.symbolic import freespace
    small = types.SimpleNamespace(sample=lambda *a, **k: freespace.sample(
        *a, **(k | {"max_draws": 4096})))                  # the sweep's sampler only
    monkeypatch.setattr(sweep, "freespace", small)
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "5000", "--workers", "1", "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "--samples" in err[0] and "free space" in err[0], err
    assert list(tmp_path.iterdir()) == []


def test_sampler_budget_grows_with_the_count(rolling_disc):
    """The rolling disc's free space is ~8 % of its box: 800,000 starts need ~10.3 million draws,
    more than a fixed budget of 10 million."""
    starts = sweep.sample_starts(rolling_disc, 800_000, seed=1)
    assert starts.shape == (800_000, rolling_disc.n)
    assert np.all(symbolic_betas(rolling_disc, starts[::1000]) > 0)


def symbolic_betas(design, x):
    from generator.symbolic import designer as symbolic
    return symbolic.batch(design.symbolic.betas_fun)(x)


def test_summary_with_nan_min_betas_is_strict_json(monkeypatch):
    """halfspace.toml's obstacle sqrt(x1 + 2) is NaN past x1 = -2: starts just inside it leave
    with a NaN clearance (the plain controller: the safe step refuses such intervals); the
    summary stays valid JSON and counts them."""
    d = plain(generator.design(generator.load_spec(ROOT / "tests" / "data" / "halfspace.toml")))
    starts = np.array([[-1.9908724442272228, 0.40895670551850305, 1.962978872964888],
                       [-1.9939336422423282, 1.849692372497524, -0.9412194864462404],
                       [0.0, -1.0, 0.0]])
    monkeypatch.setattr(sweep, "sample_starts", lambda design, count, seed=0: starts[:count])
    result = sweep.run(d, 3, duration=25.0, workers=1,
                       points=sweep.parse_vary("gamma=0.4:0.5:2", d))
    rec = sweep.records(result)
    nan = int(np.count_nonzero(np.isnan(rec["min_beta"])))
    assert nan >= 2
    summary = json.loads(json.dumps(sweep.SweepResult(result, rec).to_json(), allow_nan=False))
    assert list(summary)[:10] == JSON_KEYS
    assert summary["nan_min_betas"] == nan
    assert summary["min_beta"] == float(np.nanmin(rec["min_beta"]))
    assert sum(g["nan_min_betas"] for g in summary["grid"]) == nan


def test_cli_ctrl_c_while_writing_keeps_the_outputs(tmp_path, capsys, monkeypatch):
    """A real SIGINT after the batches finished (while the CSV is made): every output is
    written, then exit 130 with the usual message."""
    import signal
    real = sweep.csv_text

    def interrupted_csv(rec):
        signal.raise_signal(signal.SIGINT)
        return real(rec)

    monkeypatch.setattr(sweep, "csv_text", interrupted_csv)
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "300", "--workers", "1", "-o", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 130
    assert err == [f"nhoa-gen: interrupted: kept 5 of 5 batches (300 trajectories) in {out}"]
    with open(out, newline="") as fh:
        assert [int(r["sample"]) for r in csv.DictReader(fh)] == list(range(300))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.csv", "r.png"]


def test_local_pool_batches_carry_no_package_files(planted, planted_serial, monkeypatch):
    """The pool's initializer builds the package once per worker; a batch sends only its starts
    and constants (the ~60 KB of files went with every batch before)."""
    import pickle
    sizes: list[int] = []

    class Spy(sweep.ProcessPoolExecutor):
        def submit(self, fn, *args, **kwargs):
            sizes.append(len(pickle.dumps((fn, args, kwargs))))
            return super().submit(fn, *args, **kwargs)

    monkeypatch.setattr(sweep, "ProcessPoolExecutor", Spy)
    pooled = sweep.run(planted, 200, seed=7, workers=2)
    files = len(pickle.dumps(generator.codegen.render(planted)))
    assert len(sizes) == len(pooled.jobs) == 4
    assert files > 20_000 and max(sizes) < 4_000, (files, sizes)
    _assert_same_records(planted_serial, pooled)


def test_a_worker_lost_to_the_same_ctrl_c_is_an_interrupt(planted, monkeypatch):
    """A worker dies while the pool is being filled and a Ctrl-C is pending (SIGINT is blocked
    there): the BrokenProcessPool that submit() raises is the interrupt, not a crash. (Uses the
    executor's CPython internals ``_processes`` and ``_broken`` to kill and to wait.)"""
    import signal
    import time

    class Dying(sweep.ProcessPoolExecutor):
        calls = 0

        def submit(self, fn, *args, **kwargs):
            Dying.calls += 1
            if Dying.calls == 3:
                for process in list(self._processes.values()):
                    process.kill()
                deadline = time.monotonic() + 120
                while not self._broken and time.monotonic() < deadline:
                    time.sleep(0.01)
                signal.raise_signal(signal.SIGINT)     # pending until the mask is restored
            return super().submit(fn, *args, **kwargs)

    monkeypatch.setattr(sweep, "ProcessPoolExecutor", Dying)
    cut = sweep.run(planted, 2000, seed=3, workers=2)
    assert Dying.calls == 3 and cut.interrupted and cut.finished == 0
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_cli_ctrl_c_while_sampling_stops_at_once(tmp_path, capsys, monkeypatch):
    """A real SIGINT while the starts are drawn raises there (the draws can take seconds):
    exit 130, `nhoa-gen: interrupted`, nothing written."""
    import signal
    real = sweep.sample_starts

    def interrupted_sampling(design, count, seed=0):
        signal.raise_signal(signal.SIGINT)
        return real(design, count, seed)

    monkeypatch.setattr(sweep, "sample_starts", interrupted_sampling)
    out = tmp_path / "r.csv"
    code = cli.main(["sweep", str(PLANTED), "--samples", "300", "--workers", "1", "-o", str(out)])
    assert code == 130
    assert capsys.readouterr().err == "nhoa-gen: interrupted\n"
    assert list(tmp_path.iterdir()) == []
