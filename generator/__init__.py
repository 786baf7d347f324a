"""nhoa-gen: obstacle-avoiding oscillating feedback for second-degree nonholonomic systems.

The flow runs one way: ``load_spec`` (TOML -> Spec) -> ``design`` (CasADi symbolics) -> the
generated C package -> build, simulate, verify; ``run`` does all of it and reports how the run
ended (:mod:`generator.pipeline`). :mod:`generator.reference` is an independent
sympy/numpy oracle and imports nothing from the CasADi side; importing this package does not
import CasADi either.
"""
from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

from .spec.reader import Spec, SpecError, load_spec

if TYPE_CHECKING:
    from .pipeline import RunResult
    from .runtime.bindings import Controller
    from .symbolic.designer import Design

__version__ = "0.1.0"
__all__ = ["Spec", "SpecError", "load_spec", "design", "build", "run", "__version__"]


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
