"""Metrics of a run: tracking error of the true control point, saturation, effort."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from fmu_src import mk_model

from .master import SimulationResult

__all__ = [
    "GRID_TOLERANCE",
    "grid_warning",
    "number",
    "reference",
    "run_metrics",
    "tracking_error",
    "true_control_point",
]

#: Largest relative gap between ``error_rms`` (rows) and ``error_rms_integral`` before the CLI warns.
GRID_TOLERANCE = 0.01


def reference(times: np.ndarray, trajectory: str) -> np.ndarray:
    """The reference ``zeta_d(t)`` [m] of (12)/(13) at ``times``, shape ``(n, 2)``."""
    f = mk_model.trajectory(mk_model.TRAJECTORIES[trajectory])
    return np.array([f(float(t))[0] for t in times]).reshape(-1, 2)


def true_control_point(sim: SimulationResult, e: float, delta: float) -> np.ndarray:
    """The control point (5) [m] of the plant's true pose at every row, shape ``(n, 2)``."""
    x, y, theta = sim.column("plant.x"), sim.column("plant.y"), sim.column("plant.theta")
    return np.column_stack((x + e * np.cos(theta + delta), y + e * np.sin(theta + delta)))


def tracking_error(sim: SimulationResult, trajectory: str, e: float, delta: float) -> np.ndarray:
    """``|zeta - zeta_d|`` [m] of the plant's true control point (5) at every row."""
    zeta = true_control_point(sim, e, delta)
    return np.hypot(*(zeta - reference(sim.column("time"), trajectory)).T)


def run_metrics(sim: SimulationResult, trajectory: str, e: float, delta: float) -> dict[str, Any]:
    """The metrics of ``metrics.json``.

    ``error_*`` [m] are of the true control point against the reference over all
    rows; ``saturation_fraction`` is the share of controller samples with a
    clipped command; ``effort`` [N²·m²·s] is ``∫(u1² + u2²)dt`` of the torques
    the plant applied, after its actuator limit (its output ``effort``).
    """
    with np.errstate(over="ignore", invalid="ignore"):  # a failed run may hold huge values
        return _metrics(sim, trajectory, e, delta)


def _metrics(sim: SimulationResult, trajectory: str, e: float, delta: float) -> dict[str, Any]:
    err = tracking_error(sim, trajectory, e, delta)
    samples = sim.integers.get("controller.n_samples", 0)
    saturated = sim.integers.get("controller.n_saturated")
    finite = err[np.isfinite(err)]

    times = sim.column("time")
    return {
        "status": sim.status,
        "message": sim.message,
        "final_time": float(sim.data[-1, 0]),
        "rows": len(sim.data),
        "grid_step": float(times[1] - times[0]) if len(times) > 1 else None,  # the rows' spacing: dt
        "error_rms": number(_rms(finite)) if finite.size else None,
        "error_rms_integral": number(_rms_integral(times, err)),
        "error_max": number(float(np.max(finite))) if finite.size else None,
        "error_final": number(float(err[-1])),
        "saturation_fraction": (saturated / samples) if samples and saturated is not None else None,
        "saturated_samples": saturated,
        "controller_samples": samples,
        "communication_steps": dict(sim.n_instance_steps),  # per instance; the plant's count shows its cuts
        "effort": number(float(sim.column("plant.effort")[-1])),
        "control_point": {"e": e, "delta": delta},
        **_onboard(sim),
    }


def number(value: float) -> float | None:
    """``value`` as a float, or None if it is not finite (JSON has no inf or nan)."""
    return float(value) if math.isfinite(value) else None


def _rms(values: np.ndarray) -> float:
    """Root mean square, scaled so that huge values (a failed run) do not overflow."""
    scale = float(np.max(np.abs(values)))
    return scale * float(np.sqrt(np.mean((values / scale) ** 2))) if scale > 0 else 0.0


def _rms_integral(times: np.ndarray, values: np.ndarray) -> float:
    """``sqrt(1/T ∫ v² dt)`` by the trapezoidal rule: nearly independent of the recording grid."""
    if len(values) < 2 or not np.all(np.isfinite(values)):
        return math.nan
    scale = float(np.max(np.abs(values)))
    if scale == 0.0:
        return 0.0
    squares = (values / scale) ** 2
    mean = float(np.sum(np.diff(times) * (squares[1:] + squares[:-1]) / 2.0)) / float(times[-1] - times[0])
    return scale * math.sqrt(mean)


def grid_warning(metrics: dict[str, Any]) -> str | None:
    """Why the rows' ``error_rms`` misrepresents the run, if its grid is too coarse for the transient.

    ``error_rms`` averages the rows, one per base step: a rectangle rule whose
    error is of first order in the grid step, and largest where the error changes
    fast (the circle's start, 0.9 m off).  The trapezoidal ``error_rms_integral``
    is of second order; where the two differ by more than :data:`GRID_TOLERANCE`,
    the base step is coarser than the transient the metric is meant to measure.
    """
    rms, integral, step = metrics.get("error_rms"), metrics.get("error_rms_integral"), metrics.get("grid_step")
    if not rms or not integral or step is None:
        return None
    gap = abs(rms / integral - 1.0)
    if gap <= GRID_TOLERANCE:
        return None
    return (
        f"error_rms is sampled every dt = {step:g} s, coarser than the transient it measures: it differs by "
        f"{100 * gap:.1f} % from the time integral (error_rms_integral); for a finer grid give a smaller --dt "
        "(the controller keeps its period with --step controller=SECONDS)"
    )


def _onboard(sim: SimulationResult) -> dict[str, Any]:
    """What the controller reports of its sensors and arithmetic (final values of its outputs)."""
    if "controller.pose_error" not in sim.columns:
        return {}
    last = {
        name: float(sim.column(f"controller.{name}")[-1])
        for name in ("pose_error_max", "heading_error_max", "velocity_error_max", "exec_time")
    }
    pose, velocity = sim.column("controller.pose_error"), sim.column("controller.velocity_error")
    return {
        "odometry_pose_error_max": number(last["pose_error_max"]),
        "odometry_pose_error_rms": number(_rms(pose)),
        "odometry_heading_error_max": number(last["heading_error_max"]),
        "velocity_estimate_error_max": number(last["velocity_error_max"]),
        "velocity_estimate_error_rms": number(_rms(velocity)),
        "overflowed_samples": sim.integers.get("controller.n_overflow"),
        "operations_per_step": {op: sim.integers.get(f"controller.ops_{op}") for op in ("add", "mul", "trig")},
        "execution_time_estimate": number(last["exec_time"]),
    }
