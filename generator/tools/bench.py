"""``nhoa-gen bench``: the generated simulator against what a user would write instead.

In one process run, N pi_eps intervals from x0 with the spec's SUBSTEPS, by

1. ``ours``: the generated C, ``<name>_simulate`` called once through the bindings;
2. ``casadi_vm``: a CasADi user's straightforward version, one SX Function for a whole interval
   (the coefficients ``a = -gamma solve(F, grad P)`` at its start, RK4 unrolled over the
   substeps, the clearance at every substep), called once per interval from Python;
3. ``casadi_codegen``: the same Function exported by CasADi's code generator, compiled with the
   compiler and flags of ours (``bindings.CFLAGS``, through cffi) and called in a C loop;
4. ``reference``: the sympy/numpy reference (:class:`generator.reference.Reference`);
5. ``scipy``: ``solve_ivp`` (RK45, rtol 1e-8, atol 1e-10) on the sampled system, interval by
   interval (skipped when scipy is not installed);

and the ``lanes`` row: ``<name>_simulate_lanes`` on LANES copies of x0 against the scalar
``<name>_simulate_batch`` on the same starts, in the same rounds (its ``ratio_to_batch`` is the
trajectories per second of the lanes over the batch's; the outcomes must be equal bit for bit,
or where the lane kernels compute sin/cos with lane_sin/lane_cos follow the same course with
end states within ``LANES_TOLERANCE``).

Wall times are medians of several repeats; ``ns_per_substep`` divides by ``intervals *
SUBSTEPS`` (for scipy too, whose adaptive steps are not RK4 substeps) and ``ratio_to_ours`` by
our wall time. ``ops_per_substep`` counts the arithmetic operations of the interval's SX graph
after common subexpression elimination, per substep: the lower bound on the work. Where valgrind
is installed, callgrind counts the machine instructions per substep of the two compiled versions
(two runs of different lengths, subtracted, so that start-up cancels).
"""
from __future__ import annotations

import hashlib
import logging
import os
import platform
import shutil
import statistics
import subprocess
import sys
import sysconfig
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import casadi as ca
import numpy as np

from ..runtime import bindings
from ..codegen import package as codegen
from ..symbolic.designer import Design
from .simulate import rk4_step

log = logging.getLogger(__name__)

BACKENDS = ("ours", "casadi_vm", "casadi_codegen", "reference", "scipy")
#: how far each backend's final state may be from ours (relative, norm-wise). The CasADi
#: versions and the reference run the same RK4 on the same grid: round-off only. scipy solves
#: the ODE to rtol 1e-8 while ours carries RK4's truncation error: SUBSTEPS and 2 SUBSTEPS
#: agree to 1e-3 of the displacement (verify's "substeps" check), so 1e-3 of |x| bounds it.
TOLERANCE = {"casadi_vm": 1e-8, "casadi_codegen": 1e-8, "reference": 1e-8, "scipy": 1e-3}
#: the lanes' end states against the scalar batch's where the lane kernels compute sin and cos
#: with lane_sin/lane_cos (within 1 ulp of libm): relative to max(1, |x|), as CasADi's backends
LANES_TOLERANCE = 1e-8
WARNING = ("wall times are noisy (other processes, frequency scaling, caches): compare the "
           "ratios, measured in the same run, and the instruction counts, which repeat")
SCIPY = {"method": "RK45", "rtol": 1e-8, "atol": 1e-10}


@dataclass
class Result:
    """One backend's run: its median wall time and where it ended."""

    wall_s: float | None
    runs: int = 0
    final_x: list[float] | None = None
    intervals: int = 0
    status: str = "ok"
    extra: dict[str, Any] = field(default_factory=dict)


# -- timing ---------------------------------------------------------------------------------
#: one run of a backend: (final state, intervals completed, status text)
Run = Callable[[], tuple[np.ndarray, int, str]]


