"""The spec stage: TOML (or a dict) to a validated :class:`Spec`; expressions parsed by a
whitelisted walk, never executed.
"""

from .reader import Spec, SpecError, load_spec

__all__ = ["Spec", "SpecError", "load_spec"]
