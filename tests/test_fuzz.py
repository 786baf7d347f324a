"""libFuzzer on the generated C: fuzz_<name>.c against <name>_coefficients, _step and _safe_step,
and <name>_simulate_lanes against <name>_simulate_batch.

For both paper examples (double) and the float package of the rigid body, and every entry,
through the package's own `make fuzz` (clang, -fsanitize=fuzzer,address,undefined): the
committed regression corpus tests/data/fuzz/<example>/<entry>/ (NaN, Inf, denormals, boundary
states, a leaving and a staying state, ...) replays clean, a bounded fuzzing run (FUZZ_SECONDS,
at most FUZZ_RUNS executions) ends with exit 0 and no sanitizer report, and the corpus it leaves
reaches the OK path of the entry (decoded here and replayed through the bindings). The float
package replays the same corpus (its bytes decode to float32 bit patterns and box fractions). A
last test breaks the contract on purpose and checks that the harness aborts, so a harness that
checked nothing would fail it.

Without clang or its fuzzer runtime the tests skip and say so; with NHOA_GEN_REQUIRE_TARGETS=1
(CI) that is a failure. Executions per second and runs are printed (-s).
"""
from __future__ import annotations

import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

import generator
from generator import output
from generator.codegen import package as codegen
from generator.runtime.bindings import OK
from generator.symbolic.designer import sampling_box

from conftest import missing_tool

DATA = Path(__file__).resolve().parent / "data" / "fuzz"
NAMES = ("rigid_body", "rolling_disc")
CASES = [*((name, "double") for name in NAMES), ("rigid_body", "float")]   # (example, precision)
ENTRIES = ("coefficients", "step", "safe_step")
FUZZ_SECONDS = 10
FUZZ_RUNS = 3_000_000
REPORTS = re.compile(r"ERROR: (AddressSanitizer|LeakSanitizer|libFuzzer)|runtime error:|"
                     r"deadly signal|SUMMARY: ")


def need_fuzzer(tmp: Path) -> None:
    """Skip (locally) or fail (CI) without clang and a working libFuzzer/ASan/UBSan runtime."""
    problem = None
    if shutil.which("clang") is None or shutil.which("make") is None:
        problem = "missing clang or make (see .ci/run for the packages)"
    else:
        src = tmp / "probe.c"
        src.write_text("#include <stddef.h>\n#include <stdint.h>\n"
                       "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n);\n"
                       "int LLVMFuzzerTestOneInput(const uint8_t *d, size_t n)"
                       " { (void)d; (void)n; return 0; }\n")
        proc = subprocess.run(["clang", "-fsanitize=fuzzer,address,undefined", str(src), "-o",
                               str(tmp / "probe")], capture_output=True, text=True)
        if proc.returncode != 0:
            problem = f"clang cannot link a libFuzzer/ASan/UBSan binary: {proc.stderr[-300:]}"
    if problem:
        missing_tool(problem)


def package(design, where: Path, precision: str = "double") -> Path:
    return output.write(codegen.render(design, precision), where)


def decode(data: bytes, n: int, box: np.ndarray, dtype: type = np.float64
           ) -> tuple[np.ndarray, int] | None:
    """The harness's state_from() in numpy, for reals of ``dtype`` (float64 or float32): the
    state and the bytes it used."""
    size = np.dtype(dtype).itemsize
    if len(data) >= 1 + size * n and data[0] % 2 == 0:
        return np.frombuffer(data[1:1 + size * n], dtype=dtype).copy(), 1 + size * n
    if len(data) >= 1 + 4 * n and data[0] % 2 == 1:
        words = np.frombuffer(data[1:1 + 4 * n], dtype="<u4")
        lo, width = box[:, 0].astype(dtype), (box[:, 1] - box[:, 0]).astype(dtype)
        return lo + width * ((words >> 8).astype(dtype) * dtype(2.0 ** -24)), 1 + 4 * n
    return None