def timed(runs: dict[str, Run], repeats: int, budget_s: float, min_s: float = 0.2,
          max_runs: int = 2000) -> dict[str, Result]:
    """Median wall times, the backends taking turns: each round runs every backend that still
    needs runs once, so that a burst of load elsewhere on the machine hits all of them alike.
    A backend needs at least ``repeats`` runs and ``min_s`` seconds in all (short runs are
    repeated more, up to ``max_runs``), and stops once it has spent ``budget_s``."""
    times: dict[str, list[float]] = {name: [] for name in runs}
    last: dict[str, tuple[np.ndarray, int, str]] = {}

    def wants(name: str) -> bool:
        done, spent = len(times[name]), sum(times[name])
        if done == 0:
            return True
        if spent > budget_s or done >= max_runs:
            return False
        return done < repeats or spent < min_s

    while any(wants(name) for name in runs):
        for name, run in runs.items():
            if wants(name):
                start = time.perf_counter()
                last[name] = run()
                times[name].append(time.perf_counter() - start)
    return {name: Result(statistics.median(times[name]), len(times[name]),
                         [float(v) for v in last[name][0]], last[name][1], last[name][2])
            for name in runs}


def compiler() -> str:
    """The C compiler cffi uses (``sysconfig``'s CC), else ``cc``."""
    cc = (sysconfig.get_config_var("CC") or "cc").split()[0]
    return cc if shutil.which(cc) else "cc"


def compile_objects(sources: list[Path], include: Path, outdir: Path) -> tuple[list[Path], float]:
    """``CC -std=c99 -O2 -fPIC -c`` (our flags, ``bindings.CFLAGS``, as cffi uses them) over
    ``sources``: the object files and the wall time."""
    objects = []
    start = time.perf_counter()
    for src in sources:
        obj = outdir / (src.stem + ".o")
        subprocess.run([compiler(), *bindings.CFLAGS, "-fPIC", "-I", str(include), "-c",
                        str(src), "-o", str(obj)], check=True, capture_output=True)
        objects.append(obj)
    return objects, time.perf_counter() - start


# -- the CasADi user's interval ------------------------------------------------------------------
def casadi_interval(design: Design, cse: bool = False) -> ca.Function:
    """One pi_eps interval as a single SX Function ``x -> (x(t_j + eps), min clearance)``.

    Written as a CasADi user would: ``a = -gamma solve(F, grad P)`` at x, then SUBSTEPS RK4
    steps unrolled, the controls at the numeric stage times (CasADi folds their sines and
    cosines into constants) and ``min_j beta_j`` at the start and at every substep state.
    ``cse`` asks CasADi to eliminate common subexpressions (the Function option ``cse``).
    """
    sym = design.symbolic
    n, N = design.n, design.substeps
    h = design.epsilon / N
    x = ca.SX.sym("x", n)
    F = ca.substitute(sym.F, sym.x, x)
    grad = ca.substitute(sym.grad_P, sym.x, x)
    a = -design.gamma * ca.solve(F, grad)

    def xdot(state: ca.SX, tau: float) -> ca.SX:
        return sym.dynamics_fun(state, sym.control_fun(tau, a))

    y = x
    clearance = ca.mmin(sym.betas_fun(x))
    for k in range(N):
        y = rk4_step(xdot, y, k * h, h)
        clearance = ca.fmin(clearance, ca.mmin(sym.betas_fun(y)))
    return ca.Function("interval", [x], [y, clearance], {"cse": True} if cse else {})


def operations(fun: ca.Function) -> int:
    """Arithmetic operations of an SX Function (no inputs, outputs or constants)."""
    skip = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST}
    return sum(fun.instruction_id(k) not in skip for k in range(fun.n_instructions()))


def ops_per_substep(design: Design) -> float:
    """The lower bound: operations of one interval's SX graph after CSE, per substep."""
    return operations(casadi_interval(design, cse=True)) / design.substeps


DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>

#include "interval.h"

#define NX %(n)d

/* The CasADi user's C loop: the generated interval function once per interval, stopping at
 * the first interval whose clearance is not positive. Returns 0, or 5 (left the free space). */
int bench_run(double *x, long intervals, double *min_clearance, long *completed)
{
    const casadi_real *arg[interval_SZ_ARG + 1];
    casadi_real *res[interval_SZ_RES + 1];
    casadi_int iw[interval_SZ_IW + 1];
    casadi_real w[interval_SZ_W + 1];
    double y[NX], clearance, smallest = 1e300;
    long j;
    int i;
    for (j = 0; j < intervals; ++j) {
        arg[0] = x;
        res[0] = y;
        res[1] = &clearance;
        interval(arg, res, iw, w, 0);
        smallest = clearance < smallest ? clearance : smallest;
        if (!(clearance > 0)) {
            break;
        }
        for (i = 0; i < NX; ++i) x[i] = y[i];
    }
    *min_clearance = smallest;
    *completed = j;
    return j == intervals ? 0 : 5;
}

