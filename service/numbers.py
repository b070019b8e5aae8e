"""Numbers for people: values printed with their unit, round-off printed as the 0 it stands for.

A residual of 8.891e-15 N after a fit that reproduces the data exactly is double-precision round-off, not a
force: `quantity` prints it as 0. Units use one spelling across the project (µs, N·m, m/s²).
"""

from __future__ import annotations

import math

#: Below this magnitude a value in SI units is round-off of a computation on O(1..1e4) numbers: printed as 0.
ROUND_OFF = 1e-9


def number(value: float | None, digits: int = 4, zero_below: float = ROUND_OFF) -> str:
    """`value` to `digits` significant digits; round-off is 0, NaN/None is n/a, ±Inf is inf."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "n/a"
    if math.isinf(value):
        return "inf" if value > 0 else "-inf"
    if abs(value) < zero_below:
        return "0"
    return f"{value:.{digits}g}"


def quantity(value: float | None, unit: str, digits: int = 4, zero_below: float = ROUND_OFF) -> str:
    """`number(value)` followed by its unit: `quantity(8.891e-15, "N")` is "0 N"."""
    return f"{number(value, digits, zero_below)} {unit}"