def statuses(ctl, entry: str, inputs: list[bytes], box: np.ndarray) -> list[int]:
    out = []
    for data in inputs:
        state = decode(data, ctl.n, box, ctl.dtype)
        if state is None:
            continue
        x, used = state
        second = decode(data[used:], ctl.n, box, ctl.dtype)     # the target, if bytes remain
        target = None if second is None else second[0]
        goal = (getattr(ctl.lib, f"{ctl.name}_target") if target is None
                else ctl.ffi.from_buffer(f"{ctl.name}_real[]", np.array(target, ctl.dtype)))
        xs = np.array(x, dtype=ctl.dtype)
        c = ctl.ffi.new(f"{ctl.name}_real *")
        a = np.zeros(ctl.n, dtype=ctl.dtype)
        buf = ctl.ffi.from_buffer(f"{ctl.name}_real[]", xs)
        fn = getattr(ctl.lib, f"{ctl.name}_{entry}")
        if entry == "safe_step":
            out.append(ctl.safe_step(xs, target=target)[3])
            continue
        out.append(fn(buf, goal, ctl.ffi.from_buffer(f"{ctl.name}_real[]", a))
                   if entry == "coefficients" else fn(buf, goal, c))
    return out


def final_stats(output: str) -> list[tuple[int, int]]:
    runs = [int(v) for v in re.findall(r"stat::number_of_executed_units:\s*(\d+)", output)]
    rates = [int(v) for v in re.findall(r"stat::average_exec_per_sec:\s*(\d+)", output)]
    return list(zip(runs, rates))