#ifdef BENCH_MAIN
int main(int argc, char **argv)
{
    double x[NX] = { %(x0)s }, clearance;
    long completed, intervals = argc > 1 ? strtol(argv[1], NULL, 10) : 1;
    int i, status = bench_run(x, intervals, &clearance, &completed);
    printf("%%ld of %%ld intervals: %%d\nx =", completed, intervals, status);
    for (i = 0; i < NX; ++i) printf(" %%.17g", x[i]);
    printf("\n");
    return status;
}
#endif
"""


@dataclass
class CasadiCodegen:
    """The CasADi-generated interval, compiled: a cffi module and a callgrind binary."""

    source: Path            # interval.c
    source_bytes: int
    compile_s: float
    module: Any
    binary: Path | None


def build_casadi_codegen(fun: ca.Function, design: Design, workdir: Path,
                         with_binary: bool) -> CasadiCodegen:
    """Export ``fun`` with CasADi's code generator and compile it with our compiler and flags."""
    workdir.mkdir(parents=True, exist_ok=True)
    cwd = os.getcwd()
    os.chdir(workdir)
    try:
        fun.generate("interval.c", {"with_header": True, "casadi_real": "double"})
    finally:
        os.chdir(cwd)
    source = workdir / "interval.c"
    driver = DRIVER % {"n": design.n, "x0": ", ".join(repr(float(v)) for v in design.spec.x0)}
    (workdir / "driver.c").write_text(driver)
    (obj,), compile_s = compile_objects([source], workdir, workdir)
    import cffi

    key = hashlib.sha256(source.read_bytes() + driver.encode()).hexdigest()[:16]
    name = f"_nhoa_bench_{design.name}_{key}"
    ffi = cffi.FFI()
    ffi.cdef("int bench_run(double *x, long intervals, double *min_clearance, long *completed);")
    ffi.set_source(name, driver, extra_objects=[str(obj)], include_dirs=[str(workdir)],
                   extra_compile_args=bindings.CFLAGS, libraries=["m"])
    ffi.compile(tmpdir=str(workdir / "build"), verbose=False)
    module = _load(workdir / "build", name)
    binary = None
    if with_binary:
        main = workdir / "main.c"
        main.write_text("#define BENCH_MAIN\n" + driver)
        binary = link([obj], [main], workdir, workdir / "bench_interval")
    size = source.stat().st_size + (workdir / "interval.h").stat().st_size
    return CasadiCodegen(source, size, compile_s, module, binary)


def _load(build: Path, name: str) -> Any:
    candidates = sorted(build.glob(name + "*.so")) + sorted(build.glob(name + "*.pyd"))
    return bindings._load(candidates[0], name)          # the one cffi module loader


# -- C-side timing of one package -----------------------------------------------------------------
TIMING = r"""
#define _POSIX_C_SOURCE 199309L
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

#include "%(p)s.h"

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* ns per call of coefficients(x0) (20 calls for every call of step) and step(x0), and per
 * substep of simulate(x0, intervals), each the best of `rounds` timings; argv[4] selects what
 * runs (1 coefficients, 2 step, 4 simulate: 7 all). */
int main(int argc, char **argv)
{
    const %(p)s_real x0[%(P)s_NX] = { %(x0)s };
    %(p)s_real x[%(P)s_NX], a[%(P)s_NX], clearance, sink = 0;
    long calls = argc > 1 ? strtol(argv[1], NULL, 10) : 1000, c;
    %(p)s_count intervals = argc > 2 ? (%(p)s_count)strtol(argv[2], NULL, 10) : 100;
    %(p)s_count completed = 0;
    int rounds = argc > 3 ? atoi(argv[3]) : 5, what = argc > 4 ? atoi(argv[4]) : 7, r, i;
    int status[3] = {0, 0, 0};
    double best[3] = {1e300, 1e300, 1e300}, t;
    for (r = 0; r < rounds; ++r) {
        t = now();
        for (c = 0; c < 20 * calls && (what & 1); ++c) {
            status[0] |= %(p)s_coefficients(x0, %(p)s_target, a);
            sink += a[0];
        }
        t = (now() - t) / 20;
        best[0] = t < best[0] ? t : best[0];
        t = now();
        for (c = 0; c < calls && (what & 2); ++c) {
            for (i = 0; i < %(P)s_NX; ++i) x[i] = x0[i];
            status[1] |= %(p)s_step(x, %(p)s_target, &clearance);
            sink += x[0];
        }
        t = now() - t;
        best[1] = t < best[1] ? t : best[1];
        for (i = 0; i < %(P)s_NX; ++i) x[i] = x0[i];
        t = now();
        if (what & 4) {
            status[2] = %(p)s_simulate(x, %(p)s_target, intervals, NULL, &clearance,
                                       &completed);
        }
        t = now() - t;
        best[2] = t < best[2] ? t : best[2];
    }
    printf("coefficients_ns %%.6g\nstep_ns %%.6g\nsubstep_ns %%.6g\n"
           "coefficients_status %%d\nstep_status %%d\nsimulate_status %%d\n"
           "completed %%ld\nsink %%g\n",
           1e9 * best[0] / (double)calls, 1e9 * best[1] / (double)calls,
           completed ? 1e9 * best[2] / ((double)completed * %(P)s_SUBSTEPS) : 0.0,
           status[0], status[1], status[2], (long)completed, (double)sink);
    return 0;
}
"""


