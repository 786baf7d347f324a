"""Embedded targets and analysis tools: both paper examples cross-compiled for Cortex-M4F and
Cortex-M3, run under QEMU and compared with the host (``nhoa-gen target-test``); the size and
stack report; the symbols of the ARM objects; a fault on the target ends the run; cppcheck over
the generated C; the example program under valgrind and under clang's ASan and UBSan; the
generated README's "On a microcontroller" section.

Without the tools the tests skip and say which are missing; with NHOA_GEN_REQUIRE_TARGETS=1
(set by .ci/run) a missing tool is a failure instead, so CI never skips them.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import tempfile

import numpy as np
import pytest

import cli
import generator
from conftest import EXAMPLES, REQUIRE_TOOLS, missing_tool
from generator import output
from generator.codegen import package as codegen
from generator.targets import TARGETS, Memory, cases, elf, harness, qemu, runner, tolerances
from generator.targets import toolchain as cross
from generator.checks.reference import Reference

NAMES = ("rigid_body", "rolling_disc")
TARGET_NAMES = ("cortex-m4f", "cortex-m3")
PRECISIONS = ("double", "float")
JSON_KEYS = ["target", "precision", "ok", "cases", "max_rel_err", "text_bytes", "data_bytes",
             "bss_bytes", "stack_bytes", "image_text_bytes"]
CPPCHECK = ["cppcheck", "--enable=warning,style,performance,portability", "--std=c99",
            "--quiet", "--inline-suppr", "--error-exitcode=1",
            "--template={file}:{line}:{column}: {severity} ({id}): {message}"]
SANITIZE = ["-std=c99", "-O1", "-g", "-fno-omit-frame-pointer",
            "-fsanitize=address,undefined", "-fno-sanitize-recover=all"]


def need(*tools: str, toolchain: bool = False) -> None:
    """Skip (locally) or fail (NHOA_GEN_REQUIRE_TARGETS=1) when a tool is missing."""
    missing = [t for t in tools if shutil.which(t) is None]
    if toolchain:
        missing += [t for t in cross.missing_tools(list(TARGETS.values())) if t not in missing]
    if missing:
        message = f"missing {', '.join(missing)} (see .ci/run for the packages)"
        missing_tool(message)


@pytest.fixture(scope="module")
def helpers(designs):
    """{name: (host builds per precision, reference)}, built once for every target-test."""
    return {n: ({p: generator.build(d, p) for p in PRECISIONS}, Reference(d))
            for n, d in designs.items()}


@pytest.fixture(scope="module")
def results(designs, helpers):
    """target-test results, computed on first use: {(name, target): TargetResult}."""
    cache: dict[tuple[str, str], runner.TargetResult] = {}

    def get(name: str, target: str) -> runner.TargetResult:
        need(toolchain=True)
        if (name, target) not in cache:
            precision = TARGETS[target].precision
            hosts, ref = helpers[name]
            cache[(name, target)] = runner.target_test(designs[name], target,
                                                        host=hosts[precision], reference=ref)
        return cache[(name, target)]
    return get


# -- 1. on-target numerical equivalence ------------------------------------------------------------
@pytest.mark.parametrize("target", TARGET_NAMES)
@pytest.mark.parametrize("name", NAMES)
def test_the_safe_step_runs_on_the_target_as_on_the_host(results, name, target):
    """<name>_safe_step from the zero state at the free states and at states whose plain
    interval leaves: the same status, decision, attempts and new state as the host build (some
    with rejections), the end state within the interval bound; its flash and stack reported."""
    r = results(name, target)
    assert r.ok, "\n".join(r.failures)
    assert r.safe_steps == cases.CASES + cases.NEAR
    assert r.safe_rel_err <= tolerances.bounds(r.precision)["host"]["step"]
    assert r.functions[f"{name}_safe_step"] > 0
    assert 0 < r.safe_stack_bytes and 0 < r.safe_stack_measured_bytes < harness.STACK_BYTES
    assert any(f"{name}_safe_step:" in line and "stack" in line for line in r.summary())


@pytest.mark.parametrize("target", TARGET_NAMES)
@pytest.mark.parametrize("name", NAMES)
def test_target_matches_host_and_reference(results, name, target):
    r = results(name, target)
    print("\n" + "\n".join(r.summary()))
    assert r.ok, "\n".join(r.failures)
    assert r.precision == TARGETS[target].precision
    assert r.cases == cases.CASES
    limits = tolerances.bounds(r.precision)
    for side in ("host", "reference"):
        for quantity, err in r.errors[side].items():
            assert err <= limits[side][quantity], (side, quantity, err)
    # max_rel_err is against the host build; single calls within HOST_ULP ULP, intervals within
    # HOST_INTERVAL
    assert r.max_rel_err == max(r.errors["host"].values())
    assert r.max_rel_err <= max(limits["host"].values())
    single = max(r.errors["host"][q] for q in tolerances.SINGLE)
    assert single <= tolerances.HOST_ULP * tolerances.UNIT[r.precision]
    # every status probe (NaN, tau out of range, Inf in a, a state outside) agrees with the host
    assert len(r.probes) >= 5
    assert all(p["target"] == p["host"] != 0 for p in r.probes), r.probes


def test_cli_target_test_json(capsys):
    need(toolchain=True)
    spec = str(EXAMPLES / "rigid_body.toml")
    assert cli.main(["target-test", spec, "--target", "cortex-m3", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert list(report)[:len(JSON_KEYS)] == JSON_KEYS
    assert report["target"] == "cortex-m3" and report["precision"] == "double"
    assert report["ok"] is True and report["cases"] == cases.CASES
    assert 0 <= report["max_rel_err"] <= tolerances.HOST_INTERVAL["double"]
    assert all(isinstance(report[k], int) and report[k] >= 0
               for k in JSON_KEYS if k.endswith("_bytes"))


def test_cli_target_test_text_and_precision_option(capsys):
    need(toolchain=True)
    spec = str(EXAMPLES / "rolling_disc.toml")
    assert cli.main(["target-test", spec, "--target", "cortex-m4f", "--precision", "double"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("rolling_disc on cortex-m4f (mps2-an386, double): ok")
    assert "stack of rolling_disc_step" in out and "whole image" in out


def test_a_new_cortex_m_target_is_one_table_entry(monkeypatch, capsys):
    """A Cortex-M7 with the double-precision FPv5 FPU on QEMU's mps2-an500, registered here as
    one entry: the CLI offers it, and the build, the harness and the emulator run take it."""
    need(toolchain=True)
    m7 = dataclasses.replace(
        TARGETS["cortex-m4f"], name="cortex-m7-test", machine="mps2-an500", precision="double",
        description="Cortex-M7 with the FPv5-D16 FPU (test entry)",
        cflags=("-mcpu=cortex-m7", "-mthumb", "-mfpu=fpv5-d16", "-mfloat-abi=hard"))
    monkeypatch.setitem(TARGETS, m7.name, m7)
    spec = str(EXAMPLES / "rigid_body.toml")
    assert cli.main(["target-test", spec, "--target", m7.name, "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert (report["target"], report["machine"], report["precision"]) == \
        (m7.name, "mps2-an500", "double")
    assert report["ok"] is True and report["cases"] == cases.CASES
    assert "sin" in report["imports"] and "__aeabi_dmul" not in report["imports"]  # FPU double


def test_cli_target_test_without_toolchain(monkeypatch, capsys):
    monkeypatch.setenv("PATH", tempfile.gettempdir() + "/nhoa-gen-no-such-dir")
    assert cli.main(["target-test", str(EXAMPLES / "rigid_body.toml"),
                     "--target", "cortex-m3"]) == 2
    err = capsys.readouterr().err
    assert "missing arm-none-eabi-gcc" in err and "apt-get install" in err
    assert len(err.strip().splitlines()) == 1


# -- 2. size and stack report ----------------------------------------------------------------------
@pytest.mark.parametrize("target", TARGET_NAMES)
@pytest.mark.parametrize("name", NAMES)
def test_sizes_are_plausible(results, name, target):
    r = results(name, target)
    j = r.to_json()
    assert all(isinstance(j[k], int) for k in JSON_KEYS if k.endswith("_bytes"))
    # the controller's own flash: every API function is there, per function
    for fn in ("coefficients", "control", "potential", "step", "simulate", "status_string"):
        assert r.functions.get(f"{name}_{fn}", 0) > 0, (fn, r.functions)
    assert sum(r.functions.values()) <= r.text_bytes < 64 * 1024
    assert 1000 < r.text_bytes
    # the whole image holds the controller and libm/libgcc; without the simulator it is smaller
    assert r.text_bytes < r.image_text_bytes and r.realtime_text_bytes < r.image_text_bytes
    assert r.image_text_bytes < 256 * 1024
    # no state in the library; the image's RAM is what newlib/libm need (errno, ~100 bytes)
    assert r.lib_data_bytes == 0 and r.lib_bss_bytes == 0
    assert 0 <= r.data_bytes < 1024 and 0 <= r.bss_bytes < 1024
    # stack: static (the controller's frames) and measured (libm and libgcc included)
    assert 64 < r.stack_bytes < 4096 and 64 < r.stack_measured_bytes < 4096
    assert r.stack_measured_bytes >= 0.75 * r.stack_bytes
    assert any(s.startswith(("sin", "cos", "cbrt", "sqrt")) for s in r.stack_external)


@pytest.mark.parametrize("name", NAMES)
def test_soft_float_double_costs_more_than_the_fpu(results, name):
    m4f, m3 = results(name, "cortex-m4f"), results(name, "cortex-m3")
    assert m3.text_bytes > m4f.text_bytes and m3.image_text_bytes > m4f.image_text_bytes
    assert any(s.startswith("__aeabi_d") for s in m3.imports)       # libgcc soft double
    assert not any(s.startswith("__aeabi_") for s in m4f.imports)   # FPU, no helpers
    assert "sinf" in m4f.imports and "sin" in m3.imports


# -- 3. the ARM objects' symbols -------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("target", TARGET_NAMES)
@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("opt", ["-O0", "-O2"])
def test_arm_objects_are_prefixed_stateless_and_use_no_stdio_or_heap(designs, name, target,
                                                                     precision, opt, tmp_path):
    need(toolchain=True)
    objects = cross.compile_library(designs[name], TARGETS[target], precision, tmp_path,
                                        [opt])
    for obj in objects:
        table = subprocess.run([TARGETS[target].tool("nm"), str(obj)], capture_output=True,
                               text=True, check=True).stdout
        rows = [line.split()[-2:] for line in table.splitlines() if len(line.split()) >= 2]
        defined = [s for t, s in rows if t in "TDBRCGSV"]
        assert defined and all(s.startswith(f"{name}_") for s in defined), (obj.name, defined)
        mutable = [(t, s) for t, s in rows if t in "dDbBCgGsS"]
        assert not mutable, f"{obj.name}: global or static mutable data: {mutable}"
        undefined = [s for t, s in rows if t == "U"]
        bad = [s for s in undefined if s in elf.FORBIDDEN or "printf" in s
               or re.match(r"^(f?open|f?close|f?puts|putc|getc|mem(alloc|align))", s)]
        assert not bad, f"{obj.name} uses {bad}"
        # what it does use: libm, and libgcc's soft-float helpers
        assert all(s.startswith(f"{name}_") or s.startswith("__aeabi_")
                   or re.fullmatch(r"(sin|cos|cbrt|sqrt|fmax|fmin|fabs|exp|log|pow|tan|atan2?"
                                   r"|asin|acos|sinh|cosh|tanh)f?", s)
                   for s in undefined), (obj.name, undefined)
    defined, undefined = elf.symbols(TARGETS[target], objects)
    assert not elf.symbol_problems(name, defined, undefined)


def test_the_start_up_and_linker_script_take_the_target_description(designs):
    """The memory map, the emulator and the board in the rendered start-up code and linker
    script are the Target's (no toolchain needed)."""
    d = designs["rigid_body"]
    moved = dataclasses.replace(TARGETS["cortex-m3"], machine="mps2-an511", emulator="qemu-x",
                                memory=Memory(0x08000000, 512, 0x20400000, 128))
    zero = np.zeros((1, d.n))
    chosen = cases.Cases(states=zero, held=zero, taus=np.zeros(1), host={}, reference={},
                         probes=[])
    package = codegen.render(d, "double")
    files = harness.render_target(d, moved, "double", chosen, json.loads(package["manifest.json"]))
    assert "FLASH (rx)  : ORIGIN = 0x08000000, LENGTH = 512K" in files["link.ld"]
    assert "RAM   (rwx) : ORIGIN = 0x20400000, LENGTH = 128K" in files["link.ld"]
    assert "// qemu-x -M mps2-an511:" in files["startup.c"]


