"""The ``nhoa-gen`` command line: argument parsing and exit codes; the work is in ``generator``.

The console script is :func:`entry`; ``python -m generator`` and the top-level ``cli.py``
script run it too.

Exit codes: 0 success, 1 a check ran and failed, 2 bad input (spec or arguments), 130
interrupted (Ctrl-C, SIGINT), 143 terminated (SIGTERM, 128 + 15).
"""
from __future__ import annotations

import sys

try:                                    # importing CasADi takes a moment: Ctrl-C may come here
    import argparse
    import contextlib
    import dataclasses
    import json
    import logging
    import math
    import os
    import signal
    import threading
    from pathlib import Path
    from typing import Any, Callable, Iterator, NoReturn, Sequence

    import numpy as np

    import generator
    from generator.spec import expressions, suggest
    from generator import output
    from generator.output import OutputError, json_text
    from generator.runtime.bindings import BuildError
    from generator.targets import TARGETS
    from generator.tools.sweep import Terminated
    from generator.spec.reader import (EPSILON_RANGE, MAX_GAMMA, Spec, SpecError,
                                       duration_error, one_line, outside_free_space)
except KeyboardInterrupt:
    print("nhoa-gen: interrupted", file=sys.stderr)
    raise SystemExit(130) from None

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERRUPTED, EXIT_TERMINATED = 0, 1, 2, 130, 143


class UsageError(Exception):
    """A bad command-line argument (exit code 2)."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> NoReturn:  # one line, exit code 2
        print(f"nhoa-gen: error: {message}", file=sys.stderr)
        raise SystemExit(EXIT_BAD_INPUT)

    def _check_value(self, action: argparse.Action, value: Any) -> None:
        """argparse's check of a choice, with the closest valid one suggested."""
        try:
            super()._check_value(action, value)
        except argparse.ArgumentError as exc:
            choices = [str(c) for c in action.choices or ()]
            raise argparse.ArgumentError(action, exc.message + suggest.hint(str(value), choices)
                                         ) from None

    def parse_args(self, args: Any = None, namespace: Any = None) -> Any:
        """argparse's, with the closest option of the command suggested for an unknown one."""
        parsed, extras = self.parse_known_args(args, namespace)
        if extras:
            options = [o for a in self._command_parser(parsed)._actions for o in a.option_strings]
            unknown = next((e.split("=")[0] for e in extras if e.startswith("-")), "")
            self.error(f"unrecognized arguments: {' '.join(extras)}"
                       f"{suggest.hint(unknown, options) if unknown else ''}")
        return parsed

    def _command_parser(self, parsed: argparse.Namespace) -> argparse.ArgumentParser:
        """The subcommand's parser (this one without a subcommand)."""
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                found = action.choices.get(getattr(parsed, "command", None) or "")
                if isinstance(found, argparse.ArgumentParser):
                    return found
        return self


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
    _overrides(sim)
    sim.add_argument("--backend", choices=["c", "casadi", "reference"], default="c",
                     help="what integrates the intervals: the generated C (default), the "
                          "CasADi Functions, or the sympy/numpy reference")
    sim.add_argument("-o", "--output", help="write the trajectory as CSV")
    sim.add_argument("--json", action="store_true", help="print the result as JSON")

    ver = sub.add_parser("verify", help="run the checks of Theorem 1 on the design and its C")
    ver.add_argument("spec", help="spec file (TOML)")
    _overrides(ver)
    ver.add_argument("--json", action="store_true", help="print the checks as JSON")

    diag = sub.add_parser("diagnose", help="critical points of P, the ideal flow from x0, "
                                           "kappa, control effort and eps")
    diag.add_argument("spec", help="spec file (TOML)")
    _overrides(diag)
    diag.add_argument("--json", action="store_true", help="print the diagnosis as JSON")

    run = sub.add_parser("run", help="the main job: check, verify, generate, build, simulate, "
                                     "diagnose and write a report")
    run.add_argument("spec", help="spec file (TOML)")
    _overrides(run)
    run.add_argument("-o", "--output", help="output directory (default: out/<name>)")
    run.add_argument("--force", action="store_true",
                     help="write into an existing directory that nhoa-gen did not write")
    run.add_argument("--plot-states", help="two or three states of the figure, e.g. x,y "
                                           "(default: the states the obstacles depend on)")
    run.add_argument("--animate", action="store_true",
                     help="also write trajectory.gif, the trajectory drawn point by point")

    gen = sub.add_parser("generate", help="write the standalone C package of a spec")
    gen.add_argument("spec", help="spec file (TOML)")
    gen.add_argument("-o", "--output", help="output directory (default: generated/<name>)")
    gen.add_argument("--precision", choices=["double", "float"], default="double")
    gen.add_argument("--lanes", type=int, default=None,
                     help="trajectories per SIMD batch of <name>_simulate_lanes, 1 .. 64 "
                          "(default: 8 doubles, 16 floats: AVX-512)")
    gen.add_argument("--force", action="store_true",
                     help="write into an existing directory that nhoa-gen did not write "
                          "(deletes nothing)")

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

    tt = sub.add_parser("target-test", help="cross-compile for an embedded target, run it in "
                                            "its emulator, compare with the host and report "
                                            "code size")
    tt.add_argument("spec", help="spec file (TOML)")
    tt.add_argument("--target", choices=list(TARGETS), required=True,
                    help="; ".join(f"{t.name}: {t.description}" for t in TARGETS.values()))
    tt.add_argument("--precision", choices=["double", "float"],
                    help="default: " + ", ".join(f"{t.precision} on {t.name}"
                                                 for t in TARGETS.values()))
    tt.add_argument("--json", action="store_true", help="print the result as JSON")
    _sweep_parser(sub)

    cache = sub.add_parser("cache", help="the build cache ($NHOA_GEN_CACHE, default "
                                         "~/.cache/nhoa-gen): list or clear your entries")
    cache.add_argument("action", choices=["info", "clear"],
                       help="info: the entries, their size and the cap; clear: remove them")
    cache.add_argument("--json", action="store_true", help="print the result as JSON")
    _spec_tools_parsers(sub)
    _verbosity(p, 0, False)
    for command in sub.choices.values():         # also after the command: nhoa-gen run x -v
        _verbosity(command, argparse.SUPPRESS, argparse.SUPPRESS)
    return p


