"""``<name>_simulate_lanes`` (issue 16): the batch in SIMD lanes gives the scalar batch's
outcomes bit for bit (same compiler flags: one translation unit), on both safeguard settings,
with trajectories of very different lengths and a count that is not a multiple of the lanes,
where no sin or cos of the state is computed (the rigid body); on the disc, whose lane kernels
compute them with lane_sin/lane_cos (within 1 ulp of libm: tests/test_sincos.py), the same
statuses and counts and end states within a stated bound."""
from __future__ import annotations

import dataclasses
import re

import numpy as np
import pytest

import generator
from generator.codegen import package as codegen
from generator.codegen.printer import DOUBLE, lane_kernel, print_kernel
from generator.runtime import bindings
from generator.tools.sweep import sample_starts

from conftest import EXAMPLES


def _bits(outcomes: dict[str, np.ndarray]) -> dict[str, bytes]:
    """Each field's raw bytes: NaNs compare by their bits, -0.0 differs from 0.0."""
    return {name: np.ascontiguousarray(v).tobytes() for name, v in outcomes.items()}


def _starts(design, count: int) -> np.ndarray:
    """Free-space starts plus starts that end at once: a non-finite one, one outside the free
    space, and the target itself (reached at 0)."""
    starts = sample_starts(design, count, seed=16)
    odd = np.array([[np.nan] * design.n, [1e3] * design.n, list(design.spec.target)])
    return np.vstack([starts[:5], odd, starts[5:]])


@pytest.fixture(scope="module")
def rigid_body_package():
    spec = generator.load_spec(EXAMPLES / "rigid_body.toml")
    return bindings.build(generator.design(spec))


@pytest.mark.parametrize("safeguard, spread", [("off", 10), ("eps", 10), ("gain", 1.1)])
def test_lanes_equal_the_scalar_batch_bit_for_bit(rigid_body_package, rigid_body, safeguard,
                                                  spread):
    ctl = rigid_body_package
    starts = _starts(rigid_body, 38)                       # 41 rows: not a multiple of 8
    assert len(starts) % ctl.manifest["lanes"] != 0
    args = dict(tolerance=0.05, safeguard=safeguard, near_boundary="s1")
    scalar = ctl.simulate_batch(starts, 60, **args)
    lanes = ctl.simulate_batch(starts, 60, lanes=True, **args)
    assert _bits(lanes) == _bits(scalar)
    # the comparison is not vacuous: the lanes' lengths differ (by 10x and more), statuses vary
    work = scalar["substeps"][scalar["substeps"] > 0]
    assert work.max() > spread * work.min()
    assert len(set(scalar["status"].tolist())) >= 3


@pytest.mark.parametrize("safeguard", ["off", "eps"])
def test_lanes_equal_the_scalar_batch_towards_another_target(rigid_body_package, rigid_body,
                                                             safeguard):
    """params->target, not the spec's, is P's target in every lane (the lane kernels' xstar):
    bit for bit the scalar batch towards a free-space target other than the spec's."""
    ctl = rigid_body_package
    goal = sample_starts(rigid_body, 1, seed=99)[0]
    assert not np.allclose(goal, rigid_body.spec.target)
    starts = _starts(rigid_body, 22)
    args = dict(tolerance=0.05, safeguard=safeguard, target=goal)
    scalar = ctl.simulate_batch(starts, 60, **args)
    assert _bits(ctl.simulate_batch(starts, 60, lanes=True, **args)) == _bits(scalar)
    # not vacuous: the trajectories go elsewhere than towards the spec's target
    spec = ctl.simulate_batch(starts, 60, tolerance=0.05, safeguard=safeguard)
    moved = np.isfinite(scalar["x"]).all(axis=1) & (scalar["completed"] > 0)
    assert moved.sum() >= 10
    assert not np.allclose(scalar["x"][moved], spec["x"][moved])
    assert np.median(scalar["distance"][moved]) < np.median(
        np.linalg.norm(spec["x"][moved] - goal, axis=1))


