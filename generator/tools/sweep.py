"""Monte Carlo sweeps: many starts, crossed with a grid of runtime constants, on the compiled C.

The starts are drawn uniformly in the sampling box and kept where every beta_j > 0 (rejection,
reproducible from the seed); every start runs under every grid point (eps, gamma, substeps:
runtime arguments of ``<name>_simulate_batch``, so one compiled package serves the sweep). The
work is cut into batches of :data:`BATCH` trajectories whatever the number of workers, and each
trajectory is computed by the same C from the same inputs, so the records, ordered by grid point
and start, are identical on any backend: in this process (one worker), a local process pool, or
a dask.distributed cluster. The workers receive the package's source files once (the pool's
initializer, or one dask scatter) and build them through the cached build of
:func:`generator.bindings.build_package` (once per machine and package); nothing compiled is
shipped, and a batch carries only its starts and constants.
"""
from __future__ import annotations

import contextlib
import json
import logging
import math
import signal
import threading
import time
import uuid
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, NoReturn, Sequence

import numpy as np

from ..runtime import bindings
from ..symbolic import freespace
from ..symbolic import designer as symbolic
from ..runtime.bindings import NO_SAFE_STEP, OK, STATUS, STEP_LEFT_FREE_SPACE, WORK_BUDGET
from ..spec import potentials
from ..spec.reader import EPSILON_RANGE, MAX_GAMMA, interval_count
from ..symbolic.designer import Design

BATCH = 64                              # trajectories per task, fixed: results do not depend on it
MAX_TRAJECTORIES = 10_000_000           # samples x grid points
DRAWS_PER_START = 100                   # the sampler's budget: a free space down to 1 % of the box
MIN_DRAWS = 10_000_000
POLL_S = 0.1                            # how often a pool or cluster wait looks for Ctrl-C
QUANTILES = (0.0, 0.05, 0.25, 0.5, 0.75, 0.95, 1.0)
RUNTIME = {"eps": "epsilon", "epsilon": "epsilon", "gamma": "gamma", "substeps": "substeps"}
NEEDS_PACKAGE = ("kappa", "obstacles", "workspace", "target", "fields", "bounds")  # + potentials
Progress = Callable[[int, int], None]
log = logging.getLogger(__name__)


class SweepError(ValueError):
    """A bad sweep argument: ``field`` names the option (``--vary``, ``--samples``, ...)."""

    def __init__(self, field_name: str, message: str) -> None:
        self.field = field_name
        super().__init__(f"{field_name}: {message}")


# -- the parameter grid ---------------------------------------------------------------------------
@dataclass(frozen=True)
class Point:
    """One grid point: the runtime constants of a batch."""

    epsilon: float
    gamma: float
    substeps: int

    def intervals(self, duration: float) -> int:
        return interval_count(duration, self.epsilon)


def parse_vary(text: str | None, design: Design) -> list[Point]:
    """``eps=0.25:1.0:4,gamma=0.5`` or ``eps=0.1,0.2,0.5`` (``start:stop:count``, one value, or
    a list of them, each after the name or a comma) crossed in the order given; the design's
    own value for what is not varied. Only runtime constants may vary: kappa, the obstacles and
    the rest change the compiled package."""
    values: dict[str, list[float]] = {}
    items: list[tuple[str, list[str]]] = []       # (NAME=..., the values' texts)
    for piece in (text.split(",") if text else []):
        if "=" in piece or not items:
            items.append((piece.strip(), [piece.partition("=")[2]]))
        else:                                     # a further value of the NAME before it
            items[-1][1].append(piece)
    for item, texts in items:
        name, sep, _ = item.partition("=")
        name = name.strip()
        if name in NEEDS_PACKAGE or name in potentials.keys():
            raise SweepError("--vary", f"{name} changes the compiled package (P, its gradient "
                             f"and the betas are printed into it); regenerate with a spec per "
                             f"{name} value instead")
        if not sep or name not in RUNTIME:
            raise SweepError("--vary", f"expected NAME=start:stop:count or NAME=v1,v2,... with "
                             f"NAME one of eps, gamma, substeps, got {item!r}")
        key = RUNTIME[name]
        if key in values:
            raise SweepError("--vary", f"{name} is given twice")
        values[key] = [v for t in texts for v in _range(name, t.strip())]
        repeated = sorted({v for v in values[key] if values[key].count(v) > 1})
        if repeated:
            raise SweepError("--vary", f"{name} = {repeated[0]:g} is given more than once "
                             f"(in {','.join([item, *texts[1:]])!r}): each grid point must be "
                             f"distinct")
    eps = values.get("epsilon", [design.epsilon])
    gamma = values.get("gamma", [design.gamma])
    subs = values.get("substeps", [float(design.substeps)])
    lo, hi = EPSILON_RANGE
    for v in eps:
        if not (math.isfinite(v) and lo <= v <= hi):
            raise SweepError("--vary", f"eps must be between {lo:g} and {hi:g}, got {v:g}")
    for v in gamma:
        if not (math.isfinite(v) and 0 < v <= MAX_GAMMA):
            raise SweepError("--vary", f"gamma must be in (0, {MAX_GAMMA:g}], got {v:g}")
    for v in subs:
        if v != round(v) or v < 1 or design.substeps % round(v):
            raise SweepError("--vary", f"substeps = {v:g} must divide the package's SUBSTEPS = "
                             f"{design.substeps} (the phase table is compiled for it); "
                             f"regenerate with a multiple of every substeps you need")
    return [Point(float(e), float(g), int(round(s))) for e in eps for g in gamma for s in subs]