def _timing_binary(design: Design, files: dict[str, str] | None, workdir: Path) -> Path:
    files = files or codegen.render(design, "double")
    p = design.name
    for fname, text in files.items():
        (workdir / fname).write_text(text)
    (workdir / "timing.c").write_text(TIMING % {
        "p": p, "P": p.upper(), "x0": ", ".join(repr(float(v)) for v in design.spec.x0)})
    return link([], [workdir / f"{p}.c", workdir / f"{p}_sim.c", workdir / "timing.c"], workdir,
                workdir / "timing")


def time_package(design: Design, calls: int = 1000, intervals: int = 100, rounds: int = 5,
                 files: dict[str, str] | None = None) -> dict[str, float]:
    """Time the generated C in C (no Python in the loop): ns per ``coefficients(x0)`` call
    (``20 calls`` of them), per ``step(x0)`` call (``calls``) and per substep of
    ``simulate(x0, intervals)`` (over the intervals it completed), each the best of
    ``rounds``; with the statuses they returned."""
    with tempfile.TemporaryDirectory(prefix="nhoa-time-") as tmp:
        binary = _timing_binary(design, files, Path(tmp))
        out = subprocess.run([str(binary), str(calls), str(intervals), str(rounds)],
                             capture_output=True, text=True, check=True).stdout
    values = dict(line.split() for line in out.splitlines())
    del values["sink"]
    return {k: float(v) if k.endswith("_ns") else int(v) for k, v in values.items()}


def count_package(design: Design, files: dict[str, str] | None = None
                  ) -> dict[str, float | None]:
    """Machine instructions per ``coefficients(x0)`` and per ``step(x0)`` call, counted by
    callgrind (two call counts, subtracted); None without valgrind. Repeatable where wall
    times are not."""
    valgrind = shutil.which("valgrind")
    if not valgrind:
        return {"coefficients_instructions": None, "step_instructions": None}

    def total(binary: Path, calls: int, what: int) -> int:
        proc = subprocess.run([valgrind, "--tool=callgrind", "--callgrind-out-file=/dev/null",
                               str(binary), str(calls), "1", "1", str(what)],
                              capture_output=True, text=True, check=True)
        return int([s for s in proc.stderr.splitlines() if "Collected" in s][-1].split()[-1])

    with tempfile.TemporaryDirectory(prefix="nhoa-count-") as tmp:
        binary = _timing_binary(design, files, Path(tmp))
        coefficients = (total(binary, 60, 1) - total(binary, 10, 1)) / (20 * 50)
        step = (total(binary, 12, 2) - total(binary, 2, 2)) / 10
    return {"coefficients_instructions": coefficients, "step_instructions": step}


