"""The code generation stage: the design printed as kernels and rendered through the
templates into a package (``{file name: text}``).
"""

from .package import render

__all__ = ["render"]