def check_size(samples: int, points: int) -> None:
    """At most :data:`MAX_TRAJECTORIES` trajectories (every job is built up front)."""
    if samples * points > MAX_TRAJECTORIES:
        raise SweepError("--samples", f"{samples} starts x {points} grid points = "
                         f"{samples * points} trajectories, more than {MAX_TRAJECTORIES}")


def _range(name: str, text: str) -> list[float]:
    parts = text.split(":")
    try:
        if len(parts) == 1:
            return [float(parts[0])]
        if len(parts) == 3:
            start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
            if 1 <= count <= 1000 and math.isfinite(start) and math.isfinite(stop):
                return [float(v) for v in np.linspace(start, stop, count)]
    except ValueError:
        pass
    raise SweepError("--vary", f"{name}={text}: expected start:stop:count (count 1 .. 1000), "
                     f"one number or a list of them (v1,v2,...)")


# -- the starts -----------------------------------------------------------------------------------
def sample_starts(design: Design, count: int, seed: int = 0) -> np.ndarray:
    """``count`` states uniform in the free space inside the sampling box, from ``seed``; the
    draws allowed grow with ``count`` (:class:`generator.freespace.FreeSpaceError` past them)."""
    box = np.array(design.rank.box, dtype=float)
    return freespace.sample(box, count, symbolic.batch(design.symbolic.betas_fun), seed,
                            max_draws=max(MIN_DRAWS, DRAWS_PER_START * count))


# -- the work -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """One task: starts[lo:hi] under one grid point."""

    index: int
    point: int
    lo: int
    hi: int


def jobs(samples: int, points: int) -> list[Job]:
    out: list[Job] = []
    for p in range(points):
        for lo in range(0, samples, BATCH):
            out.append(Job(len(out), p, lo, min(lo + BATCH, samples)))
    return out


_LOADED: dict[str, bindings.Controller] = {}
_WORKER: list[bindings.Controller] = []         # a pool worker's controller (its initializer)


def _controller(files: dict[str, str]) -> bindings.Controller:
    """The package's controller in this process (built or taken from the cache once)."""
    key = json.loads(files["manifest.json"])["package_sha256"]
    if key not in _LOADED:
        _LOADED[key] = bindings.build_package(files)
    return _LOADED[key]


def run_job(files: dict[str, str], starts: np.ndarray, point: Point, intervals: int,
            target: Sequence[float], tolerance: float, plan: Any = None, lanes: bool = False
            ) -> dict[str, np.ndarray]:
    """One batch on the compiled C (runs in a worker)."""
    return _batch(_controller(files), starts, point, intervals, target, tolerance, plan, lanes)


def _batch(ctl: bindings.Controller, starts: np.ndarray, point: Point, intervals: int,
           target: Sequence[float], tolerance: float, plan: Any, lanes: bool
           ) -> dict[str, np.ndarray]:
    """``<name>_simulate_batch`` (``lanes``: ``<name>_simulate_lanes``, see :func:`use_lanes`),
    or with a waypoint plan (:class:`waypoints.Plan`) the switching rule over the C safe step
    (the package's eps, gamma and substeps; one trajectory at a time, no lanes)."""
    if plan is not None:
        from . import waypoints
        return waypoints.simulate_batch(ctl, starts, intervals, plan, target, tolerance)
    return ctl.simulate_batch(starts, intervals, epsilon=point.epsilon, gamma=point.gamma,
                              substeps=point.substeps, target=target, tolerance=tolerance,
                              lanes=lanes)