# -- callgrind --------------------------------------------------------------------------------
def instructions(binary: Path, short: int, long: int, substeps: int) -> float | None:
    """Machine instructions per substep: callgrind's totals of ``binary long`` and ``binary
    short`` (intervals), subtracted, per substep; None without valgrind."""
    valgrind = shutil.which("valgrind")
    if not valgrind or long <= short:
        return None
    totals = []
    for count in (short, long):
        proc = subprocess.run([valgrind, "--tool=callgrind", "--callgrind-out-file=/dev/null",
                               str(binary), str(count)], capture_output=True, text=True)
        line = [s for s in proc.stderr.splitlines() if "Collected" in s]
        if not line:
            return None
        totals.append(int(line[-1].split()[-1]))
    return (totals[1] - totals[0]) / ((long - short) * substeps)


def link(objects: list[Path], sources: list[Path], include: Path, binary: Path) -> Path:
    """A program from object files and sources, with our compiler and flags."""
    subprocess.run([compiler(), *bindings.CFLAGS, "-I", str(include), *map(str, sources),
                    *map(str, objects), "-lm", "-o", str(binary)], check=True,
                   capture_output=True)
    return binary


# -- the backends ---------------------------------------------------------------------------------
def ours_run(design: Design, x0: np.ndarray, intervals: int) -> Run:
    """``<name>_simulate`` through the bindings, once for all intervals."""
    ctl = bindings.build(design, "double")

    def run() -> tuple[np.ndarray, int, str]:
        traj, _, done, status = ctl.run(x0, intervals)
        return traj[-1], done, "ok" if status == bindings.OK else bindings.STATUS[status]
    return run


def batch_runs(design: Design, x0: np.ndarray, intervals: int
               ) -> tuple[dict[str, Run], int, dict[str, Any]]:
    """The scalar batch and the lanes on LANES copies of x0: the two runs, the lane count and
    how their outcomes compare (:func:`lanes_compared`)."""
    ctl = bindings.build(design, "double")
    lanes = int(ctl.manifest["lanes"])
    starts = np.tile(x0, (lanes, 1))

    def run(vectorized: bool) -> Run:
        def once() -> tuple[np.ndarray, int, str]:
            out = ctl.simulate_batch(starts, intervals, lanes=vectorized)
            status = int(out["status"][0])
            return (out["x"][0], int(out["completed"][0]),
                    "ok" if status == bindings.OK else bindings.STATUS[status])
        return once
    one, two = (ctl.simulate_batch(starts, intervals, lanes=v) for v in (False, True))
    return ({"batch": run(False), "lanes": run(True)}, lanes,
            lanes_compared(one, two, bool(ctl.manifest["lanes_bit_for_bit"])))


def lanes_compared(batch: dict[str, np.ndarray], lanes: dict[str, np.ndarray],
                   bit_for_bit: bool) -> dict[str, Any]:
    """``bit_for_bit`` (the outcomes' bytes equal), ``end_state_diff`` (the largest difference
    of an end-state coordinate, relative to max(1, |x|)), ``same_course`` (the statuses,
    completed intervals and attempts equal, the same end states finite) and ``agrees``: bit for
    bit where the manifest promises it (``bit_for_bit``, no lane_sin/lane_cos), else the same
    course with end states within :data:`LANES_TOLERANCE`."""
    bits = all(np.array_equal(batch[k].view(np.uint8), lanes[k].view(np.uint8)) for k in batch)
    finite = np.isfinite(batch["x"])
    course = all(np.array_equal(batch[k], lanes[k]) for k in ("status", "completed", "attempts"))
    course = course and np.array_equal(finite, np.isfinite(lanes["x"]))
    gap = np.abs(batch["x"][finite] - lanes["x"][finite]) / np.maximum(
        1.0, np.abs(batch["x"][finite]))
    diff = float(gap.max(initial=0.0))
    return {"bit_for_bit": bits, "end_state_diff": diff, "same_course": course,
            "agrees": bits if bit_for_bit else course and diff <= LANES_TOLERANCE}


def casadi_vm_run(fun: ca.Function, x0: np.ndarray, intervals: int) -> Run:
    """The interval Function on CasADi's SX virtual machine, once per interval from Python."""
    def run() -> tuple[np.ndarray, int, str]:
        x = ca.DM(x0)
        for j in range(intervals):
            y, clearance = fun(x)
            if not float(clearance) > 0:
                return np.array(x).ravel(), j, "left the free space"
            x = y
        return np.array(x).ravel(), intervals, "ok"
    return run