def _verbosity(p: argparse.ArgumentParser, count: Any, flag: Any) -> None:
    """-v (repeatable) and -q: the level of the ``generator`` loggers (see :func:`_logging`)."""
    p.add_argument("-v", "--verbose", action="count", default=count,
                   help="say what is being done (-vv: also the details and timings), on stderr")
    p.add_argument("-q", "--quiet", action="store_true", default=flag,
                   help="only errors on stderr: no progress bar, no warnings")


LEVELS = {0: logging.WARNING, 1: logging.INFO}      # -v, -vv and more: DEBUG


@contextlib.contextmanager
def _logging(args: argparse.Namespace) -> Iterator[None]:
    """The ``generator`` loggers (one per module) to stderr for one command, as
    ``nhoa-gen: message``: warnings by default, INFO with -v, DEBUG with -vv, errors only with
    -q; the logger's previous level and handlers come back afterwards."""
    logger = logging.getLogger("generator")
    level = logging.ERROR if args.quiet else LEVELS.get(args.verbose, logging.DEBUG)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("nhoa-gen: %(message)s"))
    previous = logger.level
    logger.setLevel(level)
    logger.addHandler(handler)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(previous)


def _overrides(p: argparse.ArgumentParser) -> None:
    """The spec's values a command may replace for one run (the file is not changed)."""
    p.add_argument("--x0", help="initial state, comma-separated (default: the spec's "
                                "simulation.x0); a negative first value works: --x0 -1,0,2")
    p.add_argument("--eps", type=float, help="control.epsilon, the sampling interval")
    p.add_argument("--gamma", type=float, help="control.gamma, the gain")
    p.add_argument("--kappa", type=float, help="navigation.kappa (the navigation function)")
    p.add_argument("--duration", type=float, help="simulation.duration, the simulated time")


