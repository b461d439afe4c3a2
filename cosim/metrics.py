"""Numbers of a run that any system's metrics use: RMS over rows and over time, and the grid warning.

The metrics of the MK system itself are in :mod:`cosim.mk_system`.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

__all__ = ["GRID_TOLERANCE", "grid_gap", "number", "rms", "rms_integral"]

#: Largest relative gap between ``error_rms`` (rows) and ``error_rms_integral`` before the CLI warns.
GRID_TOLERANCE = 0.01


def number(value: float) -> float | None:
    """``value`` as a float, or None if it is not finite (JSON has no inf or nan)."""
    return float(value) if math.isfinite(value) else None


def rms(values: np.ndarray) -> float:
    """Root mean square, scaled so that huge values (a failed run) do not overflow."""
    scale = float(np.max(np.abs(values)))
    return scale * float(np.sqrt(np.mean((values / scale) ** 2))) if scale > 0 else 0.0


def rms_integral(times: np.ndarray, values: np.ndarray) -> float:
    """``sqrt(1/T ∫ v² dt)`` by the trapezoidal rule: nearly independent of the recording grid."""
    if len(values) < 2 or not np.all(np.isfinite(values)):
        return math.nan
    scale = float(np.max(np.abs(values)))
    if scale == 0.0:
        return 0.0
    squares = (values / scale) ** 2
    mean = float(np.sum(np.diff(times) * (squares[1:] + squares[:-1]) / 2.0)) / float(times[-1] - times[0])
    return scale * math.sqrt(mean)


def grid_gap(metrics: dict[str, Any]) -> float | None:
    """How far the rows' ``error_rms`` is from the time integral, if more than :data:`GRID_TOLERANCE`.

    ``error_rms`` averages the rows, one per base step: a rectangle rule whose
    error is of first order in the grid step, and largest where the error changes
    fast (the circle's start, 0.9 m off).  The trapezoidal ``error_rms_integral``
    is of second order; where the two differ by more than :data:`GRID_TOLERANCE`
    (relative), the base step is coarser than the transient the metric is meant to
    measure.  ``None`` if they agree, or if either is missing.
    """
    rms_rows, integral = metrics.get("error_rms"), metrics.get("error_rms_integral")
    if not rms_rows or not integral or metrics.get("grid_step") is None:
        return None
    gap = abs(rms_rows / integral - 1.0)
    return gap if gap > GRID_TOLERANCE else None
