"""The target's results against the host build and the reference: errors, failures, stack."""
from __future__ import annotations

from typing import Any

from .cases import Cases
from .tolerances import QUANTITIES, bounds, clearance_err, rel_err


def compare_safe(cases: Cases, got: dict[str, Any], precision: str
                 ) -> tuple[float, list[str], int]:
    """The safe steps against the host build: the same status, decision, attempts and new
    state, the end state within the interval bound. Returns the largest relative error, the
    failures and the measured stack of ``<name>_safe_step``."""
    failures: list[str] = []
    worst, stack = 0.0, 0
    for c, (x, level, streak, status, report) in enumerate(cases.host["safe"]):
        if c not in got["safe"]:
            failures.append(f"safe step {c}: the target printed no result")
            continue
        decided, values, depth = got["safe"][c]
        stack = max(stack, depth)
        expected = (status, report["kind"], report["attempts"], level, streak)
        if decided != expected:
            failures.append(f"safe step {c}: (status, kind, attempts, level, streak) {decided} "
                            f"on the target, {expected} on the host")
            continue
        worst = max(worst, rel_err(values, x))
        u = cases.host["safe_control"][c]
        if u is not None:
            got_status, got_u = got["safe_control"].get(c, (None, []))
            if got_status != 0 or not rel_err(got_u, u) <= bounds(precision)["host"]["control"]:
                failures.append(f"safe step {c}: control_interval status {got_status}, "
                                f"controls {got_u} on the target, {list(u)} on the host")
    if not worst <= bounds(precision)["host"]["step"]:
        failures.append(f"safe_step: relative error {worst:.3g} against the host build exceeds "
                        f"{bounds(precision)['host']['step']:.3g}")
    return worst, failures, stack


def compare(cases: Cases, got: dict[str, Any], precision: str
            ) -> tuple[dict[str, dict[str, float]], list[str], int]:
    """Errors per quantity against host and reference, failures, and the measured stack."""
    errors = {side: {q: 0.0 for q in QUANTITIES} for side in ("host", "reference")}
    failures: list[str] = []
    stack = 0

    def record(side: str, quantity: str, err: float) -> None:
        errors[side][quantity] = max(errors[side][quantity], err)

    for c in range(len(cases.states)):
        where = f"state {c}"
        if c not in got["coefficients"] or c not in got["step"] or c not in got["potential"]:
            failures.append(f"{where}: the target printed no result")
            continue
        status, a = got["coefficients"][c]
        if status != 0:
            failures.append(f"{where}: coefficients returned status {status} on the target")
        else:
            for side, src in (("host", cases.host), ("reference", cases.reference)):
                record(side, "coefficients", rel_err(a, src["coefficients"][c]))
        for k in range(len(cases.taus)):
            status, u = got["control"].get((c, k), (None, []))
            if status != 0:
                failures.append(f"{where}: control(tau[{k}]) returned status {status}")
                continue
            for side, src in (("host", cases.host), ("reference", cases.reference)):
                record(side, "control", rel_err(u, src["control"][c][k]))
        status, (P, clearance) = got["potential"][c]
        if status != 0:
            failures.append(f"{where}: potential returned status {status}")
        else:
            for side, src in (("host", cases.host), ("reference", cases.reference)):
                record(side, "potential", rel_err([P, clearance], src["potential"][c]))
        status, values, depth = got["step"][c]
        stack = max(stack, depth)
        if status != 0:
            failures.append(f"{where}: step returned status {status} on the target")
            continue
        for side, src in (("host", cases.host), ("reference", cases.reference)):
            y, least = src["step"][c]
            record(side, "step", rel_err(values[:-1], y))
            record(side, "step_clearance", clearance_err(values[-1], least))
    for i, probe in enumerate(cases.probes):
        status = got["probe"].get(i)
        probe["target"] = status
        if status != probe["host"]:
            failures.append(f"probe {probe['label']}: status {status} on the target, "
                            f"{probe['host']} on the host")
    lim = bounds(precision)
    for side, errs in errors.items():
        for q, err in errs.items():
            if not err <= lim[side][q]:
                failures.append(f"{q}: relative error {err:.3g} against the "
                                f"{'host build' if side == 'host' else 'reference'} exceeds "
                                f"{lim[side][q]:.3g}")
    return errors, failures, stack