def test_lanes_equal_the_scalar_batch_with_u_max_and_a_short_budget(rigid_body_package,
                                                                   rigid_body):
    """u_max (the doublings and halvings of prepare()), the transpose rule and a budget that
    ends some trajectories (WORK_BUDGET) take the same course lane by lane."""
    ctl = rigid_body_package
    starts = _starts(rigid_body, 20)
    args = dict(safeguard="eps", coefficients="transpose", u_max=3.0, budget=3000, floor=12)
    scalar = ctl.simulate_batch(starts, 200, **args)
    lanes = ctl.simulate_batch(starts, 200, lanes=True, **args)
    assert _bits(lanes) == _bits(scalar)
    assert bindings.WORK_BUDGET in scalar["status"]


def test_the_sweep_runs_the_lanes_where_they_vectorize(monkeypatch, rigid_body, rolling_disc):
    """sweep.run's batches: in lanes on the rigid body and on the disc (its sin and cos are
    lane_sin/lane_cos: the manifest says vectorized), and the waypoint runner (no batch) when a
    plan is followed."""
    from generator.tools import sweep, waypoints as wp
    calls: list[bool] = []
    batch = bindings.Controller.simulate_batch

    def recorded(self, *args, lanes=False, **kwargs):
        calls.append(lanes)
        return batch(self, *args, lanes=lanes, **kwargs)
    monkeypatch.setattr(bindings.Controller, "simulate_batch", recorded)
    sweep.run(rigid_body, 16, duration=2.0, workers=1, waypoints=False)
    assert calls == [True]
    calls.clear()
    sweep.run(rolling_disc, 8, duration=0.5, workers=1, waypoints=False)
    assert calls == [True]
    calls.clear()
    followed = sweep.run(rigid_body, 4, duration=1.0, workers=1,
                         waypoints=wp.Plan(wp.Chains(), rigid_body.spec.waypoints))
    assert calls == [] and followed.finished == len(followed.jobs) == 1


def test_lanes_refuse_what_the_batch_refuses(rigid_body_package):
    ctl = rigid_body_package
    with pytest.raises(bindings.ControllerError, match="simulate_lanes: status 7"):
        ctl.simulate_batch(np.zeros((2, ctl.n)), 10, substeps=7, lanes=True)
    with pytest.raises(bindings.ControllerError, match="simulate_lanes: status 1"):
        ctl.simulate_batch(np.zeros((2, ctl.n)), 10, target=[np.inf] * ctl.n, lanes=True)


@pytest.mark.parametrize("count", [0, 1, 9])
def test_any_count_fills_every_outcome(rigid_body_package, rigid_body, count):
    ctl = rigid_body_package
    starts = sample_starts(rigid_body, max(count, 1), seed=3)[:count]
    scalar = ctl.simulate_batch(starts, 5, safeguard="off")
    lanes = ctl.simulate_batch(starts, 5, safeguard="off", lanes=True)
    assert _bits(lanes) == _bits(scalar)
    assert len(lanes["status"]) == count


def test_lane_kernels_are_the_scalar_statements_per_lane(rigid_body):
    """Every statement of the scalar kernel, in order, with x[i] -> x[i][l] and w[k] -> wk."""
    printed = codegen.kernels(rigid_body, DOUBLE)
    for name in ("dynamics", "betas"):
        scalar, lane = printed[name], lane_kernel(printed[name])
        assert len(lane.lines) == len(scalar.lines)
        for s, v in zip(scalar.lines, lane.lines):
            back = re.sub(r"\[(\d+)\]\[l\]", r"[\1]", re.sub(r"\bw(\d+)\b", r"w[\1]", v))
            assert back == s
        assert lane.inputs == scalar.inputs and lane.outputs == scalar.outputs


def test_a_sin_the_lane_form_does_not_take_counts_as_a_scalar_call():
    """A sin/cos statement of another shape than ``w = sin(w);`` (a parenthesized argument)
    stays a libm call in the lane kernel, so it must count as not vectorized; the ones the lane
    form rewrites do not, nor does lane_far."""
    from generator.codegen.lanes import SCALAR_CALLS
    from generator.codegen.printer import Kernel
    odd = Kernel(name="k", lines=("w[0] = sin((-1.5));", "y[0] = w[0];"), work=1, ops=1,
                 inputs=(("x", 1),), outputs=(("y", 1),))
    usual = Kernel(name="k", lines=("w[0] = x[0];", "w[1] = cos(w[0]);", "y[0] = w[1];"),
                   work=2, ops=1, inputs=(("x", 1),), outputs=(("y", 1),))
    assert any(SCALAR_CALLS.search(line) for line in lane_kernel(odd).lines)
    assert not any(SCALAR_CALLS.search(line) for line in lane_kernel(usual).lines)
    assert lane_kernel(usual).trig


