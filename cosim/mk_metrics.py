"""The metrics of the MK system: tracking error of the true control point, saturation, effort, body angle, onboard.

:data:`cosim.mk_system.MK` names :func:`run_metrics` as its metrics; it lives here so
that reading the system description does not load numpy.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from fmu_src import mk_model

from .master import SimulationResult
from .metrics import number, rms, rms_integral
from .mk_system import trajectory_name
from .system import Values

__all__ = [
    "ALPHA_THRESHOLD",
    "METRIC_NAMES",
    "alpha_metrics",
    "reference",
    "run_metrics",
    "tracking_error",
    "true_control_point",
    "window_rms",
]

#: The numbers of :func:`run_metrics`, flattened as a sweep's table has them (a nested key as ``outer.inner``),
#: in table order; ``error_rms_window`` is the sweep's own (:func:`window_rms`, with ``--window``).
METRIC_NAMES = (
    "error_rms",
    "error_rms_integral",
    "error_max",
    "error_final",
    "error_rms_window",
    "saturation_fraction",
    "saturated_samples",
    "controller_samples",
    "missed_samples",
    "effort",
    "alpha_max",
    "alpha_rms",
    "alpha_beyond_fraction",
    "final_time",
    "rows",
    "grid_step",
    "communication_steps.plant",
    "communication_steps.controller",
    "control_point.e",
    "control_point.delta",
    "odometry_pose_error_max",
    "odometry_pose_error_rms",
    "odometry_heading_error_max",
    "velocity_estimate_error_max",
    "velocity_estimate_error_rms",
    "overflowed_samples",
    "operations_per_step.add",
    "operations_per_step.mul",
    "operations_per_step.trig",
    "execution_time_estimate",
)


#: The body angle [rad] beyond which ``alpha_beyond_fraction`` counts the time: 0.1 rad (5.7°), where the terms
#: the paper's controller drops with alpha = 0 stop being small — sin(alpha) departs from alpha by 0.17 %, the
#: Coriolis coefficient 2·mc·l·sin(alpha) of (4) reaches 0.17 kg·m for the paper's robot, and the body's centre
#: moves l·sin(alpha) = 12 mm along the track.
ALPHA_THRESHOLD = 0.1


def alpha_metrics(sim: SimulationResult, threshold: float = ALPHA_THRESHOLD) -> dict[str, Any]:
    """``alpha_max`` (largest |alpha| [rad]), ``alpha_rms`` [rad] over the rows, ``alpha_beyond_fraction``.

    From the plant's output ``alpha_body`` (the simplified plant's is its frozen angle, so the numbers
    say what it assumed); ``alpha_beyond_fraction`` is the share of the run's time with
    ``|alpha| > threshold``, each row standing for the step that starts at it (the last row for none).
    All None where the plant has no ``alpha_body``; of a run with non-finite rows, the first two are of the
    finite ones and the fraction is None.
    """
    if "plant.alpha_body" not in sim.columns:
        return {"alpha_max": None, "alpha_rms": None, "alpha_beyond_fraction": None}
    alpha = np.abs(sim.column("plant.alpha_body"))
    if not np.all(np.isfinite(alpha)):
        alpha = alpha[np.isfinite(alpha)]
    times = sim.column("time")
    steps = np.diff(times)
    span = float(times[-1] - times[0])
    beyond = float(np.sum(steps[alpha[:-1] > threshold]) / span) if span > 0 and alpha.size == times.size else None
    return {
        "alpha_max": number(float(np.max(alpha))) if alpha.size else None,
        "alpha_rms": number(rms(alpha)) if alpha.size else None,
        "alpha_beyond_fraction": beyond,
    }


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


def window_rms(sim: SimulationResult, values: Values, start: float, stop: float) -> float | None:
    """RMS of ``|zeta - zeta_d|`` [m] over the rows with ``start <= t < stop``; None if none, or not finite.

    For a steady-state figure of merit: the start-up transient (0.9 m off on the circle) dominates the
    RMS over all rows.
    """
    e, delta = float(values["controller"]["e"]), float(values["controller"]["delta"])
    t = sim.column("time")
    window = (t >= start) & (t < stop)
    if not window.any():
        return None
    with np.errstate(over="ignore", invalid="ignore"):
        err = tracking_error(sim, trajectory_name(values), e, delta)[window]
        return number(rms(err)) if np.all(np.isfinite(err)) else None


def run_metrics(sim: SimulationResult, values: Values) -> dict[str, Any]:
    """The metrics of ``metrics.json`` for a run with resolved parameter ``values``.

    ``error_*`` [m] are of the true control point (5) — ``e``, ``delta`` as the
    controller was given them — against the reference over all rows;
    ``saturation_fraction`` is the share of controller samples with a clipped
    command; ``effort`` [N²·m²·s] is ``∫(u1² + u2²)dt`` of the torques the plant
    applied, after its actuator limit (its output ``effort``); ``missed_samples``
    is the controller's ``n_missed``: the sampling instants it was stepped past
    (our master steps it to its ``t_next``, so 0; another host may not); ``alpha_*``: the body angle
    (:func:`alpha_metrics`).
    """
    e, delta = float(values["controller"]["e"]), float(values["controller"]["delta"])
    with np.errstate(over="ignore", invalid="ignore"):  # a failed run may hold huge values
        return _metrics(sim, trajectory_name(values), e, delta)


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
        "error_rms": number(rms(finite)) if finite.size else None,
        "error_rms_integral": number(rms_integral(times, err)),
        "error_max": number(float(np.max(finite))) if finite.size else None,
        "error_final": number(float(err[-1])),
        "saturation_fraction": (saturated / samples) if samples and saturated is not None else None,
        "saturated_samples": saturated,
        "controller_samples": samples,
        "missed_samples": sim.integers.get("controller.n_missed"),  # 0 whenever the host steps to t_next, as ours
        "communication_steps": dict(sim.n_instance_steps),  # per instance; the plant's count shows its cuts
        "effort": number(float(sim.column("plant.effort")[-1])),
        **alpha_metrics(sim),
        "control_point": {"e": e, "delta": delta},
        **_onboard(sim),
    }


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
        "odometry_pose_error_rms": number(rms(pose)),
        "odometry_heading_error_max": number(last["heading_error_max"]),
        "velocity_estimate_error_max": number(last["velocity_error_max"]),
        "velocity_estimate_error_rms": number(rms(velocity)),
        "overflowed_samples": sim.integers.get("controller.n_overflow"),
        "operations_per_step": {op: sim.integers.get(f"controller.ops_{op}") for op in ("add", "mul", "trig")},
        "execution_time_estimate": number(last["exec_time"]),
    }