# -- 4. a crash on the target fails the run --------------------------------------------------------
def test_a_fault_on_the_target_ends_the_run_with_the_fault_code(designs, helpers, tmp_path):
    """The M4F harness built without the FPU enable: the first float instruction faults
    (UsageFault NOCP, escalated to HardFault), the handler prints it and exits with
    FAULT_EXIT instead of QEMU hanging."""
    need(toolchain=True)
    d = designs["rigid_body"]
    hosts, ref = helpers["rigid_body"]
    chosen = cases.select_cases(d, "float", hosts["float"], ref, count=2)
    package = codegen.render(d, "float")
    broken = dataclasses.replace(TARGETS["cortex-m4f"], fpu=False)
    files = dict(package)
    files.update(harness.render_target(d, broken, "float", chosen,
                                       json.loads(package["manifest.json"])))
    built = cross.build(d, broken, "float", files, tmp_path)
    code, output = qemu.run_emulator(broken, built.images["harness"], timeout=30)
    assert code == harness.FAULT_EXIT, output
    match = re.search(r"nhoa-target fault vector ([0-9a-f]{8}) cfsr ([0-9a-f]{8})", output)
    assert match, output
    assert int(match.group(1), 16) == 3                  # HardFault
    assert int(match.group(2), 16) & (1 << 19)           # UFSR.NOCP: no coprocessor