def test_each_trig_argument_is_range_checked_before_its_first_use():
    """sin/cos become ``exact ? libm : lane_`` calls; ``far`` counts an argument once until its
    slot is assigned again (then again), float's sinf/cosf keep their libm names."""
    from generator.codegen.printer import Kernel
    scalar = Kernel(name="k", lines=("w[0] = x[0];", "w[1] = sinf(w[0]);", "w[2] = cosf(w[0]);",
                                     "w[0] = x[1];", "w[3] = cosf(w[0]);", "y[0] = w[3];"),
                    work=4, ops=3, inputs=(("x", 2),), outputs=(("y", 1),))
    lane = lane_kernel(scalar)
    plain = Kernel(name="k", lines=("w[0] = x[0];", "y[0] = w[0] * w[0];"), work=1, ops=1,
                   inputs=(("x", 2),), outputs=(("y", 1),))
    assert lane.trig and not lane_kernel(plain).trig
    assert lane.lines == ("w0 = x[0][l];", "far += lane_far(w0);",
                          "w1 = exact ? sinf(w0) : lane_sin(w0);",
                          "w2 = exact ? cosf(w0) : lane_cos(w0);", "w0 = x[1][l];",
                          "far += lane_far(w0);", "w3 = exact ? cosf(w0) : lane_cos(w0);",
                          "y[0][l] = w3;")


def test_a_new_kernel_input_reaches_the_lane_signature():
    """An input added to a kernel's Function (the runtime target x*) is read per lane too."""
    import casadi as ca
    x, t = ca.SX.sym("x", 2), ca.SX.sym("t", 2)
    fun = ca.Function("grad_P", [x, t], [2 * (x - t)])
    lane = lane_kernel(print_kernel("grad_P", fun, ["x", "xstar"], ["g"], DOUBLE))
    assert lane.inputs == (("x", 2), ("xstar", 2))
    assert any("xstar[1][l]" in line for line in lane.lines)


def test_lanes_is_a_generation_option(rigid_body):
    files = codegen.render(rigid_body, "float", lanes=4)
    assert "#define LANES 4\n" in files["rigid_body_lanes.c"]
    assert '"lanes": 4' in files["manifest.json"]
    assert "#define LANES 16\n" in codegen.render(rigid_body, "float")["rigid_body_lanes.c"]
    assert "#define LANES 8\n" in codegen.render(rigid_body)["rigid_body_lanes.c"]
    with pytest.raises(ValueError, match="lanes must be in 1 .. 64"):
        codegen.render(rigid_body, lanes=0)
    assert dataclasses.is_dataclass(rigid_body)


def test_the_instruction_set_is_opt_in_and_part_of_the_cache_key(monkeypatch):
    monkeypatch.delenv("NHOA_GEN_ARCH", raising=False)
    portable = bindings.abi_tag()
    assert bindings.arch() == "portable"
    monkeypatch.setenv("NHOA_GEN_ARCH", "native")
    assert bindings.arch() == "native" and bindings.abi_tag() != portable
    monkeypatch.setenv("NHOA_GEN_ARCH", "fastest")
    with pytest.raises(bindings.BuildError, match="NHOA_GEN_ARCH must be one of portable, "
                                                  "native, got 'fastest'"):
        bindings.abi_tag()


def test_native_lanes_equal_the_native_scalar_batch(monkeypatch, rigid_body):
    """-march=native (AVX-512 here, FMA available but not contracted): still bit for bit."""
    monkeypatch.setenv("NHOA_GEN_ARCH", "native")
    ctl = bindings.build(rigid_body)
    starts = _starts(rigid_body, 20)
    for safeguard in ("off", "eps"):
        scalar = ctl.simulate_batch(starts, 40, safeguard=safeguard)
        assert _bits(ctl.simulate_batch(starts, 40, safeguard=safeguard, lanes=True)) == \
            _bits(scalar)


