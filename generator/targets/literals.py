"""Exact numbers of a precision: C hex literals for the harness, the bits it prints back."""
from __future__ import annotations

import math
import struct
from typing import Any

import numpy as np


def c_hex(value: float, precision: str) -> str:
    """``value`` as an exact C99 literal of the precision: a hex float, or NAN/INFINITY."""
    if math.isnan(value):
        return "(real)NAN"
    if math.isinf(value):
        return "(real)INFINITY" if value > 0 else "-(real)INFINITY"
    if precision == "float":
        rounded = float(np.float32(value))
        if rounded != value:
            raise ValueError(f"{value!r} is not a float")
        return rounded.hex() + "f"
    return float(value).hex()


def from_hex(text: str, precision: str) -> float:
    bits = int(text, 16)
    if precision == "float":
        return struct.unpack("<f", struct.pack("<I", bits))[0]
    return struct.unpack("<d", struct.pack("<Q", bits))[0]


def rounded(values: Any, precision: str) -> np.ndarray:
    """``values`` rounded to the precision, as float64 (exact)."""
    dtype = np.float32 if precision == "float" else np.float64
    return np.asarray(values, dtype=dtype).astype(np.float64)

