"""The ``nhoa-gen`` command line: argument parsing and exit codes; the work is in ``generator``.

Exit codes: 0 success, 1 a check ran and failed, 2 bad input (spec or arguments), 130
interrupted (Ctrl-C).
"""
from __future__ import annotations

import sys

try:                                    # importing CasADi takes a moment: Ctrl-C may come here
    import argparse
    import json
    import math
    import os
    import signal
    import threading
    from pathlib import Path
    from typing import Any, Sequence

    import generator
    from generator import expressions
    from generator.codegen import OutputError
    from generator.spec import (MAX_DURATION, MAX_INTERVALS, Spec, SpecError, one_line,
                                outside_free_space)
except KeyboardInterrupt:
    print("nhoa-gen: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED = 0, 1, 2, 130


class UsageError(Exception):
    """A bad command-line argument (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit code 2
        print(f"nhoa-gen: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)


def parser() -> argparse.ArgumentParser:
    p = _Parser(prog="nhoa-gen", description="Obstacle-avoiding oscillating feedback for "
                "second-degree nonholonomic systems (Grushkovskaya & Zuyev).")
    p.add_argument("--version", action="version", version=f"nhoa-gen {generator.__version__}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)

    check = sub.add_parser("check", help="derive the design and check the rank condition")
    check.add_argument("spec", help="spec file (TOML)")
    check.add_argument("--json", action="store_true", help="print the design as JSON")

    sim = sub.add_parser("simulate", help="simulate the pi_eps closed loop from x0")
    sim.add_argument("spec", help="spec file (TOML)")
    sim.add_argument("--duration", type=float, help="simulated time (default: the spec's)")
    sim.add_argument("--x0", help="initial state, comma-separated (default: the spec's)")
    sim.add_argument("--backend", choices=["c", "casadi", "reference"], default="c",
                     help="what integrates the intervals: the generated C (default), the "
                          "CasADi Functions, or the sympy/numpy reference")
    sim.add_argument("-o", "--output", help="write the trajectory as CSV")
    sim.add_argument("--json", action="store_true", help="print the result as JSON")

    ver = sub.add_parser("verify", help="run the checks of Theorem 1 on the design and its C")
    ver.add_argument("spec", help="spec file (TOML)")
    ver.add_argument("--json", action="store_true", help="print the checks as JSON")

    diag = sub.add_parser("diagnose", help="critical points of P, the ideal flow from x0, "
                                           "kappa, control effort and eps")
    diag.add_argument("spec", help="spec file (TOML)")
    diag.add_argument("--json", action="store_true", help="print the diagnosis as JSON")

    run = sub.add_parser("run", help="the main job: check, verify, generate, build, simulate, "
                                     "diagnose and write a report")
    run.add_argument("spec", help="spec file (TOML)")
    run.add_argument("-o", "--output", help="output directory (default: out/<name>)")
    run.add_argument("--force", action="store_true",
                     help="write into an existing directory that nhoa-gen did not write")

    gen = sub.add_parser("generate", help="write the standalone C package of a spec")
    gen.add_argument("spec", help="spec file (TOML)")
    gen.add_argument("-o", "--output", help="output directory (default: generated/<name>)")
    gen.add_argument("--precision", choices=["double", "float"], default="double")
    gen.add_argument("--force", action="store_true",
                     help="write into an existing directory that nhoa-gen did not write (deletes nothing)")

    bench = sub.add_parser("bench", help="time the generated simulator against CasADi (its VM "
                                         "and its code generator), the reference and scipy")
    bench.add_argument("spec", help="spec file (TOML)")
    bench.add_argument("--intervals", type=int, default=200,
                       help="pi_eps intervals from x0 (default 200)")
    bench.add_argument("--repeats", type=int, default=5,
                       help="timed runs per backend, median reported (default 5)")
    bench.add_argument("--casadi-cse", action="store_true",
                       help="build the CasADi user's Function with common subexpression "
                            "elimination (option cse), a stronger baseline")
    bench.add_argument("--no-callgrind", action="store_true",
                       help="skip the callgrind instruction counts")
    bench.add_argument("--json", action="store_true", help="print the result as JSON")

    tt = sub.add_parser("target-test", help="cross-compile for a Cortex-M, run under QEMU, "
                                            "compare with the host and report code size")
    tt.add_argument("spec", help="spec file (TOML)")
    tt.add_argument("--target", choices=["cortex-m4f", "cortex-m3"], required=True)
    tt.add_argument("--precision", choices=["double", "float"],
                    help="default: float on cortex-m4f, double on cortex-m3")
    tt.add_argument("--json", action="store_true", help="print the result as JSON")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    try:
        return _main(argv)
    except KeyboardInterrupt:           # before our handler is installed, or after it is gone
        return _interrupted()


def _main(argv: Sequence[str] | None) -> int:
    args = parser().parse_args(argv)
    interrupted = threading.Event()

    def on_sigint(signum: int, frame: Any) -> None:
        interrupted.set()
        raise KeyboardInterrupt

    main_thread = threading.current_thread() is threading.main_thread()
    previous = signal.signal(signal.SIGINT, on_sigint) if main_thread else None
    try:
        return _command(args)
    except SpecError as exc:
        print(f"nhoa-gen: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (UsageError, OutputError) as exc:     # an argument: named after the spec file
        print(f"nhoa-gen: error: {args.spec}: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BrokenPipeError:             # stdout closed early (| head): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:              # an output path that cannot be written
        if interrupted.is_set():
            return _interrupted()
        where = f": {exc.filename}" if exc.filename else ""
        print(f"nhoa-gen: error: cannot write{where}: {exc.strerror or exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return _interrupted()
    except Exception:
        if interrupted.is_set():        # CasADi's wrappers turn a KeyboardInterrupt raised in
            return _interrupted()       # a callback into NotImplementedError or SystemError
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _interrupted() -> int:
    """Ctrl-C: every file is renamed into place whole, so none is left half-written."""
    newline = "\n" if sys.stderr.isatty() else ""     # after a progress bar
    print(f"{newline}nhoa-gen: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _command(args: argparse.Namespace) -> int:
    if args.command == "check":
        return cmd_check(args)
    if args.command == "generate":
        return cmd_generate(args)
    if args.command == "verify":
        return cmd_verify(args)
    if args.command == "run":
        return cmd_run(args)
    if args.command == "diagnose":
        return cmd_diagnose(args)
    if args.command == "bench":
        return cmd_bench(args)
    if args.command == "target-test":
        return cmd_target_test(args)
    return cmd_simulate(args)


def _design(path: str) -> Any:
    return generator.design(generator.load_spec(path))


# -- check --------------------------------------------------------------------------------------
def cmd_check(args: argparse.Namespace) -> int:
    from generator import resonance

    d = _design(args.spec)
    exact = resonance.check(d.m, d.S1, d.S2, d.S3, d.K2, d.K3)
    report = {
        "name": d.name, "n": d.n, "m": d.m,
        "S1": list(d.S1), "S2": [list(p) for p in d.S2], "S3": [list(t) for t in d.S3],
        "frequencies": {"S2": list(d.K2), "S3": [list(k) for k in d.K3]},
        "rank_ok": d.rank.ok, "min_singular_value": d.rank.min_singular_value,
        "alpha": d.rank.alpha, "samples": d.rank.samples,
        "box": [list(b) for b in d.rank.box], "resonance": exact.to_json(),
        "chosen": sorted({"S1", "S2", "S3"} - d.spec.given), "warnings": list(d.warnings),
    }
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(f"{d.name}: n = {d.n} states, m = {d.m} inputs")
        print(f"  S1 = {report['S1']}  S2 = {report['S2']}  S3 = {report['S3']}")
        print(f"  frequencies: S2 K = {report['frequencies']['S2']}, "
              f"S3 (K1, K2) = {report['frequencies']['S3']}")
        if report["chosen"]:
            print(f"  chosen automatically: {', '.join(report['chosen'])}")
        print(f"  rank condition holds at {d.rank.samples} free-space samples: smallest singular "
              f"value of F {d.rank.min_singular_value:.4g}, alpha = max ||F^-1|| = {d.rank.alpha:.4g}")
        worst = exact.worst_order
        print(f"  exact frequency check: {'ok' if exact.ok else 'HARMFUL RESONANCE'}"
              + (f" (smallest unintended order eps^({worst}))" if worst is not None else ""))
        for w in d.warnings:
            print(f"  warning: {w}")
    return EXIT_OK            # a failing rank condition is bad input: design() raised already


# -- verify -------------------------------------------------------------------------------------
def cmd_verify(args: argparse.Namespace) -> int:
    from generator.verify import verify

    d = _design(args.spec)
    result = verify(d)
    if args.json:
        print(json.dumps(result.to_json(), indent=2, default=str))
    else:
        print(f"{d.name}: {sum(c.ok for c in result.checks)} of {len(result.checks)} checks pass")
        for c in result.checks:
            print(f"  {'pass' if c.ok else 'FAIL'}  {c.name:<12} {c.summary}")
    return EXIT_OK if result.ok else EXIT_FAILED


# -- diagnose -----------------------------------------------------------------------------------
def cmd_diagnose(args: argparse.Namespace) -> int:
    from generator.diagnose import diagnose

    d = _design(args.spec)
    result = diagnose(d)
    if args.json:
        print(json.dumps(result.to_json(), indent=2, default=str))
    else:
        print(f"{d.name}:")
        for line in result.summary():
            print(f"  {line}")
    return EXIT_OK


# -- run ----------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    from generator import codegen, diagnose, report
    from generator.simulate import simulate_compiled, trajectory_csv
    from generator.verify import verify

    spec = generator.load_spec(args.spec)
    outdir = Path(args.output) if args.output else Path("out") / spec.name
    codegen.check_writable(outdir, args.force, marker="run.json")
    d = generator.design(spec)
    print(f"{d.name}: design ok (rank condition at {d.rank.samples} samples, alpha = "
          f"{d.rank.alpha:.3g}); verifying ...")
    checks = verify(d)
    for c in checks.checks:
        print(f"  {'pass' if c.ok else 'FAIL'}  {c.name:<12} {c.summary}")
    package = codegen.render(d)
    intervals = spec.intervals()
    traj = simulate_compiled(d, generator.build(d), spec.x0, intervals, progress=_progress)
    diagnosis = diagnose.diagnose(d, traj.x)
    files: dict[str, str | bytes] = {f"c/{name}": text for name, text in package.items()}
    files["trajectory.csv"] = trajectory_csv(d, traj)
    listing = {"c/": "the generated C package (see c/README.md)",
               "trajectory.csv": "t, states, distance, P, clearance at every sample",
               "figure.png": "trajectory, distance to the target, ln(1 + prod beta)",
               "run.json": "everything above as JSON"}
    files["report.md"] = report.markdown(d, checks, traj, diagnosis, listing, list(d.warnings))
    files["figure.png"] = report.figure_png(d, traj)
    summary = {"nhoa_gen": generator.__version__, "name": d.name,
               "verify": checks.to_json(), "diagnosis": diagnosis.to_json(),
               "result": _result(d, traj)}
    summary["files"] = sorted([*files, "run.json"])
    files["run.json"] = json.dumps(summary, indent=2, default=str) + "\n"
    written = codegen.write(files, outdir, force=args.force, marker="run.json")
    res = summary["result"]
    print(f"  simulated {traj.intervals} of {intervals} intervals in {traj.wall_s:.2f} s: "
          f"{traj.status}")
    print(f"  final distance to the target {res['final_distance']:.4g}, min clearance "
          f"{res['min_clearance']:.4g}")
    for line in diagnosis.headlines():
        print(f"  {line}")
    print(f"  report: {written / 'report.md'}")
    return EXIT_OK if checks.ok and traj.ok else EXIT_FAILED


def _result(d: Any, traj: Any) -> dict[str, Any]:
    final = traj.x[-1]
    return {"backend": traj.backend, "final_x": [float(v) for v in final],
            "final_distance": float(math.dist(final, d.spec.target)),
            "min_clearance": traj.min_clearance, "intervals": traj.intervals,
            "wall_s": traj.wall_s, "status": traj.status}


def _progress(done: int, total: int) -> None:
    """A progress bar on stderr, when it is a terminal."""
    if not sys.stderr.isatty():
        return
    width = 40
    filled = width * done // max(total, 1)
    end = "\n" if done >= total else ""
    print(f"\r  [{'#' * filled}{'.' * (width - filled)}] {done}/{total} intervals",
          end=end, file=sys.stderr, flush=True)


# -- generate -----------------------------------------------------------------------------------
def cmd_generate(args: argparse.Namespace) -> int:
    from generator import codegen

    spec = generator.load_spec(args.spec)
    outdir = Path(args.output) if args.output else Path("generated") / spec.name
    codegen.check_writable(outdir, args.force)
    d = generator.design(spec)
    files = codegen.render(d, args.precision)
    written = codegen.write(files, outdir, force=args.force)
    ops = json.loads(files["manifest.json"])["ops"]
    print(f"{d.name}: wrote {len(files)} files ({args.precision}) to {written}")
    print("  kernel operations: " + ", ".join(f"{k} {v}" for k, v in ops.items()))
    for w in d.warnings:
        print(f"  warning: {w}")
    return EXIT_OK


# -- target-test --------------------------------------------------------------------------------
def cmd_target_test(args: argparse.Namespace) -> int:
    from generator import targets

    try:
        targets.require_toolchain()
    except targets.ToolchainError as exc:
        raise UsageError(f"target-test: {exc}") from None
    d = _design(args.spec)
    try:
        result = targets.target_test(d, args.target, args.precision)
    except (targets.TargetError, targets.TargetBuildError) as exc:
        print(f"nhoa-gen: target-test: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json.dumps(result.to_json(), indent=2))
    else:
        for line in result.summary():
            print(line)
    return EXIT_OK if result.ok else EXIT_FAILED


# -- bench --------------------------------------------------------------------------------------
def cmd_bench(args: argparse.Namespace) -> int:
    from generator import bench

    if not 1 <= args.intervals <= 1_000_000:
        raise UsageError(f"--intervals: must be between 1 and 1000000, got {args.intervals}")
    if not 1 <= args.repeats <= 1000:
        raise UsageError(f"--repeats: must be between 1 and 1000, got {args.repeats}")
    d = _design(args.spec)
    say = None if args.json else (lambda text: print(f"  {text} ...", file=sys.stderr))
    result = bench.bench(d, intervals=args.intervals, repeats=args.repeats,
                         callgrind=not args.no_callgrind, cse=args.casadi_cse, progress=say)
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print("\n".join(bench.table(result)))
    return EXIT_OK if result["agree"] else EXIT_FAILED


# -- simulate -----------------------------------------------------------------------------------
def cmd_simulate(args: argparse.Namespace) -> int:
    from generator.simulate import CasadiStepper, simulate

    spec = generator.load_spec(args.spec)
    x0 = _x0(args.x0, spec) if args.x0 is not None else spec.x0
    duration = spec.duration if args.duration is None else args.duration
    if not (math.isfinite(duration) and spec.epsilon <= duration <= MAX_DURATION
            and duration / spec.epsilon <= MAX_INTERVALS):
        raise UsageError(f"--duration: must be between eps = {spec.epsilon:g} and "
                         f"{MAX_DURATION:g} (at most {MAX_INTERVALS} intervals), got {duration:g}")
    if args.output:
        out = Path(args.output).resolve()
        if not out.parent.is_dir():
            raise UsageError(f"-o: directory {Path(args.output).parent} does not exist")
        if out.is_dir():
            raise UsageError(f"-o: {args.output} is a directory, not a file name")
    d = generator.design(spec)
    intervals = spec.intervals(duration)
    if args.backend == "c":
        from generator.simulate import simulate_compiled
        traj = simulate_compiled(d, generator.build(d), x0, intervals, progress=_progress)
    else:
        if args.backend == "reference":
            from generator.reference import Reference
            stepper: Any = Reference(d)
        else:
            stepper = CasadiStepper(d)
        traj = simulate(d, stepper, x0, intervals)
    if args.output:
        from generator.codegen import write_file
        from generator.simulate import trajectory_csv
        write_file(Path(args.output).resolve(), trajectory_csv(d, traj))
    result = _result(d, traj) | {"backend": args.backend}
    final, distance = traj.x[-1], result["final_distance"]
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(f"{d.name}: {traj.intervals} of {traj.requested} intervals (t = "
              f"{traj.t[-1]:g}) with the {args.backend} backend in {traj.wall_s:.2f} s: {traj.status}")
        print(f"  final x = [{', '.join(f'{v:.6g}' for v in final)}], distance to target "
              f"{distance:.4g}, P = {d.potential(final):.4g}")
        print(f"  smallest clearance min_j beta_j over all substeps: {traj.min_clearance:.4g}")
    return EXIT_OK if traj.ok else EXIT_FAILED


def _x0(text: str, spec: Spec) -> tuple[float, ...]:
    parts = text.split(",")
    if len(parts) != spec.n:
        raise UsageError(f"--x0: expected {spec.n} comma-separated values, got {len(parts)}")
    try:
        x0 = tuple(expressions.evaluate_float(expressions.parse(p), spec.parameters)
                   for p in parts)
    except expressions.ExpressionError as exc:
        raise UsageError(f"--x0: {exc}") from None
    try:
        problem = outside_free_space(x0, spec.states, spec.parameters, spec.betas)
    except expressions.ExpressionError as exc:
        raise UsageError(f"--x0: {exc}") from None
    if problem:
        raise UsageError(f"--x0: {problem}")
    return x0


if __name__ == "__main__":
    code = main()
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # done: a late Ctrl-C changes nothing
    sys.exit(code)