def test_the_manifest_says_where_the_lanes_vectorize(rigid_body, rolling_disc):
    """The disc's state-dependent sin and cos are lane_sin/lane_cos in its lane kernels (libm
    only on the exact path): vectorized. The kinematic car's tan(phi) is a libm call lane by
    lane: not vectorized, its sin and cos are lane functions all the same."""
    import json
    assert json.loads(codegen.render(rigid_body)["manifest.json"])["lanes_vectorized"] is True
    assert "lane_sin" not in codegen.render(rigid_body)["rigid_body_lanes.c"]
    disc = codegen.render(rolling_disc)
    assert json.loads(disc["manifest.json"])["lanes_vectorized"] is True
    lanes = disc["rolling_disc_lanes.c"]
    assert re.search(r"= exact \? sin\(w\d+\) : lane_sin\(w\d+\);", lanes)
    assert not re.search(r"(?<!\? )\b(sin|cos)\(w\d+\)", lanes)    # no other libm call
    car = codegen.render(generator.design(generator.load_spec(EXAMPLES / "kinematic_car.toml")))
    assert json.loads(car["manifest.json"])["lanes_vectorized"] is False
    assert re.search(r"\btan\(w\d+\)", car["kinematic_car_lanes.c"])
    assert re.search(r"lane_cos\(w\d+\)", car["kinematic_car_lanes.c"])


#: the disc's lanes against its scalar batch, 41 starts x 30 intervals: the largest difference
#: of an end state's coordinate (measured 8.3e-14 in double, 5.2e-5 in float, the safe step on)
DISC_END_STATE_BOUND = {"double": 1e-12, "float": 5e-4}


@pytest.mark.parametrize("precision", ["double", "float"])
def test_the_disc_lanes_follow_its_scalar_batch(rolling_disc, precision):
    """lane_sin/lane_cos differ from libm by at most 1 ulp, so the disc's lanes are not its
    scalar batch bit for bit: the same statuses, completed intervals and safe-step attempts,
    end states within DISC_END_STATE_BOUND (starts that end at once included)."""
    ctl = bindings.build(rolling_disc, precision)
    starts = _starts(rolling_disc, 38)
    for safeguard in ("off", "eps"):
        scalar = ctl.simulate_batch(starts, 30, safeguard=safeguard, tolerance=0.1)
        lanes = ctl.simulate_batch(starts, 30, safeguard=safeguard, tolerance=0.1, lanes=True)
        for key in ("status", "completed", "attempts", "first_within"):
            assert np.array_equal(lanes[key], scalar[key]), (safeguard, key)
        finite = np.isfinite(scalar["x"]).all(axis=1)
        assert np.array_equal(np.isfinite(lanes["x"]).all(axis=1), finite)
        assert finite.sum() >= 38
        gap = np.abs(lanes["x"][finite] - scalar["x"][finite]).max()
        assert gap <= DISC_END_STATE_BOUND[precision], (safeguard, gap)
        assert len(set(scalar["status"].tolist())) >= 3


def test_bench_compares_the_disc_lanes_by_their_course(rigid_body, rolling_disc):
    """``nhoa-gen bench``'s lane row: bit for bit on the rigid body (its manifest promises it);
    on the disc the same course with end states within LANES_TOLERANCE, and not when a status
    or a completed count differs or an end state is off by more."""
    from generator.tools import bench
    x0 = np.array(rolling_disc.spec.x0, dtype=float)
    _, _, disc = bench.batch_runs(rolling_disc, x0, 200)
    assert disc["agrees"] and not disc["bit_for_bit"]
    assert 0 < disc["end_state_diff"] <= bench.LANES_TOLERANCE
    _, _, rigid = bench.batch_runs(rigid_body, np.array(rigid_body.spec.x0, dtype=float), 50)
    assert rigid["agrees"] and rigid["bit_for_bit"] and rigid["end_state_diff"] == 0
    ctl = bindings.build(rolling_disc)
    starts = np.tile(x0, (3, 1))
    one = ctl.simulate_batch(starts, 20)
    for key, change in (("status", 1), ("completed", -1), ("attempts", 1), ("x", 1e-6)):
        other = {k: v.copy() for k, v in one.items()}
        other[key][1] += change
        assert not bench.lanes_compared(one, other, False)["agrees"], key
    assert bench.lanes_compared(one, one, False)["agrees"]