NEGATIVE_VALUES = ("--x0",)     # options whose value may start with '-': "--x0 -0.3,0.2,-2"


def _glue(argv: Sequence[str]) -> list[str]:
    """``--x0 -0.3,0.2`` as ``--x0=-0.3,0.2``: argparse would take the value for an option."""
    out, i = [], 0
    while i < len(argv):
        if argv[i] in NEGATIVE_VALUES and i + 1 < len(argv) and not argv[i + 1].startswith("--"):
            out.append(f"{argv[i]}={argv[i + 1]}")
            i += 2
        else:
            out.append(argv[i])
            i += 1
    return out


def main(argv: Sequence[str] | None = None, done: Any = None) -> int:
    """Run one command; return its exit code. SIGINT and SIGTERM stop it with one line (exit
    130 or 143); afterwards their handlers are restored, or SIGINT's set to ``done``."""
    try:
        return _main(argv, done)
    except KeyboardInterrupt:           # before our handler is installed, or after it is gone
        return _interrupted()


def entry() -> int:
    """The console script, ``sys.exit(entry())``: from the moment the command is done a late
    Ctrl-C is ignored (changes nothing), with no moment of Python's default handler between."""
    return main(None, done=signal.SIG_IGN)


def _main(argv: Sequence[str] | None, done: Any) -> int:
    args = parser().parse_args(_glue(sys.argv[1:] if argv is None else argv))
    caught: list[int] = []              # the signals that stopped the command

    def on_signal(signum: int, frame: Any) -> None:
        caught.append(signum)
        raise KeyboardInterrupt

    previous: dict[int, Any] = {}
    if threading.current_thread() is threading.main_thread():
        for signum in (signal.SIGINT, signal.SIGTERM):
            previous[signum] = signal.signal(signum, on_signal)

    def interrupted(exc: BaseException | None = None) -> int:
        if caught:
            return _interrupted(caught[0])
        return _interrupted(signal.SIGTERM if isinstance(exc, Terminated) else signal.SIGINT)

    try:
        with _logging(args):
            return _command(args)
    except SpecError as exc:
        print(f"nhoa-gen: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except (UsageError, OutputError) as exc:     # an argument: named after the spec file
        print(f"nhoa-gen: error: {args.spec}: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except BuildError as exc:           # the C compiler failed: our bug or the toolchain's
        print(f"nhoa-gen: error: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_FAILED
    except BrokenPipeError:             # stdout closed early (| head): not an error
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return EXIT_OK
    except OSError as exc:              # an output path that cannot be written
        if caught:
            return interrupted()
        where = f": {one_line(str(exc.filename))}" if exc.filename else ""
        print(f"nhoa-gen: error: cannot write{where}: {one_line(exc.strerror or str(exc))}",
              file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt as exc:    # a sweep's StopFlag raises Terminated for SIGTERM
        return interrupted(exc)
    except Exception:
        if caught:                      # CasADi's wrappers turn a KeyboardInterrupt raised in
            return interrupted()        # a callback into NotImplementedError or SystemError
        raise
    finally:
        for number, handler in previous.items():
            signal.signal(number, done if done is not None and number == signal.SIGINT
                          else handler)


def _interrupted(signum: int = signal.SIGINT) -> int:
    """Ctrl-C (or SIGTERM): every file is renamed into place whole, so none is left
    half-written."""
    newline = "" if _end_bars() or not sys.stderr.isatty() else "\n"
    if signum == signal.SIGTERM:
        print(f"{newline}nhoa-gen: terminated", file=sys.stderr)
        return EXIT_TERMINATED
    print(f"{newline}nhoa-gen: interrupted", file=sys.stderr)
    return EXIT_INTERRUPTED


def _command(args: argparse.Namespace) -> int:
    commands = {"check": cmd_check, "generate": cmd_generate, "verify": cmd_verify,
                "run": cmd_run, "diagnose": cmd_diagnose, "bench": cmd_bench,
                "target-test": cmd_target_test, "sweep": cmd_sweep, "simulate": cmd_simulate,
                "cache": cmd_cache, "schema": cmd_schema, "init": cmd_init,
                "completion": cmd_completion}
    return commands[args.command](args)


def _design(path: str) -> Any:
    return generator.design(generator.load_spec(path))


def _spec(args: argparse.Namespace) -> Spec:
    """The spec file with the command's overrides (--x0, --eps, --gamma, --kappa, --duration)
    applied, each checked as the reader checks the spec's own value."""
    from generator.spec.potentials import kind_of

    spec = generator.load_spec(args.spec)
    changes: dict[str, Any] = {}
    if args.eps is not None:
        low, high = EPSILON_RANGE
        if not low <= args.eps <= high:
            raise UsageError(f"--eps: must be between {low:g} and {high:g}, got {args.eps:g}")
        changes["epsilon"] = args.eps
    if args.gamma is not None:
        if not 0 < args.gamma <= MAX_GAMMA:
            raise UsageError(f"--gamma: must be positive and at most {MAX_GAMMA:g}, "
                             f"got {args.gamma:g}")
        changes["gamma"] = args.gamma
    if args.kappa is not None:
        if not kind_of(spec).navigation_function:
            raise UsageError(f"--kappa: the spec's potential ({spec.potential.kind}) has no kappa")
        if not (math.isfinite(args.kappa) and args.kappa > 0):
            raise UsageError(f"--kappa: must be positive, got {args.kappa:g}")
        changes["kappa"] = args.kappa
    epsilon = changes.get("epsilon", spec.epsilon)
    if args.duration is not None:
        changes["duration"] = args.duration
    duration = changes.get("duration", spec.duration)
    if args.duration is not None or args.eps is not None:
        problem = duration_error(duration, epsilon, epsilon)
        if problem:             # the spec's duration at a new --eps: named after --eps
            option = "--eps" if args.duration is None else "--duration"
            raise UsageError(f"{option}: simulation.duration {problem}" if args.duration is None
                             else f"{option}: {problem}")
    if args.x0 is not None:
        changes["x0"] = _x0(args.x0, spec)
    return dataclasses.replace(spec, **changes) if changes else spec


# -- check --------------------------------------------------------------------------------------
def cmd_check(args: argparse.Namespace) -> int:
    from generator.pipeline import DesignReport

    report = DesignReport(_design(args.spec))
    _show(report, args.json)
    return EXIT_OK            # a failing rank condition is bad input: design() raised already


def _show(result: Any, as_json: bool, file: Any = None) -> None:
    """A command's result (``to_json()`` and ``summary()``) on stdout (or ``file``)."""
    if as_json:
        print(json_text(result.to_json()), file=file)
    else:
        for line in result.summary():
            print(line, file=file)


# -- verify -------------------------------------------------------------------------------------
def cmd_verify(args: argparse.Namespace) -> int:
    from generator.checks.verify import verify

    d = generator.design(_spec(args))
    result = verify(d)
    if args.json:
        print(json_text(result.to_json()))
    else:
        print(f"{d.name}: {sum(c.ok for c in result.checks)} of {len(result.checks)} checks pass")
        for line in result.summary():
            print(f"  {line}")
    return EXIT_OK if result.ok else EXIT_FAILED


# -- diagnose -----------------------------------------------------------------------------------
def cmd_diagnose(args: argparse.Namespace) -> int:
    from generator.checks.diagnose import diagnose

    d = generator.design(_spec(args))
    result = diagnose(d)
    if args.json:
        print(json_text(result.to_json()))
    else:
        print(f"{d.name}:")
        for line in result.summary():
            print(f"  {line}")
    return EXIT_OK


# -- run ----------------------------------------------------------------------------------------
def cmd_run(args: argparse.Namespace) -> int:
    from generator.tools import report

    spec = _spec(args)
    outdir = Path(args.output) if args.output else Path("out") / spec.name
    try:
        states = None if args.plot_states is None else report.state_indices(
            [s.strip() for s in args.plot_states.split(",")], spec.states)
    except ValueError as exc:
        raise UsageError(f"--plot-states: {exc}") from None
    result = generator.run(spec, outdir, force=args.force, progress=_bar("intervals"),
                           say=print, states=states, animate=args.animate)
    for line in result.summary():
        print(line)
    return EXIT_OK if result.ok else EXIT_FAILED


def _end_bars() -> int:
    """End the lines of the progress bars still drawing (after Ctrl-C); how many there were."""
    progress = sys.modules.get("generator.tools.progress")
    return progress.close_all() if progress is not None else 0


def _bar(unit: str) -> Callable[[int, int], None]:
    """A progress bar on stderr (tqdm, with the rate and the time left), drawn only when stderr
    is a terminal and not with -q (which sets the log level to ERROR)."""
    from generator.tools.progress import bar

    quiet = not logging.getLogger("generator").isEnabledFor(logging.WARNING)
    return bar(unit, disable=quiet or not sys.stderr.isatty())


# -- generate -----------------------------------------------------------------------------------
def cmd_generate(args: argparse.Namespace) -> int:
    from generator import output
    from generator.codegen import package as codegen

    from generator.codegen.lanes import LANE_RANGE

    if args.lanes is not None and args.lanes not in LANE_RANGE:
        raise UsageError(f"--lanes: must be between 1 and {LANE_RANGE[-1]}, got {args.lanes}")
    spec = generator.load_spec(args.spec)
    outdir = Path(args.output) if args.output else Path("generated") / spec.name
    output.check_writable(outdir, args.force)
    d = generator.design(spec)
    files = codegen.render(d, args.precision, lanes=args.lanes)
    written = output.write(files, outdir, force=args.force)
    ops = json.loads(files["manifest.json"])["ops"]
    print(f"{d.name}: wrote {len(files)} files ({args.precision}) to {written}")
    print("  kernel operations: " + ", ".join(f"{k} {v}" for k, v in ops.items()))
    for w in d.warnings:
        print(f"  warning: {w}")
    return EXIT_OK


# -- target-test --------------------------------------------------------------------------------
def cmd_target_test(args: argparse.Namespace) -> int:
    from generator import targets
    from generator.targets.runner import target_test
    from generator.targets.toolchain import require_toolchain

    try:
        require_toolchain(TARGETS[args.target])
    except targets.ToolchainError as exc:
        raise UsageError(f"target-test: {exc}") from None
    d = _design(args.spec)
    try:
        result = target_test(d, args.target, args.precision)
    except (targets.TargetError, targets.TargetBuildError) as exc:
        print(f"nhoa-gen: target-test: {exc}", file=sys.stderr)
        return EXIT_FAILED
    if args.json:
        print(json_text(result.to_json()))
    else:
        for line in result.summary():
            print(line)
    return EXIT_OK if result.ok else EXIT_FAILED


# -- bench --------------------------------------------------------------------------------------
def cmd_bench(args: argparse.Namespace) -> int:
    from generator.tools import bench

    if not 1 <= args.intervals <= 1_000_000:
        raise UsageError(f"--intervals: must be between 1 and 1000000, got {args.intervals}")
    if not 1 <= args.repeats <= 1000:
        raise UsageError(f"--repeats: must be between 1 and 1000, got {args.repeats}")
    d = _design(args.spec)
    result = bench.bench(d, intervals=args.intervals, repeats=args.repeats,
                         callgrind=not args.no_callgrind, cse=args.casadi_cse)
    _show(result, args.json)
    return EXIT_OK if result.agree else EXIT_FAILED


# -- simulate -----------------------------------------------------------------------------------
def cmd_simulate(args: argparse.Namespace) -> int:
    from generator.tools.simulate import CasadiStepper, simulate

    spec = _spec(args)
    x0 = np.array(spec.x0, dtype=float)
    if args.output == "-" and args.json:
        raise UsageError("-o -: the CSV goes to stdout, where --json prints too; use a file "
                         "for -o or leave out --json")
    if args.output and args.output != "-":
        out = _resolve(args.output, "-o")
        if not out.parent.is_dir():
            raise UsageError(f"-o: directory {Path(args.output).parent} does not exist")
        if out.is_dir():
            raise UsageError(f"-o: {args.output} is a directory, not a file name")
    d = generator.design(spec)
    intervals = spec.intervals()
    if args.backend == "c":
        from generator.tools.simulate import simulate_compiled
        traj = simulate_compiled(d, generator.build(d), x0, intervals,
                                 progress=_bar("intervals"))
    else:
        if args.backend == "reference":
            from generator.checks.reference import Reference
            stepper: Any = Reference(d)
        else:
            stepper = CasadiStepper(d)
        traj = simulate(d, stepper, x0, intervals)
    if args.output:
        from generator.tools.simulate import trajectory_csv
        output.write_file(args.output if args.output == "-" else out, trajectory_csv(d, traj))
    from generator.pipeline import Simulation
    result = Simulation(d, traj, args.backend)
    _show(result, args.json, sys.stderr if args.output == "-" else None)   # stdout: the CSV
    return EXIT_OK if result.ok else EXIT_FAILED


def _resolve(text: str, option: str) -> Path:
    """The absolute path of an output option; a loop of links is bad input naming it."""
    try:
        return output.resolve(Path(text))
    except OutputError as exc:
        raise UsageError(f"{option}: {exc}") from None


def cmd_cache(args: argparse.Namespace) -> int:
    from generator.runtime import bindings

    try:
        root, cap = bindings.cache_dir(), bindings.cache_max_bytes()
        removed = bindings.clear() if args.action == "clear" else []
        entries = bindings.entries()
    except (bindings.CacheError, OSError) as exc:
        print(f"nhoa-gen: error: cache: {one_line(str(exc))}", file=sys.stderr)
        return EXIT_BAD_INPUT
    total = sum(e.bytes for e in entries)
    if args.json:
        print(json_text({"directory": str(root), "max_bytes": cap, "bytes": total,
                          "removed": removed,
                          "entries": [{"key": e.key, "bytes": e.bytes, "last_used": e.last_used}
                                      for e in entries]}))
        return EXIT_OK
    if args.action == "clear":
        print(f"removed {len(removed)} entries from {root}")
    cap_text = f"{cap / 2**20:.0f} MB" if cap else "no cap"
    print(f"{root}: {len(entries)} entries, {total / 2**20:.1f} MB (cap {cap_text}, "
          f"NHOA_GEN_CACHE_MAX_MB)")
    for e in reversed(entries):                     # most recently used first
        print(f"  {e.key}  {e.bytes / 2**10:.0f} kB")
    return EXIT_OK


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


# -- sweep --------------------------------------------------------------------------------------
def _sweep_parser(sub: Any) -> None:
    sw = sub.add_parser("sweep", help="Monte Carlo sweep: many free-space starts (and a grid of "
                                      "eps, gamma, substeps) on the generated C")
    sw.add_argument("spec", help="spec file (TOML)")
    sw.add_argument("--samples", type=int, required=True, help="starts drawn in the free space")
    sw.add_argument("--seed", type=int, default=0, help="seed of the starts (default 0)")
    sw.add_argument("--duration", type=float, help="simulated time (default: the spec's)")
    sw.add_argument("--vary", help="runtime grid, crossed: eps=0.25:1.0:4,gamma=0.5,substeps=50 "
                                   "(start:stop:count or one value)")
    sw.add_argument("--tolerance", type=float,
                    help="reached: |x - x*| below this (default 1%% of the box diagonal)")
    where = sw.add_mutually_exclusive_group()
    where.add_argument("--workers", type=int, help="local processes (default: the cores)")
    where.add_argument("--scheduler", help="dask.distributed scheduler address (host:port)")
    sw.add_argument("--no-lanes", dest="lanes", action="store_false",
                    help="the scalar batch, for comparison (the lanes' outcomes are the same bit "
                         "for bit, or within sin/cos roundoff where a field takes them)")
    sw.add_argument("-o", "--output", help="per-trajectory records, .parquet or .csv")
    sw.add_argument("--plot", help="PNG of the starts by outcome (default: next to -o)")
    sw.add_argument("--plot-states", help="the two states of the PNG, e.g. x1,x3 "
                                          "(default: the first two)")
    sw.add_argument("--json", action="store_true", help="print the summary as JSON")


def cmd_sweep(args: argparse.Namespace) -> int:
    from generator.tools import sweep
    from generator.output import write_file
    from generator.symbolic.freespace import FreeSpaceError

    if not 1 <= args.samples <= 10_000_000:
        raise UsageError(f"--samples: must be between 1 and 10000000, got {args.samples}")
    if args.seed < 0:
        raise UsageError(f"--seed: must be 0 or more, got {args.seed}")
    if args.workers is not None and not 1 <= args.workers <= 1024:
        raise UsageError(f"--workers: must be between 1 and 1024, got {args.workers}")
    if args.tolerance is not None and not (math.isfinite(args.tolerance) and args.tolerance > 0):
        raise UsageError(f"--tolerance: must be positive, got {args.tolerance:g}")
    output = _sweep_path(args.output, "-o", (".parquet", ".csv"))
    plot = _sweep_path(args.plot, "--plot", (".png",))
    if plot is None and output is not None:
        plot = output.with_suffix(".png")
    if output is not None and output.suffix == ".parquet":
        _need("pyarrow", "-o: a .parquet output needs pyarrow")
    client = None
    if args.scheduler:
        _need("distributed", "--scheduler: needs dask.distributed")
    spec = generator.load_spec(args.spec)
    pair = _plot_states(args.plot_states, spec)
    d = generator.design(spec)
    try:
        points = sweep.parse_vary(args.vary, d)
        sweep.check_size(args.samples, len(points))
    except sweep.SweepError as exc:
        raise UsageError(str(exc)) from None
    duration = spec.duration if args.duration is None else args.duration
    problem = duration_error(duration, min(p.epsilon for p in points),
                             max(p.epsilon for p in points))
    if problem:
        raise UsageError(f"--duration: {problem}")
    if args.scheduler:
        from dask.distributed import Client
        try:
            client = Client(args.scheduler, timeout=10)
        except (OSError, TimeoutError, ValueError) as exc:   # ValueError: a malformed address
            raise UsageError(f"--scheduler: cannot connect to {args.scheduler}: "
                             f"{one_line(str(exc))}") from None
    workers = args.workers or os.cpu_count() or 1
    with sweep.StopFlag() as stop:      # Ctrl-C is a flag until every output is written
        try:
            result = sweep.run(d, args.samples, args.seed, duration, points, args.tolerance,
                               workers=workers, client=client, progress=_bar("trajectories"),
                               stop=stop, lanes=args.lanes)
        except FreeSpaceError as exc:
            raise UsageError(f"--samples: cannot draw {args.samples} starts: {exc}") from None
        finally:
            if client is not None:
                client.close()
        shown = sweep.SweepResult.of(result)
        rec = shown.records
        if result.finished:             # an early Ctrl-C must not replace earlier outputs
            if output is not None:
                write_file(output, sweep.parquet_bytes(rec) if output.suffix == ".parquet"
                           else sweep.csv_text(rec))
            if plot is not None:
                write_file(plot, sweep.figure_png(result, rec, pair))
        _show(shown, args.json)
        kept = f" in {output}" if output is not None and result.finished else ""
        if result.interrupted or stop.requested.is_set():
            _end_bars()
            if not result.finished:
                kept = " (nothing written)"
            how = "terminated" if stop.signum == signal.SIGTERM else "interrupted"
            print(f"nhoa-gen: {how}: kept {result.finished} of {len(result.jobs)} batches "
                  f"({shown.trajectories} trajectories){kept}", file=sys.stderr)
            return EXIT_TERMINATED if stop.signum == signal.SIGTERM else EXIT_INTERRUPTED
        if result.error:
            print(f"nhoa-gen: error: {one_line(result.error)}{kept}", file=sys.stderr)
            return EXIT_FAILED
    return EXIT_FAILED if bool((rec["status"] != 0).any()) else EXIT_OK   # left D, or an error


def _sweep_path(text: str | None, option: str, suffixes: tuple[str, ...]) -> Path | None:
    if text is None:
        return None
    path = Path(text)
    if path.suffix.lower() not in suffixes:
        raise UsageError(f"{option}: expected a {' or '.join(suffixes)} file, got {text}")
    resolved = _resolve(text, option)
    above = next(p for p in resolved.parents if p.exists())    # a missing rest is created
    if not above.is_dir():
        raise UsageError(f"{option}: {above} is not a directory")
    if resolved.is_dir():
        raise UsageError(f"{option}: {text} is a directory, not a file name")
    return resolved


def _need(module: str, what: str) -> None:
    import importlib.util
    if importlib.util.find_spec(module) is None:
        raise UsageError(f"{what}: {module} is not installed (pip install 'nhoa-gen[sweep]')")


def _plot_states(text: str | None, spec: Spec) -> tuple[int, int]:
    if text is None:
        return (0, 1) if spec.n > 1 else (0, 0)
    names = [s.strip() for s in text.split(",")]
    if len(names) != 2 or any(s not in spec.states for s in names):
        raise UsageError(f"--plot-states: expected two of {', '.join(spec.states)}, got {text}")
    return spec.states.index(names[0]), spec.states.index(names[1])



# -- schema, init, completion -------------------------------------------------------------------
def _spec_tools_parsers(sub: Any) -> None:
    sub.add_parser("schema", help="print the JSON Schema of the spec format (for editors)")
    init = sub.add_parser("init", help="write a commented spec skeleton NAME.toml")
    init.add_argument("name", help="the model name: a C identifier (the file is NAME.toml)")
    init.add_argument("-o", "--output", help="the file to write (default: NAME.toml; - for "
                                             "stdout)")
    init.add_argument("--force", action="store_true", help="overwrite an existing file")
    comp = sub.add_parser("completion", help="print a shell completion script")
    comp.add_argument("shell", choices=["bash", "zsh", "fish"],
                      help="bash: eval \"$(nhoa-gen completion bash)\" in ~/.bashrc; zsh: the same "
                           "in ~/.zshrc; fish: nhoa-gen completion fish | source")


def cmd_schema(args: argparse.Namespace) -> int:
    from generator.spec.schema import json_schema

    print(json_text(json_schema()))
    return EXIT_OK


def cmd_init(args: argparse.Namespace) -> int:
    from generator.spec.reader import validate_name
    from generator.spec.skeleton import skeleton

    problem = validate_name(args.name)
    if problem:
        return _init_error(f"NAME: {problem}")
    if args.output == "-":
        output.write_file("-", skeleton(args.name))
        return EXIT_OK
    path = Path(args.output or f"{args.name}.toml")
    if not path.parent.is_dir():
        return _init_error(f"-o: directory {path.parent} does not exist")
    try:
        resolved = output.resolve(path)
    except OutputError as exc:
        return _init_error(f"-o: {exc}")
    if resolved.is_dir():
        return _init_error(f"{path}: is a directory, not a file name")
    if resolved.exists() and not args.force:
        return _init_error(f"{path}: exists; use --force to overwrite it")
    output.write_file(resolved, skeleton(args.name))
    print(f"wrote {path}: edit it, then nhoa-gen check {path}")
    return EXIT_OK


def _init_error(message: str) -> int:
    print(f"nhoa-gen: error: init: {one_line(message)}", file=sys.stderr)
    return EXIT_BAD_INPUT


def cmd_completion(args: argparse.Namespace) -> int:
    from generator.completion import script

    print(script(parser(), args.shell), end="")
    return EXIT_OK


if __name__ == "__main__":
    sys.exit(entry())
