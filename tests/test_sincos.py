"""The lane kernels' sin and cos (``templates/c/_sincos.j2``, issue 16) against glibc's libm and
against mpmath (an independent oracle, sympy's dependency), compiled from the rolling disc's
generated lanes file with the host build's flags: over more than 10^6 arguments in double and
in float, at most :data:`BOUND_LIBM` ulp from libm and below :data:`BOUND_EXACT` ulp of the
exact value where the lane functions are used (|x| <= 2^19 pi/2); elsewhere (beyond it, inf,
NaN) the kernel's lanes are recomputed with libm, bit for bit."""
from __future__ import annotations

import subprocess

import mpmath
import numpy as np
import pytest

import generator
from generator.codegen import package as codegen
from generator.runtime import bindings

from conftest import EXAMPLES

#: the stated bounds (the generated comment, the package README, benchmarks/RESULTS.md)
BOUND_LIBM = 1          # ulps between lane_sin/lane_cos and libm's sin/cos (sinf/cosf)
BOUND_EXACT = 1.0       # ulps of the exact value (mpmath), strictly below
#: 2^19 pi/2, the lane functions' range (in float rounded to float: 823549.6875)
LIMIT = float.fromhex("0x1.921fb54442d18p+19")

DRIVER = r"""
#include "%(p)s.c"
#include "%(p)s_lanes.c"
#include <stdio.h>
#include <stdlib.h>
/* argv[1]: n reals x; argv[2] gets lane_sin(x), lane_cos(x), libm's sin(x), cos(x) and
 * lane_far(x), n of each; argv[3]: m reals, every state of a lane's x; argv[4] gets, per lane,
 * F of fmatrix_lanes() and F of the scalar fmatrix() (libm). */
static real *read_reals(const char *path, long *count)
{
    FILE *f = fopen(path, "rb");
    real *v;
    fseek(f, 0, SEEK_END);
    *count = ftell(f) / (long)sizeof(real);
    fseek(f, 0, SEEK_SET);
    v = malloc((size_t)*count * sizeof(real) + 1);
    if (fread(v, sizeof(real), (size_t)*count, f) != (size_t)*count) exit(3);
    fclose(f);
    return v;
}
int main(int argc, char **argv)
{
    const int nx = %(P)s_NX, nf = %(P)s_NX * %(P)s_NX;
    long n, m, i;
    int j, l;
    real *x = read_reals(argv[1], &n), *y = malloc(5 * (size_t)n * sizeof(real));
    real *z = read_reals(argv[3], &m), *out = malloc(2 * (size_t)m * nf * sizeof(real));
    FILE *f;
    (void)argc;
    for (i = 0; i < n; ++i) y[i] = lane_sin(x[i]);
    for (i = 0; i < n; ++i) y[n + i] = lane_cos(x[i]);
    for (i = 0; i < n; ++i) y[2 * n + i] = %(sin)s(x[i]);
    for (i = 0; i < n; ++i) y[3 * n + i] = %(cos)s(x[i]);
    for (i = 0; i < n; ++i) y[4 * n + i] = lane_far(x[i]);
    f = fopen(argv[2], "wb");
    fwrite(y, sizeof(real), 5 * (size_t)n, f);
    fclose(f);
    for (i = 0; i + LANES <= m; i += LANES) {
        real X[%(P)s_NX][LANES], F[%(P)s_NX * %(P)s_NX][LANES];
        for (j = 0; j < nx; ++j) for (l = 0; l < LANES; ++l) X[j][l] = z[i + l];
        fmatrix_lanes(X, F);
        for (l = 0; l < LANES; ++l) {
            real xs[%(P)s_NX], Fs[%(P)s_NX * %(P)s_NX];
            for (j = 0; j < nx; ++j) xs[j] = z[i + l];
            fmatrix(xs, Fs);
            for (j = 0; j < nf; ++j) {
                out[(i + l) * 2 * nf + j] = F[j][l];
                out[(i + l) * 2 * nf + nf + j] = Fs[j];
            }
        }
    }
    f = fopen(argv[4], "wb");
    fwrite(out, sizeof(real), 2 * (size_t)m * nf, f);
    fclose(f);
    return 0;
}
"""


def _ordered(v: np.ndarray) -> np.ndarray:
    """The floats as integers in the order of their values (-0 and 0 adjacent, ulps apart 1)."""
    bits = v.view(np.int64 if v.dtype == np.float64 else np.int32).astype(np.int64)
    top = np.int64(-(2 ** 63)) if v.dtype == np.float64 else np.int64(-(2 ** 31))
    return np.where(bits < 0, top - bits, bits)


