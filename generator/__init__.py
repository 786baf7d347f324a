"""nhoa-gen: obstacle-avoiding oscillating feedback for second-degree nonholonomic systems.

The flow runs one way: ``load_spec`` (a TOML file; ``loads`` a TOML string, ``spec_from_dict``
a dict -> Spec) -> ``design`` (CasADi symbolics; ``Design.with_`` changes eps, gamma, ...) ->
``build`` (the generated C package, compiled: a ``Controller``) -> ``Controller.simulate`` (a
``Simulation``: t, x, P, min_beta, status, reached, plot()); ``run`` does all of it, with
verify and diagnose, and reports how the run ended (:mod:`generator.pipeline`).
:mod:`generator.checks.reference` is an independent sympy/numpy oracle and imports nothing from
the CasADi side; importing this package does not import CasADi either.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .spec.reader import Spec, SpecError, load_spec, loads, spec_from_dict

if TYPE_CHECKING:
    from .pipeline import RunResult, Simulation, Status
    from .runtime.bindings import Controller
    from .symbolic.designer import Design

__version__ = "0.1.0"
__all__ = ["Spec", "SpecError", "load_spec", "loads", "spec_from_dict", "design", "build", "run",
           "Design", "Controller", "Simulation", "Status", "RunResult", "__version__"]

#: the public classes whose modules import CasADi or cffi: imported when first named
_LAZY = {"Design": "symbolic.designer", "Controller": "runtime.bindings",
         "Simulation": "pipeline", "Status": "pipeline", "RunResult": "pipeline"}


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        import importlib
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def design(spec: Spec, samples: int = 2000, seed: int = 0) -> "Design":
    """Derive the design of a spec (see :func:`generator.symbolic.designer.design`)."""
    from .symbolic.designer import design as _design
    return _design(spec, samples=samples, seed=seed)


def build(design: "Design", precision: str = "double") -> "Controller":
    """Generate and compile the C controller of a design.

    See :func:`generator.runtime.bindings.build`."""
    from .runtime.bindings import build as _build
    return _build(design, precision)


def run(spec_or_path: Spec | str | Path, output: str | Path | None = None,
        **options: Any) -> "RunResult":
    """The main job: design, verify, generate, build, simulate, diagnose and report (see
    :func:`generator.pipeline.run`)."""
    from .pipeline import run as _run
    return _run(spec_or_path, output, **options)
