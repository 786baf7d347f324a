"""The states, control times and status probes fed to the target, with what the host build
and the reference compute there."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..symbolic.designer import Design, free_samples, sampling_box
from .base import TargetError
from .literals import rounded

CASES = 8               # free-space states evaluated on the target
NEAR = 4                # free-space states whose plain interval leaves: the safe step retries
CANDIDATES = 400        # random free-space states drawn to find them
SEED = 23
#: A state is used only if its reference interval keeps min_j beta_j above this, so that
#: rounding cannot decide whether the target's interval leaves the free space.
CLEARANCE_MARGIN = 1e-3
#: tau / eps of the controls evaluated at each state (and tau = eps, the interval's end).
TAU_FRACTIONS = (0.0, 1 / 7, 0.25, 1 / 3, 0.5, 0.77)


@dataclass
class Cases:
    """The inputs fed to the target, with the host build's and the reference's results."""

    states: np.ndarray          # (N, n), exact in the precision
    held: np.ndarray            # (N, n): the host build's a(x), fed to _control
    taus: np.ndarray            # (T,)
    host: dict[str, list[Any]]
    reference: dict[str, list[Any]]
    probes: list[dict[str, Any]]
    near: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))  # plain interval leaves


def select_cases(design: Design, precision: str, host: Any, ref: Any,
                 count: int = CASES) -> Cases:
    """``count`` free-space states whose reference interval stays in the free space with a
    margin, the control times, the status probes, and what host and reference compute there."""
    from ..runtime.bindings import ControllerError

    spec = design.spec
    box = sampling_box(spec, design.symbolic)
    # rows 0 and 1 are x0 and the target (grad P = 0 at the target): random states only
    candidates = free_samples(spec, design.symbolic, box, CANDIDATES, seed=SEED)[2:]
    states: list[np.ndarray] = []
    steps: list[tuple[np.ndarray, float]] = []
    near: list[np.ndarray] = []
    for x in candidates:
        x = rounded(x, precision)
        y, least = ref.step_with_clearance(x)
        if least < -CLEARANCE_MARGIN and len(near) < NEAR:
            near.append(x)
        if not least > CLEARANCE_MARGIN or len(states) == count:
            continue
        try:
            host.step(x)
        except ControllerError:
            continue
        states.append(x)
        steps.append((y, least))
        if len(states) == count and len(near) == NEAR:
            break
    if len(states) < count:
        raise TargetError(f"{design.name}: only {len(states)} of {count} random free-space "
                          f"states stay in the free space for one interval")
    eps = design.epsilon
    dtype = np.float32 if precision == "float" else np.float64
    eps_c = dtype(eps)
    last = eps_c                              # the largest tau the C accepts: [0, eps]
    taus = rounded([*(f * eps for f in TAU_FRACTIONS), float(last)], precision)

    hst: dict[str, list[Any]] = {q: [] for q in ("coefficients", "control", "potential", "step")}
    refr: dict[str, list[Any]] = {q: [] for q in ("coefficients", "control", "potential", "step")}
    held = []
    for x, (y, least) in zip(states, steps):
        a = host.coefficients(x)
        held.append(a)
        hst["coefficients"].append(a)
        hst["control"].append([host.control(t, a) for t in taus])
        hst["potential"].append(host.potential(x))
        hst["step"].append(host.step_with_clearance(x))
        refr["coefficients"].append(ref.coefficients(x))
        refr["control"].append([ref.control(t, a) for t in taus])
        refr["potential"].append((ref.potential(x), ref.clearance(x)))
        refr["step"].append((y, least))
    hst["safe"] = [host.safe_step(x) for x in [*states, *near]]
    hst["safe_control"] = [host.control_interval(r["epsilon"] * 0.5, r["epsilon"], r["a"])
                           if status == 0 else None for _, _, _, status, r in hst["safe"]]
    return Cases(np.array(states), np.array(held), taus, hst, refr,
                 probes(design, precision, host, states[0], held[0], float(eps_c)),
                 np.array(near).reshape(len(near), design.n))


def probes(design: Design, precision: str, host: Any, x: np.ndarray, a: np.ndarray,
           eps: float) -> list[dict[str, Any]]:
    """Status probes: bad inputs whose status the target must report as the host does."""
    from ..runtime.bindings import ControllerError

    n = design.n
    dtype = np.float32 if precision == "float" else np.float64
    nan = [math.nan] + list(x[1:])
    inf_a = [math.inf] + list(a[1:])
    out: list[dict[str, Any]] = [
        {"label": "coefficients(NaN x)", "call": "coefficients", "x": nan},
        {"label": "control(tau = NaN)", "call": "control", "tau": math.nan, "a": list(a)},
        {"label": "control(tau past eps)", "call": "control", "a": list(a),
         "tau": float(np.nextafter(dtype(eps), dtype(math.inf)))},   # [0, eps] is accepted
        {"label": "control(tau < 0)", "call": "control", "tau": -eps / 4, "a": list(a)},
        {"label": "control(a = Inf)", "call": "control", "tau": 0.0, "a": inf_a},
    ]
    out += [{"label": f"{call}(NaN target)", "call": call, "x": list(x), "goal": nan}
            for call in ("coefficients", "potential", "step")]
    outside = outside_state(design, precision)
    if outside is not None:
        out += [{"label": f"{call}(x outside)", "call": call, "x": list(outside)}
                for call in ("coefficients", "potential", "step")]
    for probe in out:
        try:
            if probe["call"] == "control":
                host.control(rounded([probe["tau"]], precision)[0], probe["a"])
            elif probe["call"] == "coefficients":
                host.coefficients(probe["x"], probe.get("goal"))
            elif probe["call"] == "potential":
                host.potential(probe["x"], probe.get("goal"))
            else:
                host.step(probe["x"], probe.get("goal"))
            probe["host"] = 0
        except ControllerError as exc:
            probe["host"] = exc.status
        assert len(probe.get("x", x)) == n
    return out


def outside_state(design: Design, precision: str) -> np.ndarray | None:
    """A state of the sampling box that is clearly outside the free space, if there is one."""
    box = sampling_box(design.spec, design.symbolic)
    rng = np.random.default_rng(SEED)
    points = rounded(box[:, 0] + (box[:, 1] - box[:, 0]) * rng.random((2000, design.n)),
                     precision)
    for x in points:
        if design.min_beta(x) < -0.01:
            return x
    return None