def casadi_codegen_run(built: CasadiCodegen, x0: np.ndarray, intervals: int) -> Run:
    """CasADi's generated interval in the C loop of ``DRIVER``, one call for all intervals."""
    ffi, lib = built.module.ffi, built.module.lib
    clearance, done = ffi.new("double *"), ffi.new("long *")

    def run() -> tuple[np.ndarray, int, str]:
        x = np.array(x0, dtype=float)
        status = lib.bench_run(ffi.from_buffer("double[]", x), intervals, clearance, done)
        return x, int(done[0]), "ok" if status == 0 else "left the free space"
    return run


def reference_run(design: Design, x0: np.ndarray, intervals: int) -> Run:
    """The sympy/numpy reference through :func:`generator.simulate.simulate`."""
    from ..checks.reference import Reference
    from .simulate import simulate

    ref = Reference(design)

    def run() -> tuple[np.ndarray, int, str]:
        traj = simulate(design, ref, x0, intervals)
        return traj.x[-1], traj.intervals, traj.status
    return run


def scipy_run(design: Design, x0: np.ndarray, intervals: int) -> Run | None:
    """``solve_ivp`` on each interval, a held at a(x_j) (the reference's a, controls and
    fields); None when scipy is not installed."""
    try:
        from scipy.integrate import solve_ivp
    except ImportError:
        return None
    from ..checks.reference import Reference

    ref = Reference(design)
    eps = design.epsilon

    def run() -> tuple[np.ndarray, int, str]:
        x = np.array(x0, dtype=float)
        for j in range(intervals):
            a = ref.coefficients(x)
            sol = solve_ivp(lambda t, y: ref.dynamics(y, ref.control(t, a)), (0.0, eps), x,
                            **SCIPY)
            if sol.status != 0:
                return x, j, f"solve_ivp: {sol.message}"
            x = sol.y[:, -1]
        return x, intervals, "ok"
    return run


# -- the whole bench ------------------------------------------------------------------------------
def machine() -> str:
    """An lscpu-style line: CPU model, logical CPUs, OS, compiler, Python."""
    model = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        cc = subprocess.run([compiler(), "--version"], capture_output=True, text=True,
                            check=True).stdout.splitlines()[0]
    except (OSError, subprocess.CalledProcessError, IndexError):
        cc = compiler()
    return (f"{model}, {os.cpu_count()} logical CPUs, {platform.system()} "
            f"{platform.release()}, {cc}, Python {platform.python_version()}, "
            f"CasADi {ca.__version__}")  # type: ignore[attr-defined]  # not in casadi's stubs