def ulps(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """How many representable numbers of a's type lie from b to a (0: the same bits)."""
    return np.abs(_ordered(a) - _ordered(b))


def arguments(dtype: type, seed: int = 16) -> dict[str, np.ndarray]:
    """More than 10^6 arguments in groups: uniform in [-4, 4] (the disc's angles), log-uniform
    magnitudes up to the limit, the nearest numbers to k pi/2 (k up to 2^19) and their
    neighbours, to (k + 1/2) pi/2 (|r| near pi/4, where the error peaks), signed zeros and
    subnormals, the limit and its neighbours, beyond it, inf, NaN."""
    rng = np.random.default_rng(seed)
    big = np.finfo(dtype)
    sign = lambda count: rng.choice([-1.0, 1.0], count)   # noqa: E731
    ks = np.unique(np.concatenate([np.arange(1, 4097), rng.integers(1, 2 ** 19 + 1, 60000),
                                   [2 ** 19]]))
    mpmath.mp.prec = 200
    near = np.array([float(k * mpmath.pi / 2) for k in ks]).astype(dtype)   # round once more
    steps = [near]
    for d in (1, 2):                      # the neighbours, d ulps up and down
        up, down = near.copy(), near.copy()
        for _ in range(d):
            up, down = np.nextafter(up, dtype(np.inf)), np.nextafter(down, dtype(0))
        steps += [up, down]
    near = np.concatenate(steps)
    near = np.concatenate([near, -near])
    halves = np.array([float((k + mpmath.mpf(0.5)) * mpmath.pi / 2)
                       for k in ks[::4]]).astype(dtype)
    halves = np.concatenate([halves, np.nextafter(halves, dtype(np.inf)), -halves])   # |r| ~ pi/4
    tiny = big.smallest_subnormal
    limit = dtype(LIMIT)
    edge = [limit, np.nextafter(limit, dtype(0)), np.nextafter(limit, dtype(np.inf))]
    groups = {
        "uniform [-4, 4]": rng.uniform(-4, 4, 400000),
        "log-uniform to the limit": sign(300000) * np.exp2(rng.uniform(-40, np.log2(LIMIT),
                                                                       300000)),
        "near k pi/2": near,
        "near (k + 1/2) pi/2": halves,
        "the worst found by an exhaustive check": np.array(
            [float.fromhex("0x1.3f8a755f4a60ep+19"), float.fromhex("-0x1.e3e3f18e13773p+18")]),
        "zeros, subnormals": np.array([0.0, -0.0, tiny, -tiny, big.smallest_normal,
                                       -big.smallest_normal,
                                       *(sign(1000) * rng.uniform(1, 2 ** 20, 1000) * tiny)]),
        "the limit and its neighbours": np.array(edge + [-e for e in edge]),
        "beyond the limit": sign(20000) * np.exp2(rng.uniform(np.log2(LIMIT) + 1e-6,
                                                              np.log2(big.max), 20000)),
        "inf, nan": np.array([np.inf, -np.inf, np.nan, -np.nan]),
    }
    return {name: np.asarray(v, dtype=dtype) for name, v in groups.items()}


@pytest.fixture(scope="module", params=["double", "float"])
def lanes_run(request, tmp_path_factory):
    """The driver run on every argument: {group: (x, lane sin, lane cos, sin, cos, far)}, and
    the kernel's F per lane (fmatrix_lanes, fmatrix) on a mixed sample."""
    precision = request.param
    dtype = np.float64 if precision == "double" else np.float32
    work = tmp_path_factory.mktemp(f"sincos-{precision}")
    design = generator.design(generator.load_spec(EXAMPLES / "rolling_disc.toml"))
    files = codegen.render(design, precision)
    for name, text in files.items():
        (work / name).write_text(text)
    suffix = "" if precision == "double" else "f"
    (work / "t.c").write_text(DRIVER % {"p": "rolling_disc", "P": "ROLLING_DISC",
                                        "sin": "sin" + suffix, "cos": "cos" + suffix})
    subprocess.run(["cc", "-std=c99", *bindings.LANE_CFLAGS, "-DROLLING_DISC_OMP_SIMD",
                    *bindings.ARCHES[bindings.arch()], "-I", str(work), str(work / "t.c"),
                    "-lm", "-o", str(work / "t")], check=True)
    groups = arguments(dtype)
    x = np.concatenate(list(groups.values()))
    rng = np.random.default_rng(1)
    mixed = np.concatenate([rng.choice(x, 8000), groups["beyond the limit"][:500],
                            groups["inf, nan"], groups["the limit and its neighbours"]])
    mixed = rng.permutation(mixed)[: len(mixed) // 64 * 64]
    x.tofile(work / "x.bin")
    mixed.tofile(work / "z.bin")
    subprocess.run([str(work / "t"), str(work / "x.bin"), str(work / "y.bin"),
                    str(work / "z.bin"), str(work / "F.bin")], check=True)
    y = np.fromfile(work / "y.bin", dtype=dtype).reshape(5, len(x))
    out, at = {}, 0
    for name, v in groups.items():
        out[name] = (v, *y[:, at:at + len(v)])
        at += len(v)
    F = np.fromfile(work / "F.bin", dtype=dtype).reshape(len(mixed), 2, -1)
    return precision, float(dtype(LIMIT)), out, mixed, F


def test_over_a_million_arguments_within_one_ulp_of_libm(lanes_run):
    precision, limit, groups, _, _ = lanes_run
    total = same = 0
    report = []
    for name, (x, ls, lc, s, c, far) in groups.items():
        assert np.array_equal(far != 0, ~(np.abs(x) <= limit)), name   # the range, exactly
        inside = far == 0
        for lane, libm in ((ls, s), (lc, c)):
            d = ulps(lane[inside], libm[inside])
            assert d.max(initial=0) <= BOUND_LIBM, (name, x[inside][d.argmax()])
            total += d.size
            same += int((d == 0).sum())
        report.append(f"{name}: {inside.sum()} in range")
    assert total >= 2 * 10 ** 6          # sin and cos of more than 10^6 arguments each
    print(f"\n{precision}: {same / total:.5f} of {total} values identical to libm "
          f"(the rest 1 ulp apart); " + "; ".join(report))
    # the signed zeros keep their sign: sin(-0) = -0
    x, ls, *_ = groups["zeros, subnormals"]
    assert np.signbit(ls[:2]).tolist() == [False, True]


def test_below_one_ulp_of_the_exact_value(lanes_run):
    """mpmath at 200 bits on 3 x 10^4 arguments in range (every group, the nearest numbers to
    k pi/2 among them, where the reduction cancels most): the error in ulps of the exact value,
    the ulp of the result's precision."""
    precision, _, groups, _, _ = lanes_run
    rng = np.random.default_rng(2)
    mpmath.mp.prec = 200
    worst, count = 0.0, 0
    for name, (x, ls, lc, *_rest, far) in groups.items():
        pick = np.flatnonzero(far == 0)
        pick = rng.choice(pick, min(len(pick), 6000), replace=False) if len(pick) else pick
        for i in pick:
            a = mpmath.mpf(float(x[i]))
            for lane, exact in ((ls[i], mpmath.sin(a)), (lc[i], mpmath.cos(a))):
                unit = float(np.spacing(type(lane)(abs(float(exact))))) or float(
                    np.finfo(type(lane)).smallest_subnormal)
                err = float(abs(mpmath.mpf(float(lane)) - exact) / unit)
                assert err < BOUND_EXACT, (name, x[i], err)
                worst, count = max(worst, err), count + 1
    print(f"\n{precision}: largest error {worst:.3f} ulp of the exact value ({count} values)")
    assert count >= 3 * 10 ** 4


def test_the_kernel_takes_libm_where_the_lane_functions_do_not_reach(lanes_run):
    """fmatrix_lanes() (the disc's cos and sin of x3) against fmatrix() of the controller (libm)
    lane by lane, arguments of every group mixed in each block: bit for bit where an argument
    is beyond 2^19 pi/2, infinite or NaN (the lane recomputed with libm), within the bound
    elsewhere."""
    _, limit, _, mixed, F = lanes_run
    lanes, scalar = F[:, 0], F[:, 1]
    far = ~(np.abs(mixed) <= limit)
    assert far.sum() >= 500 and (~far).sum() >= 7000
    assert lanes[far].tobytes() == scalar[far].tobytes()
    finite = np.isfinite(scalar[~far])
    assert finite.all()
    assert ulps(lanes[~far], scalar[~far]).max() <= BOUND_LIBM