# -- 5. cppcheck -----------------------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
def test_cppcheck_finds_nothing_in_the_generated_c(designs, name, precision, tmp_path):
    need("cppcheck")
    pkg = output.write(codegen.render(designs[name], precision), tmp_path / "pkg")
    sources = [f"{name}.c", f"{name}_sim.c", f"main_{name}.c", f"fuzz_{name}.c"]
    findings = []
    for platform in ("unix64", "unix32"):
        proc = subprocess.run([*CPPCHECK, f"--platform={platform}", "-I", ".", *sources],
                              cwd=pkg, capture_output=True, text=True)
        findings += [f"[{platform}] {line}" for line in proc.stderr.splitlines() if line.strip()]
        assert proc.returncode in (0, 1), proc.stdout + proc.stderr
    assert not findings, f"cppcheck findings in the generated C ({name}, {precision}):\n" + \
        "\n".join(findings)


# -- 6. valgrind and the sanitizers ----------------------------------------------------------------
@pytest.fixture(scope="module")
def packages(designs, tmp_path_factory):
    root = tmp_path_factory.mktemp("analysis")
    return {(n, p): output.write(codegen.render(designs[n], p), root / f"{n}-{p}")
            for n in NAMES for p in PRECISIONS}


def sources(name: str) -> list[str]:
    return [f"{name}.c", f"{name}_sim.c", f"main_{name}.c"]


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
def test_main_is_clean_under_valgrind(packages, name, precision):
    need("valgrind", "gcc")
    pkg = packages[(name, precision)]
    exe = pkg / f"main_{name}_vg"
    subprocess.run(["gcc", "-std=c99", "-O2", "-g", *sources(name), "-lm", "-o", exe.name],
                   cwd=pkg, check=True)
    # the spec's whole duration: the rigid body leaves the free space (exit 1, the error path),
    # the disc completes (exit 0)
    proc = subprocess.run(["valgrind", "-q", "--error-exitcode=99", "--leak-check=full",
                           "--errors-for-leak-kinds=all", f"./{exe.name}"], cwd=pkg,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode in (0, 1) and proc.stderr == "", proc.stderr
    assert f"{name}: " in proc.stdout and "intervals" in proc.stdout


@pytest.mark.parametrize("precision", PRECISIONS)
@pytest.mark.parametrize("name", NAMES)
def test_main_is_clean_under_address_and_undefined_behaviour_sanitizers(packages, name,
                                                                        precision):
    need("clang")
    pkg = packages[(name, precision)]
    exe = pkg / f"main_{name}_san"
    build = subprocess.run(["clang", *SANITIZE, *sources(name), "-lm", "-o", exe.name], cwd=pkg,
                           capture_output=True, text=True)
    if build.returncode != 0 and "libclang_rt" in build.stderr and not REQUIRE_TOOLS:
        pytest.skip("clang's sanitizer runtimes are missing (libclang-rt-14-dev)")
    assert build.returncode == 0, build.stderr
    env = dict(os.environ, ASAN_OPTIONS="detect_leaks=1:abort_on_error=0:exitcode=98",
               UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1")
    for args in ([], ["100"]):
        proc = subprocess.run([f"./{exe.name}", *args], cwd=pkg, capture_output=True, text=True,
                              env=env, timeout=300)
        assert proc.returncode in (0, 1) and proc.stderr == "", proc.stderr
        if args:
            assert proc.returncode == 0 and "100 of 100 intervals: ok" in proc.stdout


# -- 7. the generated README -----------------------------------------------------------------------
@pytest.mark.parametrize("precision", PRECISIONS)
def test_readme_has_the_microcontroller_section(designs, precision):
    text = codegen.render(designs["rolling_disc"], precision)["README.md"]
    assert "## On a microcontroller" in text
    section = text[text.index("## On a microcontroller"):text.index("## Status codes")]
    for needle in ("rolling_disc_coefficients(x, target, a)", "rolling_disc_control(t - t_j, a, u)",
                   "ROLLING_DISC_TAU_OUT_OF_RANGE", "ROLLING_DISC_OUTSIDE_FREE_SPACE",
                   "ROLLING_DISC_SINGULAR", "-ffp-contract=off",
                   "nhoa-gen target-test rolling_disc.toml --target cortex-m4f",
                   f"this package is {precision} precision"):
        assert needle in section, needle
    assert not re.search(r"\d+ (B|bytes|KiB)\b", section), "sizes must be measured, not written"