@pytest.mark.parametrize("name, precision", CASES)
def test_make_fuzz_finds_nothing_and_reaches_the_ok_paths(designs, name, precision, tmp_path):
    need_fuzzer(tmp_path)
    d = designs[name]
    pkg = package(d, tmp_path / name, precision)
    fuzz_dir = tmp_path / "fuzz-out"
    for entry in ENTRIES:
        shutil.copytree(DATA / name / entry, fuzz_dir / entry)
    # the committed regression corpus: every input once, through the harness binaries make builds
    build = subprocess.run(["make", *(f"fuzz_{name}_{entry}" for entry in ENTRIES)], cwd=pkg,
                           capture_output=True, text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    for entry in ENTRIES:
        files = sorted(str(p) for p in (DATA / name / entry).iterdir())
        assert len(files) >= 10
        replay = subprocess.run([f"./fuzz_{name}_{entry}", *files], cwd=pkg, capture_output=True,
                                text=True, timeout=120)
        assert replay.returncode == 0 and not REPORTS.search(replay.stderr), \
            f"{name} {entry} regression corpus:\n{replay.stderr[-3000:]}"
    # a bounded run of both harnesses
    run = subprocess.run(["make", "fuzz", f"FUZZ_SECONDS={FUZZ_SECONDS}", f"FUZZ_DIR={fuzz_dir}",
                          f"FUZZ_ARGS=-runs={FUZZ_RUNS} -print_final_stats=1 -seed=1"],
                         cwd=pkg, capture_output=True, text=True, timeout=20 * FUZZ_SECONDS)
    assert run.returncode == 0 and not REPORTS.search(run.stderr), run.stderr[-3000:]
    stats = final_stats(run.stderr)   # the entries', then the lanes' harness (no corpus)
    assert len(stats) == len(ENTRIES) + 1 and all(runs > 1000 for runs, _ in stats), stats
    for entry, (runs, rate) in zip((*ENTRIES, "lanes"), stats):
        print(f"\n{name} {precision} {entry}: {runs} runs, {rate} exec/s")
    assert not list(fuzz_dir.glob("*-crash-*")) and not list(fuzz_dir.glob("*-leak-*"))
    # the corpus left behind reaches OK (and, for step, the failure that is only step's)
    ctl = generator.build(d, precision)
    box = sampling_box(d.spec, d.symbolic)
    for entry in ENTRIES:
        inputs = [p.read_bytes() for p in (fuzz_dir / entry).iterdir()]
        seen = set(statuses(ctl, entry, inputs, box))
        assert OK in seen and len(seen) >= 3, (entry, seen)
        if entry == "step":
            assert 5 in seen, seen   # STEP_LEFT_FREE_SPACE


BREAKS = {   # entry: (file, code, broken code, the seed that must now abort); NAME = the prefix
    # the coefficients forget to refuse a non-finite x: NaN reaches the kernels
    "coefficients": ("NAME.c",
                     "    if (!all_finite(x, NAME_NX) || !all_finite(target, NAME_NX)) {\n"
                     "        return NAME_NONFINITE_INPUT;\n"
                     "    }\n    potential(x, target, P, beta);\n    smallest = min_of(",
                     "    potential(x, target, P, beta);\n    smallest = min_of(", "nan"),
    # the step writes x before it reports a substep outside the free space
    "step": ("NAME_sim.c",
             "    if (status == NAME_STEP_LEFT_FREE_SPACE) {\n        *min_clearance = smallest;\n",
             "    if (status == NAME_STEP_LEFT_FREE_SPACE) {\n        *min_clearance = smallest;\n"
             "        x[0] = y[0];\n", "leaving"),
    # the safe step reports the applied interval's clearance with the wrong sign
    "safe_step": ("NAME_sim.c", "    r->min_clearance = least;\n",
                  "    r->min_clearance = -least;\n", "x0"),
}


@pytest.mark.parametrize("entry", ENTRIES)
def test_the_harness_aborts_when_the_contract_is_broken(designs, entry, tmp_path):
    need_fuzzer(tmp_path)
    name = "rigid_body"
    pkg = package(designs[name], tmp_path / name)
    fname, old, new, seed = (s.replace("NAME_N", name.upper() + "_N")
                             .replace("NAME_S", name.upper() + "_S").replace("NAME", name)
                             for s in BREAKS[entry])
    path = pkg / fname
    text = path.read_text()
    assert text.count(old) == 1, f"{fname}: the code to break is not there once"
    path.write_text(text.replace(old, new))
    build = subprocess.run(["make", f"fuzz_{name}_{entry}"], cwd=pkg, capture_output=True,
                           text=True)
    assert build.returncode == 0, build.stderr[-2000:]
    replay = subprocess.run([f"./fuzz_{name}_{entry}", str(DATA / name / entry / seed)], cwd=pkg,
                            capture_output=True, text=True, timeout=120)
    assert replay.returncode != 0 and "deadly signal" in replay.stderr, replay.stderr[-2000:]


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("settings", [0, 1], ids=["plain", "safe step"])
def test_the_lanes_harness_aborts_when_the_lanes_differ_from_the_batch(designs, name, settings,
                                                                         tmp_path):
    """The lanes harness replays a free-space start clean, plain and with the safe step (the
    disc's harness with libm's sin and cos in the lanes, -D<P>_LANES_LIBM, so bit for bit too),
    and aborts once the lanes broadcast a wrong target (every lane's P and a(x) then differ from
    the batch's)."""
    need_fuzzer(tmp_path)
    from generator.tools import sweep
    d = designs[name]
    start = sweep.sample_starts(d, 1, seed=3)[0]
    seed = tmp_path / "seed"
    seed.write_bytes(bytes([settings, 2, 0]) + np.asarray(start, "<f8").tobytes())   # 2 intervals
    for broken in (False, True):
        pkg = package(d, tmp_path / f"{name}-{broken}")
        if broken:
            path = pkg / f"{name}_lanes.c"
            old = "xstar[i][l] = params->target[i];"
            text = path.read_text()
            assert text.count(old) == 1
            path.write_text(text.replace(old, "xstar[i][l] = params->target[0];"))
        build = subprocess.run(["make", f"fuzz_{name}_lanes"], cwd=pkg, capture_output=True,
                               text=True)
        assert build.returncode == 0, build.stderr[-2000:]
        replay = subprocess.run([f"./fuzz_{name}_lanes", str(seed)], cwd=pkg,
                                capture_output=True, text=True, timeout=120)
        aborted = replay.returncode != 0 and "deadly signal" in replay.stderr
        clean = replay.returncode == 0 and not REPORTS.search(replay.stderr)
        assert aborted if broken else clean, replay.stderr[-2000:]