def test_generate_lanes_option(tmp_path, capsys):
    import cli
    out = tmp_path / "pkg"
    assert cli.main(["generate", str(EXAMPLES / "rigid_body.toml"), "-o", str(out),
                     "--lanes", "65"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"nhoa-gen: error: {EXAMPLES / 'rigid_body.toml'}: --lanes: must be between "
                   "1 and 64, got 65"] and not out.exists()
    assert cli.main(["generate", str(EXAMPLES / "rigid_body.toml"), "-o", str(out),
                     "--lanes", "4"]) == 0
    assert "#define LANES 4\n" in (out / "rigid_body_lanes.c").read_text()


LU_HARNESS = r"""
#include "%(p)s.c"
#include "%(p)s_lanes.c"
#include <stdio.h>
#include <stdlib.h>
int main(void)
{
    static const double tied[6] = { -0.7, 0.7, 1.1, -1.1, 0.3, -0.3 };
    int trial, i, l, bad = 0, singular = 0, swaps = 0;
    srand(7);
    for (trial = 0; trial < 2000; ++trial) {
        real F[%(P)s_NX * %(P)s_NX][LANES], g[%(P)s_NX][LANES];
        flag status[LANES];
        for (l = 0; l < LANES; ++l) {
            status[l] = %(P)s_OK;
            for (i = 0; i < %(P)s_NX * %(P)s_NX; ++i) {
                F[i][l] = trial %% 2 ? tied[rand() %% 6]   /* equal |F_ik|: pivot ties */
                          : (rand() %% 7 == 0) ? 0.0 : (double)rand() / RAND_MAX - 0.5;
            }
            if (trial %% 5 == 0 && l == 0) {   /* singular: two equal rows */
                for (i = 0; i < %(P)s_NX; ++i) {
                    F[%(P)s_NX + i][l] = F[i][l];
                }
            }
            for (i = 0; i < %(P)s_NX; ++i) {
                g[i][l] = (double)rand() / RAND_MAX;
            }
        }
        {
            real Fs[LANES][%(P)s_NX * %(P)s_NX], gs[LANES][%(P)s_NX];
            %(p)s_status ss[LANES];
            for (l = 0; l < LANES; ++l) {
                for (i = 0; i < %(P)s_NX * %(P)s_NX; ++i) Fs[l][i] = F[i][l];
                for (i = 0; i < %(P)s_NX; ++i) gs[l][i] = g[i][l];
                swaps += fabs(F[0][l]) < fabs(F[%(P)s_NX][l]);
                ss[l] = lu_solve(Fs[l], gs[l]);
            }
            lu_lanes(F, g, status);
            for (l = 0; l < LANES; ++l) {
                singular += ss[l] != %(P)s_OK;
                if ((flag)ss[l] != status[l]) { bad++; continue; }
                if (ss[l] == %(P)s_OK) {
                    for (i = 0; i < %(P)s_NX; ++i) {
                        bad += memcmp(&g[i][l], &gs[l][i], sizeof(real)) != 0;
                    }
                }
            }
        }
    }
    printf("%%d %%d %%d\n", bad, singular, swaps);
    return 0;
}
"""


@pytest.mark.parametrize("name", ["rigid_body", "rolling_disc"])
def test_the_lane_lu_is_lu_solve_bit_for_bit(tmp_path, name):
    """lu_lanes() against lu_solve() of the controller on 2000 x 8 random matrices, half of them
    with entries of equal magnitude (pivot ties: the first largest wins), the others with zero
    entries, a singular one in every fifth batch: the same status, the same solution bits (one
    C11 unit holding both, the host build's flags)."""
    import subprocess
    design = generator.design(generator.load_spec(EXAMPLES / f"{name}.toml"))
    for fname, text in codegen.render(design).items():
        (tmp_path / fname).write_text(text)
    (tmp_path / "t.c").write_text(LU_HARNESS % {"p": name, "P": name.upper()})
    subprocess.run(["cc", "-std=c11", *bindings.LANE_CFLAGS, f"-D{name.upper()}_OMP_SIMD",
                    *bindings.ARCHES[bindings.arch()], "-I", str(tmp_path), str(tmp_path / "t.c"),
                    "-lm", "-o", str(tmp_path / "t")], check=True)
    bad, singular, swaps = map(int, subprocess.run([str(tmp_path / "t")], capture_output=True,
                                                   text=True, check=True).stdout.split())
    assert bad == 0
    assert singular >= 400 and swaps >= 1000      # both branches of the scalar LU exercised