def bench(design: Design, intervals: int = 200, repeats: int = 5, budget_s: float = 3.0,
          callgrind: bool = True, cse: bool = False,
          ) -> "BenchResult":
    """Run the five backends on ``intervals`` intervals from the spec's x0, and the lanes
    against the scalar batch (the stages are logged at INFO)."""
    say = log.info
    x0 = np.array(design.spec.x0, dtype=float)
    N = design.substeps
    with tempfile.TemporaryDirectory(prefix="nhoa-bench-") as tmp:
        work = Path(tmp)
        say("ours: building the generated C")
        ours_fn = ours_run(design, x0, intervals)
        _, done, status = ours_fn()
        if done < intervals:
            say(f"ours stopped after {done} intervals ({status}): all run {done} intervals")
            intervals = done
            ours_fn = ours_run(design, x0, intervals)
        say("casadi: building the interval's SX Function")
        start = time.perf_counter()
        fun = casadi_interval(design, cse=cse)
        build_s = time.perf_counter() - start
        say("casadi_codegen: generating and compiling the interval")
        built = build_casadi_codegen(fun, design, work / "casadi", callgrind)
        fast = {"ours": ours_fn, "casadi_vm": casadi_vm_run(fun, x0, intervals),
                "casadi_codegen": casadi_codegen_run(built, x0, intervals)}
        for run in fast.values():
            run()                                   # load, warm up
        say(f"timing ours, casadi_vm, casadi_codegen ({repeats} rounds)")
        results = timed(fast, repeats, budget_s)
        results["casadi_vm"].extra["build_s"] = build_s
        results["casadi_codegen"].extra.update(source_bytes=built.source_bytes,
                                               compile_s=built.compile_s)
        say("timing the reference")
        results.update(timed({"reference": reference_run(design, x0, intervals)}, repeats,
                             budget_s))
        scipy_fn = scipy_run(design, x0, intervals)
        if scipy_fn is None:
            results["scipy"] = Result(None, status="skipped (scipy not installed)")
        else:
            say("timing scipy")
            results.update(timed({"scipy": scipy_fn}, repeats, budget_s))
            results["scipy"].extra["solver"] = dict(SCIPY)
        say("timing the scalar batch and the lanes")
        runs, count, compared = batch_runs(design, x0, intervals)
        pair = timed(runs, repeats, budget_s)
        lane = pair["lanes"]
        lane.extra.update(lanes=count, **compared, ratio_to_batch=(
            None if not lane.wall_s or pair["batch"].wall_s is None
            else pair["batch"].wall_s / lane.wall_s), batch_wall_s=pair["batch"].wall_s)
        ours = results["ours"]

        files = codegen.render(design, "double")
        p = design.name
        pkg = work / "ours"
        pkg.mkdir()
        for fname, text in files.items():
            (pkg / fname).write_text(text)
        ours.extra["source_bytes"] = sum(len(files[f].encode()) for f in
                                         (f"{p}.h", f"{p}_controls.h", f"{p}.c", f"{p}_sim.c"))
        objects, ours.extra["compile_s"] = compile_objects([pkg / f"{p}.c", pkg / f"{p}_sim.c"],
                                                           pkg, pkg)

        counted: dict[str, float | None] = {"ours": None, "casadi_codegen": None}
        if callgrind and shutil.which("valgrind") and intervals >= 2:
            say("callgrind")
            long = min(intervals, 100)
            short = max(1, long // 4)
            # the package's example program: simulates x0 for argv[1] intervals
            binary = link(objects, [pkg / f"main_{p}.c"], pkg, pkg / f"main_{p}")
            counted["ours"] = instructions(binary, short, long, N)
            if built.binary is not None:
                counted["casadi_codegen"] = instructions(built.binary, short, long, N)
    ops = ops_per_substep(design)
    return BenchResult(design.name, intervals, N, results, ops, counted, cse, machine(),
                       time.strftime("%Y-%m-%d"), lane)


@dataclass(frozen=True)
class BenchResult:
    """What ``bench`` shows: every backend's run (:class:`Result`), the lanes against the scalar
    batch, the graph's operations and the instruction counts per substep, as ``to_json()`` and
    ``summary()`` (a table)."""

    name: str
    intervals: int
    substeps: int
    results: dict[str, Result]
    ops_per_substep: float
    counted: dict[str, float | None]        # callgrind's instructions per substep
    cse: bool
    machine: str
    date: str
    lanes: Result | None = None             # the lanes row (its extra: against the batch)

    @property
    def agree(self) -> bool:
        """Every backend that ran ends where ours does (within its :data:`TOLERANCE`), and the
        lanes' outcomes are the scalar batch's (bit for bit, or with lane_sin/lane_cos the same
        course within :data:`LANES_TOLERANCE`: :func:`lanes_compared`)."""
        lanes_agree = self.lanes is None or bool(self.lanes.extra.get("agrees"))
        return self._entries()[1] and lanes_agree

    def _entries(self) -> tuple[dict[str, dict[str, Any]], bool]:
        N, intervals = self.substeps, self.intervals
        ours = self.results["ours"]
        reference_x = np.array(ours.final_x, dtype=float)
        out: dict[str, dict[str, Any]] = {}
        agree = True
        for name in BACKENDS:
            r = self.results[name]
            entry = self._entry(r, ours, N, intervals)
            if name != "ours" and r.final_x is not None:
                diff = float(np.linalg.norm(np.array(r.final_x) - reference_x)
                             / max(float(np.linalg.norm(reference_x)), 1e-300))
                entry["rel_diff_to_ours"] = diff
                entry["tolerance"] = TOLERANCE[name]
                entry["agrees"] = bool(diff <= TOLERANCE[name] and r.intervals == intervals)
                agree = agree and entry["agrees"]
            if name in self.counted:
                entry["instructions_per_substep"] = self.counted[name]
            entry.update(r.extra)
            out[name] = entry
        return out, agree

    @staticmethod
    def _entry(r: Result, ours: Result, N: int, intervals: int) -> dict[str, Any]:
        return {
            "wall_s": r.wall_s,
            "ns_per_substep": None if r.wall_s is None else
            r.wall_s / (max(intervals, 1) * N) * 1e9,
            "ratio_to_ours": None if r.wall_s is None or not ours.wall_s else
            r.wall_s / ours.wall_s,
            "runs": r.runs, "intervals": r.intervals, "status": r.status,
            "final_x": r.final_x,
        }

    def to_json(self) -> dict[str, Any]:
        out, agree = self._entries()
        ops, ours_ops = self.ops_per_substep, self.counted.get("ours")
        return {
            "name": self.name, "intervals": self.intervals, "substeps": self.substeps,
            "results": out, "ops_per_substep": ops,
            "instructions_per_substep": ours_ops,
            "instructions_per_op": None if ours_ops is None else ours_ops / ops,
            "source_bytes": {"ours": out["ours"]["source_bytes"],
                             "casadi_codegen": out["casadi_codegen"]["source_bytes"]},
            "compile_s": {"ours": out["ours"]["compile_s"],
                          "casadi_codegen": out["casadi_codegen"]["compile_s"]},
            "casadi_cse": self.cse, "agree": agree, "machine": self.machine,
            "date": self.date, "warning": WARNING,
        } | ({} if self.lanes is None else {"lanes": {
            "wall_s": self.lanes.wall_s, "runs": self.lanes.runs, **self.lanes.extra}})

    def summary(self) -> list[str]:
        """The report as a table, one backend a line."""
        return _table(self.to_json())


def _table(result: dict[str, Any]) -> list[str]:
    r = result["results"]
    lines = [f"{result['name']}: {result['intervals']} intervals of {result['substeps']} RK4 "
             f"substeps from x0 ({result['machine']})",
             f"  {'backend':<15} {'wall s':>10} {'ns/substep':>12} {'ratio_to_ours':>14} "
             f"{'instr/substep':>14}  final state vs ours"]
    for name in BACKENDS:
        e = r[name]
        if e["wall_s"] is None:
            lines.append(f"  {name:<15} {e['status']}")
            continue
        instr = e.get("instructions_per_substep")
        agree = ("" if name == "ours" else
                 f"{e['rel_diff_to_ours']:.1e} {'ok' if e['agrees'] else 'DIFFERS'}")
        lines.append(f"  {name:<15} {e['wall_s']:>10.4g} {e['ns_per_substep']:>12.4g} "
                     f"{e['ratio_to_ours']:>14.4g} "
                     f"{'-' if instr is None else format(instr, '.0f'):>14}  {agree}"
                     + ("" if e["status"] == "ok" else f"  ({e['status']})"))
    lane = result.get("lanes")
    if lane:
        ratio = lane["ratio_to_batch"]
        wall = lane["wall_s"]
        lines.append(f"  {'lanes':<15} {'-' if wall is None else format(wall, '.4g'):>10} "
                     f"{lane['lanes']} trajectories at once: "
                     f"{'-' if ratio is None else format(ratio, '.3g')}x the trajectories per "
                     "second of the scalar batch ("
                     + ("bit for bit" if lane["bit_for_bit"] else
                        "the same course, end states within "
                        f"{lane['end_state_diff']:.1e} (lane_sin/lane_cos)" if lane["agrees"]
                        else "OUTCOMES DIFFER") + ")")
    ops = result["ops_per_substep"]
    instr = result["instructions_per_substep"]
    lines.append(f"  operations per substep in the expression graph (after CSE): {ops:.1f}"
                 + ("" if instr is None else
                    f"; ours executes {instr:.0f} machine instructions per substep "
                    f"({instr / ops:.2f} per operation)"))
    lines.append(f"  source: ours {result['source_bytes']['ours']} bytes, compiled in "
                 f"{result['compile_s']['ours']:.2f} s; CasADi's "
                 f"{result['source_bytes']['casadi_codegen']} bytes, compiled in "
                 f"{result['compile_s']['casadi_codegen']:.2f} s")
    if not result["agree"]:
        lines.append("  note: some backend does not end where ours does; trajectories that pass "
                     "near a saddle of P separate by round-off over long runs (README, 'What to "
                     "expect'): compare over fewer --intervals")
    lines.append(f"  warning: {result['warning']}")
    return lines


if __name__ == "__main__":  # pragma: no cover
    sys.exit("use: nhoa-gen bench SPEC")