def use_lanes(files: dict[str, str], plan: Any, lanes: bool) -> bool:
    """Whether the batches run in SIMD lanes (``<name>_simulate_lanes``: the scalar batch's
    outcomes, bit for bit where no lane kernel takes sin/cos of the state, the manifest's
    ``lanes_bit_for_bit``, else within their roundoff): asked for, and where
    the kernels vectorize (the manifest's ``lanes_vectorized``: not with libm's tan, exp, ... of
    the state) and no waypoint plan runs trajectory by trajectory."""
    return lanes and plan is None and bool(json.loads(files["manifest.json"])["lanes_vectorized"])


def _ignore_sigint(files: dict[str, str]) -> None:
    """Pool initializer: Ctrl-C is the parent's to handle; build the package once and keep it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _WORKER[:] = [_controller(files)]


def run_pooled(starts: np.ndarray, point: Point, intervals: int, target: Sequence[float],
               tolerance: float, plan: Any = None, lanes: bool = False
               ) -> dict[str, np.ndarray]:
    """One batch in a pool worker, on the controller its initializer built (no files sent)."""
    return _batch(_WORKER[0], starts, point, intervals, target, tolerance, plan, lanes)


@contextlib.contextmanager
def _sigint_blocked() -> Iterator[None]:
    """SIGINT blocked in this thread: processes started meanwhile inherit the blocked mask
    (fork and exec keep it), so a terminal's Ctrl-C, sent to the whole process group, never
    reaches a pool worker, not even while it imports. A SIGINT arriving meanwhile is either
    taken by another thread of this process (the handler only sets the stop flag) or stays
    pending and is delivered here when the mask is restored."""
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)


@dataclass
class Sweep:
    """What a sweep ran and what came back (``done[j]`` is job j's result, or None)."""

    design: Design
    starts: np.ndarray
    points: list[Point]
    duration: float
    tolerance: float
    seed: int
    jobs: list[Job]
    done: list[dict[str, np.ndarray] | None] = field(default_factory=list)
    wall_s: float = 0.0
    workers: int = 1
    backend: str = "serial"
    interrupted: bool = False
    error: str | None = None            # a worker process died (not Ctrl-C): what happened
    plan: Any = None                    # the waypoint plan (waypoints.Plan) the runs follow
    lanes: bool = False                 # the batches run in SIMD lanes (use_lanes)

    @property
    def finished(self) -> int:
        return sum(r is not None for r in self.done)


def run(design: Design, samples: int, seed: int = 0, duration: float | None = None,
        points: list[Point] | None = None, tolerance: float | None = None, workers: int = 1,
        client: Any = None, progress: Progress | None = None,
        stop: "StopFlag | None" = None, waypoints: Any = None, lanes: bool = True) -> Sweep:
    """Run a sweep: in this process (``workers == 1``), on a local process pool of ``workers``,
    or on the dask.distributed ``client``. Ctrl-C (KeyboardInterrupt) stops it: the finished
    batches are kept and ``interrupted`` is set. ``stop``: a caller's :class:`StopFlag` that
    stays installed after the run (Ctrl-C while it writes the outputs is then a flag too).
    ``waypoints``: a :class:`generator.tools.waypoints.Plan`, ``False`` for none; by default the
    spec's (``navigation.waypoints``, with the safe step on). ``lanes``: run the batches in SIMD
    lanes where they vectorize (:func:`use_lanes`); False: the scalar batch, for comparison (the
    records are the same bit for bit where the manifest says ``lanes_bit_for_bit``)."""
    from ..codegen import package as codegen

    points = points or [Point(design.epsilon, design.gamma, design.substeps)]
    check_size(samples, len(points))
    plan = _plan(design, points, waypoints)
    files = codegen.render(design)
    with contextlib.nullcontext(stop) if stop is not None else StopFlag() as flag:
        log.info("%s: drawing %d starts in the free space (seed %d)", design.name, samples,
                 seed)
        with flag.raising():        # Ctrl-C while sampling: KeyboardInterrupt, nothing to keep
            starts = sample_starts(design, samples, seed)
        sweep = Sweep(design=design, starts=starts, points=points,
                      duration=float(design.spec.duration if duration is None else duration),
                      tolerance=default_tolerance(design) if tolerance is None else tolerance,
                      seed=seed, jobs=jobs(samples, len(points)), plan=plan,
                      lanes=use_lanes(files, plan, lanes))
        sweep.done = [None] * len(sweep.jobs)
        log.info("%s: %d trajectories (%d starts x %d grid points) in %d batches of up to %d",
                 design.name, samples * len(points), samples, len(points), len(sweep.jobs),
                 BATCH)
        clock = time.perf_counter()
        try:
            flag.check()
            if client is not None:
                sweep.backend = "dask"
                sweep.workers = max(1, len(client.scheduler_info()["workers"]))
                _collect(sweep, _dask(sweep, files, client, flag), progress)
            elif workers > 1:
                sweep.backend, sweep.workers = "local", workers
                _local(sweep, files, workers, flag, progress)
            else:
                with flag.raising():
                    _collect(sweep, _serial(sweep, files), progress)
        except KeyboardInterrupt:
            sweep.interrupted = True
    sweep.wall_s = time.perf_counter() - clock
    log.debug("%s: %d of %d batches on %d worker(s) (%s) in %.3f s", design.name,
              sweep.finished, len(sweep.jobs), sweep.workers, sweep.backend, sweep.wall_s)
    return sweep


def _local(sweep: Sweep, files: dict[str, str], workers: int, stop: "StopFlag",
           progress: Progress | None) -> None:
    """The sweep on a pool of spawned processes (started with SIGINT blocked)."""
    from multiprocessing import resource_tracker
    resource_tracker.ensure_running()   # first: starting its process unblocks SIGINT again
    pool: ProcessPoolExecutor | None = None
    try:
        with _sigint_blocked():     # Python 3.11 spawns the workers inside submit()
            pool = ProcessPoolExecutor(workers, mp_context=_spawn(), initializer=_ignore_sigint,
                                       initargs=(files,))
            pending = {pool.submit(run_pooled, *_args(sweep, job)): job.index
                       for job in sweep.jobs}
        _collect(sweep, _pool(pending, stop), progress)
    except BrokenProcessPool as exc:    # a worker killed (in submit or later) by the same
        stop.check()                    # Ctrl-C; else it died (a crash, the OOM killer)
        sweep.error = f"a worker process died ({exc}); kept the {sweep.finished} batches it " \
                      f"finished before"
    finally:                # after Ctrl-C: drop the queued batches, let the running finish
        if pool is not None:
            pool.shutdown(wait=True, cancel_futures=True)


class Terminated(KeyboardInterrupt):
    """SIGTERM: the run stops as on Ctrl-C (the finished batches are kept), reported as
    terminated."""


class StopFlag:
    """Ctrl-C (SIGINT) or SIGTERM as a flag while a pool or a cluster runs. A KeyboardInterrupt
    raised by the signal handler inside ``concurrent.futures.wait`` (or dask's waits) can leave a
    future's lock held and hang the shutdown that follows; with this, the signal only sets
    ``requested`` (and ``signum``), the waits poll it every :data:`POLL_S` and raise
    KeyboardInterrupt (:class:`Terminated` for SIGTERM) themselves, holding no lock."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self) -> None:
        self.requested = threading.Event()
        self.signum: int | None = None      # the first signal that stopped the run
        self._raise = False
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> "StopFlag":
        if threading.current_thread() is threading.main_thread():
            for signum in self.SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handler)
        return self

    def _handler(self, signum: int, frame: Any) -> None:
        if self.signum is None:
            self.signum = signum
        self.requested.set()
        if self._raise:             # once: a second Ctrl-C cannot interrupt the cleanup
            self._raise = False
            self._stop()

    def _stop(self) -> NoReturn:
        raise Terminated if self.signum == signal.SIGTERM else KeyboardInterrupt

    @contextlib.contextmanager
    def raising(self) -> Iterator[None]:
        """Within: Ctrl-C also raises KeyboardInterrupt at once (the loop in this process)."""
        self._raise = True
        try:
            self.check()
            yield
        finally:
            self._raise = False

    def __exit__(self, *exc: Any) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)

    def check(self) -> None:
        if self.requested.is_set():
            self._stop()


def default_tolerance(design: Design) -> float:
    """1 % of the sampling box's diagonal."""
    box = np.array(design.rank.box, dtype=float)
    return 0.01 * float(np.linalg.norm(box[:, 1] - box[:, 0]))


def _args(sweep: Sweep, job: Job) -> tuple[Any, ...]:
    point = sweep.points[job.point]
    return (sweep.starts[job.lo:job.hi], point, point.intervals(sweep.duration),
            tuple(sweep.design.spec.target), sweep.tolerance, sweep.plan, sweep.lanes)


def _plan(design: Design, points: list[Point], waypoints: Any) -> Any:
    """The waypoint plan of a sweep (None: the C batch alone): given, or the spec's."""
    if waypoints is False or (waypoints is None and not (
            design.spec.waypoints.any and design.spec.safeguard.mode != "off")):
        return None
    own = Point(design.epsilon, design.gamma, design.substeps)
    if any(p != own for p in points):
        raise SweepError("--vary", "waypoints follow the package's eps, gamma and substeps "
                         "(its safe step); vary them in the spec, or sweep without waypoints")
    if waypoints is None:
        from . import waypoints as wp
        return wp.Plan.of(design)
    return waypoints


def _serial(sweep: Sweep, files: dict[str, str]) -> Iterator[tuple[int, dict]]:
    for job in sweep.jobs:
        yield job.index, run_job(files, *_args(sweep, job))


def _pool(pending: dict[Future, int], stop: StopFlag) -> Iterator[tuple[int, dict]]:
    while pending:
        finished, _ = wait(pending, timeout=POLL_S, return_when=FIRST_COMPLETED)
        for fut in finished:
            yield pending.pop(fut), fut.result()
        stop.check()


def _dask(sweep: Sweep, files: dict[str, str], client: Any, stop: StopFlag
          ) -> Iterator[tuple[int, dict]]:
    from dask.distributed import as_completed

    [shipped] = client.scatter([files], broadcast=True, hash=False)   # one dict, every worker
    run_id = uuid.uuid4().hex
    futures = {client.submit(run_job, shipped, *_args(sweep, job), pure=False,
                             key=f"nhoa-sweep-{run_id}-{job.index}"): job.index
               for job in sweep.jobs}
    waiting = as_completed(futures)
    try:
        while not waiting.is_empty():
            ready = waiting.next_batch(block=False)
            for fut in ready:
                yield futures[fut], fut.result()
            stop.check()
            if not ready:
                time.sleep(POLL_S / 10)
    finally:
        client.cancel(list(futures))


def _collect(sweep: Sweep, results: Iterator[tuple[int, dict]], progress: Progress | None
             ) -> None:
    total = len(sweep.starts) * len(sweep.points)
    done = 0
    if progress:
        progress(0, total)
    for index, result in results:
        sweep.done[index] = result
        job = sweep.jobs[index]
        done += job.hi - job.lo
        if progress:
            progress(done, total)


def _spawn() -> Any:
    import multiprocessing
    return multiprocessing.get_context("spawn")


# -- records and summary --------------------------------------------------------------------------
def records(sweep: Sweep, groups: "Groups | None" = None) -> dict[str, np.ndarray]:
    """One row per finished trajectory, ordered by grid point and start (column -> array)."""
    states, n = sweep.design.spec.states, sweep.design.n
    groups = groups or Groups.of(sweep)
    parts: list[dict[str, np.ndarray]] = [{
        "sample": np.zeros(0, np.int64), "epsilon": np.zeros(0), "gamma": np.zeros(0),
        "substeps": np.zeros(0, np.int64), "start": np.zeros((0, n)),
        "intervals": np.zeros(0, np.int64), "status": np.zeros(0, np.int64),
        "completed": np.zeros(0, np.int64), "first_within": np.zeros(0, np.int64),
        "x": np.zeros((0, n)), "distance": np.zeros(0), "min_clearance": np.zeros(0),
        "max_control": np.zeros(0), "time": np.zeros(0), "time_within": np.zeros(0),
        "attempts": np.zeros(0, np.int64), "substeps_done": np.zeros(0, np.int64),
        "min_epsilon": np.zeros(0)}]
    for job, res in zip(sweep.jobs, sweep.done):
        if res is not None:
            p, k = sweep.points[job.point], job.hi - job.lo
            parts.append(res | {
                "substeps_done": res["substeps"],
                "sample": np.arange(job.lo, job.hi), "epsilon": np.full(k, p.epsilon),
                "gamma": np.full(k, p.gamma), "substeps": np.full(k, p.substeps),
                "start": sweep.starts[job.lo:job.hi],
                "intervals": np.full(k, p.intervals(sweep.duration))})
    col = {key: np.concatenate([part[key] for part in parts]).astype(
        np.int64 if parts[0][key].dtype == np.int64 else float) for key in parts[0]}
    # held by the safe step within the tolerance (no interval lowers P there) is arrived too
    reached = np.isin(col["status"], (OK, NO_SAFE_STEP)) & (col["distance"] < sweep.tolerance)
    out = {key: col[key] for key in ("sample", "epsilon", "gamma", "substeps")}
    out |= {f"start_{s}": col["start"][:, i] for i, s in enumerate(states)}
    out |= {key: col[key] for key in ("status", "completed", "intervals")}
    out["reached"] = reached
    out["time_to_target"] = np.where(reached & (col["first_within"] >= 0),
                                     col["time_within"], np.nan)
    out["time"] = col["time"]
    out["attempts"] = col["attempts"]
    out["rk4_substeps"] = col["substeps_done"]
    out["min_epsilon"] = col["min_epsilon"]
    out |= {f"final_{s}": col["x"][:, i] for i, s in enumerate(states)}
    out["final_distance"] = col["distance"]
    out["min_beta"] = col["min_clearance"]       # min_j beta_j, not a distance
    out["max_control"] = col["max_control"]
    out["outcome"] = np.array([groups.label(int(st), bool(r), x) for st, r, x in
                               zip(col["status"], reached, col["x"])], dtype=object)
    return out


@dataclass(frozen=True)
class Groups:
    """Labels the failing ends: near a critical point of P other than the target (from
    :func:`generator.diagnose.critical_points`, within the tolerance), or a timeout."""

    points: tuple[Any, ...]
    tolerance: float

    @classmethod
    def of(cls, sweep: Sweep) -> "Groups":
        stalled = False
        for job, res in zip(sweep.jobs, sweep.done):
            if res is not None:
                stalled |= bool(np.any((res["status"] == OK)
                                       & (res["distance"] >= sweep.tolerance)))
        if not stalled:
            return cls((), sweep.tolerance)
        from ..checks.diagnose import critical_points
        cps = tuple(c for c in critical_points(sweep.design) if not c.is_target)
        return cls(cps, sweep.tolerance)

    def label(self, status: int, reached: bool, x: np.ndarray) -> str:
        if reached:
            return "reached"
        if status == STEP_LEFT_FREE_SPACE:
            return "left the free space"
        if status != OK:
            return f"status {status}: {STATUS.get(status, 'unknown')}"
        for c in self.points:
            if np.linalg.norm(x - np.array(c.x)) < self.tolerance:
                kind = "spurious minimum" if c.kind == "minimum" else c.kind
                where = ", ".join(f"{v if abs(v) > 1e-9 else 0.0:.4g}" for v in c.x)
                return f"{kind} at ({where})"
        return "timeout"


def wilson(successes: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """The Wilson score interval (95 % by default) for a binomial proportion."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return (max(0.0, centre - half), min(1.0, centre + half))


def _quantiles(values: np.ndarray) -> dict[str, float] | None:
    values = values[np.isfinite(values)]
    if not len(values):
        return None
    return {f"{q:g}": float(np.quantile(values, q)) for q in QUANTILES}


def _figures(rec: dict[str, np.ndarray], rows: np.ndarray) -> dict[str, Any]:
    """The per-outcome figures of the rows selected by the mask ``rows``."""
    n = int(np.count_nonzero(rows))
    reached = int(np.count_nonzero(rec["reached"][rows]))
    clearance = rec["min_beta"][rows]
    nan = np.isnan(clearance)
    control = rec["max_control"][rows]
    control = control[np.isfinite(control)]
    groups: dict[str, int] = {}
    for label in rec["outcome"][rows]:
        if label != "reached":
            groups[label] = groups.get(label, 0) + 1
    lo, hi = wilson(reached, n)
    return {
        "trajectories": n,
        "reached": reached,
        "collisions": int(np.count_nonzero(rec["status"][rows] == STEP_LEFT_FREE_SPACE)),
        "min_beta": float(np.min(clearance[~nan])) if np.any(~nan) else None,
        "final_distance_quantiles": _quantiles(rec["final_distance"][rows]),
        "time_to_target_quantiles": _quantiles(rec["time_to_target"][rows]),
        "failure_groups": [{"outcome": k, "count": v} for k, v in
                           sorted(groups.items(), key=lambda kv: (-kv[1], kv[0]))],
        "success_rate": reached / n if n else None,
        "success_ci95": [lo, hi],
        "max_control": float(np.max(control)) if len(control) else None,
        "nan_min_betas": int(np.count_nonzero(nan)),
        "held": int(np.count_nonzero(rec["status"][rows] == NO_SAFE_STEP)),
        "work_budget": int(np.count_nonzero(rec["status"][rows] == WORK_BUDGET)),
        "attempts_per_interval": _ratio(rec["attempts"][rows], rec["completed"][rows]),
        "substeps_per_time": _ratio(rec["rk4_substeps"][rows], rec["time"][rows]),
        "min_epsilon_quantiles": _quantiles(rec["min_epsilon"][rows]),
    }


def _ratio(num: np.ndarray, den: np.ndarray) -> float | None:
    """sum(num) / sum(den), None when the denominator is 0."""
    total = float(np.sum(den))
    return float(np.sum(num)) / total if total > 0 else None


@dataclass(frozen=True)
class SweepResult:
    """What ``sweep`` shows: the run and its records (:func:`records`), as ``to_json()`` (the
    figures: the first ten keys in the order of issue 8, then the details) and ``summary()``
    (the findings as lines of text)."""

    sweep: Sweep
    records: dict[str, np.ndarray]

    @classmethod
    def of(cls, sweep: Sweep) -> "SweepResult":
        return cls(sweep, records(sweep))

    @property
    def trajectories(self) -> int:
        """The finished trajectories: starts x grid points when nothing was cut short."""
        return len(self.records["status"])

    def to_json(self) -> dict[str, Any]:
        sweep, rec = self.sweep, self.records
        head = _figures(rec, np.ones(self.trajectories, bool))
        out: dict[str, Any] = {k: head[k] for k in (
            "trajectories", "reached", "collisions", "min_beta",
            "final_distance_quantiles", "time_to_target_quantiles", "failure_groups")}
        out["trajectories_per_s"] = self.trajectories / sweep.wall_s if sweep.wall_s > 0 \
            else None
        out["wall_s"] = sweep.wall_s
        out["workers"] = sweep.workers
        out |= {k: head[k] for k in ("success_rate", "success_ci95", "max_control",
                                     "nan_min_betas")}
        out |= {"name": sweep.design.name, "starts": len(sweep.starts), "seed": sweep.seed,
                "duration": sweep.duration, "tolerance": sweep.tolerance,
                "backend": sweep.backend, "batch": BATCH, "lanes": sweep.lanes,
                "interrupted": sweep.interrupted,
                "batches": {"finished": sweep.finished, "total": len(sweep.jobs)}}
        out["grid"] = [{"epsilon": p.epsilon, "gamma": p.gamma, "substeps": p.substeps,
                        "intervals": p.intervals(sweep.duration)}
                       | _figures(rec, (rec["epsilon"] == p.epsilon)
                                  & (rec["gamma"] == p.gamma) & (rec["substeps"] == p.substeps))
                       for p in sweep.points]
        return out

    def summary(self) -> list[str]:
        s = self.to_json()
        lo, hi = s["success_ci95"]
        nan = float("nan")
        lines = [
            f"{s['name']}: {s['trajectories']} trajectories ({s['starts']} starts x "
            f"{len(s['grid'])} grid points, duration {s['duration']:g}) on {s['workers']} "
            f"worker(s) ({s['backend']}{', SIMD lanes' if s['lanes'] else ''}) in "
            f"{s['wall_s']:.2f} s, "
            f"{s['trajectories_per_s'] or 0:.0f} trajectories/s",
            f"  reached the target (|x - x*| < {s['tolerance']:.3g}): {s['reached']} "
            f"({100 * (s['success_rate'] or 0):.1f} %, 95 % CI {100 * lo:.1f} .. "
            f"{100 * hi:.1f} %)",
            f"  left the free space: {s['collisions']}; smallest min_j beta_j "
            f"{nan if s['min_beta'] is None else s['min_beta']:.4g}; largest |u_i| "
            f"{nan if s['max_control'] is None else s['max_control']:.4g}"]
        for key, what in (("final_distance_quantiles", "final distance"),
                          ("time_to_target_quantiles", "time to target")):
            q = s[key]
            if q:
                lines.append(f"  {what}: median {q['0.5']:.4g}, 5 % {q['0.05']:.4g}, 95 % "
                             f"{q['0.95']:.4g}, max {q['1']:.4g}")
        lines += [f"  failed: {g['count']:>7}  {g['outcome']}" for g in s["failure_groups"]]
        if len(s["grid"]) > 1:
            lines += [f"  eps {p['epsilon']:<6g} gamma {p['gamma']:<6g} substeps "
                      f"{p['substeps']:<4}: reached {p['reached']}/{p['trajectories']}, left the "
                      f"free space {p['collisions']}" for p in s["grid"]]
        return lines


# -- output ---------------------------------------------------------------------------------------
def table(rec: dict[str, np.ndarray]) -> Any:
    """The records as a pyarrow Table (needs pyarrow)."""
    import pyarrow as pa
    return pa.table({k: (pa.array(list(v), pa.string()) if v.dtype == object else pa.array(v))
                     for k, v in rec.items()})


def parquet_bytes(rec: dict[str, np.ndarray]) -> bytes:
    import io

    import pyarrow.parquet as pq
    buf = io.BytesIO()
    pq.write_table(table(rec), buf)
    return buf.getvalue()


def csv_text(rec: dict[str, np.ndarray]) -> str:
    """The records as CSV (floats in repr, so they read back exactly)."""
    import csv
    import io
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(list(rec))
    for row in zip(*rec.values()):
        writer.writerow([repr(float(v)) if isinstance(v, (float, np.floating)) else
                         (str(bool(v)).lower() if isinstance(v, (bool, np.bool_)) else v)
                         for v in row])
    return buf.getvalue()


OUTCOME_COLORS = {"reached": "C2", "left the free space": "C3", "timeout": "C7"}
OTHER_COLORS = ("C1", "C0", "C4", "C5", "C6", "C8", "C9")


def figure_png(sweep: Sweep, rec: dict[str, np.ndarray], states: tuple[int, int] = (0, 1),
               max_panels: int = 12) -> bytes:
    """:func:`figure` as PNG bytes."""
    from . import report

    return report.png(figure(sweep, rec, states, max_panels))


def figure(sweep: Sweep, rec: dict[str, np.ndarray], states: tuple[int, int] = (0, 1),
           max_panels: int = 12) -> Any:
    """The starts projected on two states, coloured by outcome, over the obstacles (sliced
    through the target in the other states), one panel per grid point, equal axes. Built with
    matplotlib's object API: the user's backend and pyplot are left alone."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from . import report

    names = sweep.design.spec.states
    pts = sweep.points[:max_panels]
    cols = min(3, len(pts))
    rows = math.ceil(len(pts) / cols)
    fig = Figure(figsize=(4.5 * cols, 5.4 * rows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(rows, cols, squeeze=False)
    labels = sorted(set(rec["outcome"]), key=lambda s: (s != "reached", s))
    others = iter(OTHER_COLORS * len(labels))
    colors = {lab: OUTCOME_COLORS.get(lab) or next(others) for lab in labels}
    i, j = states
    target = sweep.design.spec.target
    for ax, p in zip(axes.flat, pts):
        if i != j:
            report.obstacle_contours(sweep.design, ax, (i, j), color="0.3")
            ax.set_aspect("equal", adjustable="datalim")
        mask = (rec["epsilon"] == p.epsilon) & (rec["gamma"] == p.gamma) & \
            (rec["substeps"] == p.substeps)
        for lab in labels:
            sel = mask & (rec["outcome"] == lab)
            if np.any(sel):
                ax.scatter(rec[f"start_{names[i]}"][sel], rec[f"start_{names[j]}"][sel], s=4,
                           color=colors[lab], label=f"{lab} ({np.count_nonzero(sel)})")
        ax.plot(target[i], target[j], "k*", ms=12, label="target")
        ax.set_xlabel(names[i])
        ax.set_ylabel(names[j])
        ax.set_title(f"eps = {p.epsilon:g}, gamma = {p.gamma:g}, substeps = {p.substeps}",
                     fontsize=9)
        ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    for ax in list(axes.flat)[len(pts):]:
        ax.axis("off")
    fig.suptitle(f"{sweep.design.name}: {len(rec['status'])} trajectories of "
                 f"duration {sweep.duration:g}, starts by outcome"
                 + (f" (first {max_panels} grid points)" if len(sweep.points) > max_panels
                    else ""), fontsize=10)
    return fig
